"""What every job takes (`Sources`: the run's config, its demos folder and the stage annotation
in use) and what the jobs build from it once per process (`SourceCache`: the scene, the experts'
recorder, the fine-tuning dataset, prompt tables), shared by every Runner of one process and run
folder. What is derived from the data alone (the tasks with demos, the fine-tuning dataset, the
phrases and annotation of a run) is `data`'s (`dataset.demo_tasks`, `dataset.finetune_dataset`,
`annotations.task_phrases`, `annotations.annotation_info`); this module only caches it."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from stagejax import sim
from stagejax.config import StudyConfig
from stagejax.data import annotations, dataset, demos
from stagejax.data.stages import annotation_set
from stagejax.model.checkpoint import InterfaceSpec
from stagejax.model.interfaces import PromptTable
from stagejax.model.tokenizer import task_languages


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
        """(Dataset, NormStats) of the fine-tuning demos (`data.dataset.finetune_dataset`)."""
        return self.cache.get(("finetune_data", str(self.demos_dir)), lambda: (
            dataset.finetune_dataset(self.cfg, self.demos_dir, self.annotations_path)))

    def stage_phrases(self) -> list:
        """Every LIBERO-10 task's stage phrases from the annotation file in use
        (`data.annotations.task_phrases`: the selected set's for tasks it leaves out)."""
        return annotations.task_phrases(self.annotations_path, self.cfg.data.annotations,
                                        self.cfg.data.k_max)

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
        """Which stage annotation the run used, for its report
        (`data.annotations.annotation_info`)."""
        return annotations.annotation_info(self.annotations_path, self.cfg.data.annotations,
                                           self.cfg.data.k_max, user_file=self.annotations)


def interface_spec(src: Sources, interface: str | None, *, demos: bool = True):
    """The interface a checkpoint records: its name and the LIBERO-10 prompts it runs with
    (the annotation in use, or without `demos`, as for the source checkpoint, which is made
    before them, the selected set's phrases)."""
    cfg = src.cfg
    if not demos:
        phrases, source = annotation_set(cfg.data.annotations).phrases, cfg.data.annotations
    else:
        phrases = src.stage_phrases()
        source = Path(src.annotations).name if src.annotations else cfg.data.annotations
    return InterfaceSpec(interface, cfg.data.k_max, tuple(task_languages()),
                         tuple(tuple(p) for p in phrases), source)
