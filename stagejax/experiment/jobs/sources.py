"""What the jobs read from a run folder (`Sources`: the demos, the stage annotation in use) and
what they build from it once per process (`SourceCache`: the scene, the experts' recorder, the
fine-tuning dataset, prompt tables), shared by every Runner of one process and run folder."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path

from stagejax.experiment.files import ANNOTATION_INFO
from stagejax import sim
from stagejax._host import NUM_TASKS
from stagejax.config import StudyConfig
from stagejax.data import annotations, dataset, demos
from stagejax.data.stages import annotation_set
from stagejax.model.checkpoint import InterfaceSpec
from stagejax.model.interfaces import PromptTable
from stagejax.model.tokenizer import task_languages



def demo_tasks(cfg: StudyConfig) -> tuple[int, ...]:
    """Tasks with demonstrations (and corpus episodes): all ten unless the config's data
    section names fewer (`data.tasks`, for tiny presets)."""
    return tuple(getattr(cfg.data, "tasks", None) or range(NUM_TASKS))


class SourceCache:
    """What is built once per process: `get(name, make)` makes the value on first use. The
    names say what a value depends on (a demos folder, a tokenizer's fingerprint), so one
    cache serves Runners of several configs (an evaluation's own, the other pointer's)."""

    def __init__(self):
        self._values: dict = {}

    def get(self, name, make):
        if name not in self._values:
            self._values[name] = make()
        return self._values[name]


@dataclass
class Sources:
    """What the jobs read from a run folder: its demos (`demos_dir`) and the stage annotation
    in use (`annotations`: a user's file, else the demos' annotations.json), with the `cache`
    of what is built from them."""

    cfg: StudyConfig
    demos_dir: Path
    annotations: Path | None = None
    cache: SourceCache = field(default_factory=SourceCache)

    @property
    def annotations_path(self) -> Path:
        return Path(self.annotations) if self.annotations else Path(self.demos_dir) / "annotations.json"

    def scene(self):
        return self.cache.get("scene", lambda: sim.build_scene(self.cfg.sim))

    def recorder(self):
        """The experts' compiled recorder, one per process: the demos and the corpus run the
        same program (same batch shape), so the second step neither retraces nor compiles."""
        return self.cache.get("recorder", lambda: demos.Recorder(self.cfg, scene=self.scene()))

    def finetune_data(self):
        """(Dataset, NormStats) of the fine-tuning demos (first data.demos_per_task per task)."""
        cfg = self.cfg

        def make():
            return dataset.load_dataset(
                self.demos_dir, annotations_path=self.annotations_path,
                demos_per_task=cfg.data.demos_per_task, tasks=list(demo_tasks(cfg)),
                k_max=cfg.data.k_max, horizon=cfg.data.horizon)

        return self.cache.get(("finetune_data", str(self.demos_dir)), make)

    def stage_phrases(self) -> list:
        """Every LIBERO-10 task's stage phrases: from the annotation file in use (which may be
        a user's), the selected annotation set's (`data.annotations`) for tasks it leaves out."""
        fallback = annotation_set(self.cfg.data.annotations).phrases
        ann = annotations.load(self.annotations_path, k_max=self.cfg.data.k_max)
        have = set(ann.task_ids)
        return [ann.task(t).phrases if t in have else fallback[t] for t in range(len(fallback))]

    def task_prompts(self, tok):
        """One prompt row per LIBERO-10 task: its instruction and its stage phrases."""
        def make():
            return PromptTable.build(tok, self.cfg.model, list(task_languages()),
                                     self.stage_phrases())

        return self.cache.get(("task_prompts", tok.fingerprint, str(self.demos_dir)), make)

    def norm_stats(self):
        """The demos' normalisation statistics, as the evaluation reads them (from the file)."""
        return dataset.NormStats.load(Path(self.demos_dir) / "norm_stats.json")

    def annotation_info(self) -> dict:
        """Which stage annotation a run used, for its report: the set's name, or the user's
        file (with its sha256, and the set named inside it, if any); stages per task."""
        cfg, path = self.cfg, self.annotations_path
        info = {"set": cfg.data.annotations, "file": None, "file_set": None, "sha256": None,
                "k_max": cfg.data.k_max,
                "stages_per_task": {str(t): k for t, k in
                                    enumerate(annotation_set(cfg.data.annotations).stages_per_task)}}
        if self.annotations:
            info.update(set=None, file=str(Path(self.annotations).resolve()))
        if Path(path).is_file():  # the file in use (always there after a real run)
            ann = annotations.load(path, k_max=cfg.data.k_max)
            info.update(file_set=ann.set_name,
                        sha256=hashlib.sha256(Path(path).read_bytes()).hexdigest(),
                        stages_per_task={str(t.task_id): len(t.phrases) for t in ann.tasks})
        return info


def interface_spec(cfg: StudyConfig, interface: str | None, src: Sources | None):
    """The interface a checkpoint records: its name and the LIBERO-10 prompts it runs with
    (the annotation in use when there are demos, `src`, else the selected set's phrases)."""
    if src is None:
        phrases, source = annotation_set(cfg.data.annotations).phrases, cfg.data.annotations
    else:
        phrases = src.stage_phrases()
        source = Path(src.annotations).name if src.annotations else cfg.data.annotations
    return InterfaceSpec(interface, cfg.data.k_max, tuple(task_languages()),
                         tuple(tuple(p) for p in phrases), source)
