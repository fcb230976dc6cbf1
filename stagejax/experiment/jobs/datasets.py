"""The jobs that make the data the study trains on: the scene pictures (`write_scenes`), the
demonstrations (`make_demos`, resumable per task), the pretraining corpus (`make_corpus`), and
the demos' LeRobot import (`import_demos`) and export (`export_demos`). Each takes the run's
`Sources` first."""

from __future__ import annotations

from pathlib import Path
from typing import Callable

from stagejax import config as config_mod
from stagejax import sim
from stagejax.data import demos, lerobot, pretrain_corpus
from stagejax.data.dataset import demo_tasks
from stagejax.errors import ConfigError
from stagejax.experiment import artifacts as art
from stagejax.experiment.jobs.sources import Sources

Log = Callable[[str], None]


def write_scenes(src: Sources, folder: Path) -> None:
    """A picture of every task from both cameras, OUT/scenes/taskN.png (`folder` is
    OUT/scenes itself)."""
    sim.write_scene_images(folder, src.cfg)  # writes folder/scenes/taskN.png
    inner = Path(folder) / "scenes"
    if inner.is_dir():
        for p in inner.iterdir():
            p.replace(Path(folder) / p.name)
        inner.rmdir()


def make_demos(src: Sources, folder: Path, *, tasks=None, log: Log) -> list[int]:
    """The demos of every task of the config into `folder` (which they resume from); `tasks`
    makes only those now. Returns the tasks still missing ([]: the folder is complete)."""
    cfg, rec = src.cfg, src.recorder()
    every = demo_tasks(cfg)
    if tasks is not None:
        demos.generate_demos(cfg, folder, tasks=list(tasks), log=log, recorder=rec)
        missing = [t for t in every if not (Path(folder) / f"task{t}.npz").is_file()]
        if missing:
            log(f"[demos] tasks {list(tasks)} done; still missing {missing}")
            return missing
    demos.generate_demos(cfg, folder, tasks=list(every), log=log, recorder=rec)
    return []


def make_corpus(src: Sources, folder: Path, *, log: Log) -> dict:
    """The config's pretraining corpus (`data.corpus`: its sub-tasks, or the study's tasks
    cut into stages), recorded with the demos' recorder."""
    return pretrain_corpus.build_corpus(src.cfg, folder, log=log, recorder=src.recorder())


def import_demos(src: Sources, dataset: Path, key: dict, *, out: Path, downstream, force: bool,
                 log: Log) -> None:
    """OUT/demos (`src.demos_dir`) from a LeRobot dataset, marked complete for the run's config
    under `key` (the demos step's) with the dataset's fingerprint as its `source`, so that the
    later steps train on it. downstream: OUT's folders made from the demos; an import into an
    OUT holding any of them would leave checkpoints and evaluations of other demos under the
    same cache keys."""
    cfg, folder = src.cfg, Path(src.demos_dir)
    stale = [d for d in downstream if (Path(out) / d).exists()]
    if stale:
        raise ConfigError(f"demos --from-lerobot: {out} already holds {', '.join(stale)}/, made "
                          "from other demos; import into a fresh --out")
    if art.read_marker(folder) is not None and not force:
        raise ConfigError(f"demos --from-lerobot: {folder} already holds complete demos; add "
                          "--force to replace them, or use another --out")
    with art.building(folder) as tmp:
        manifest = lerobot.import_lerobot(dataset, tmp, cfg, log=log)
        art.write_config(tmp, cfg)
        art.mark_done(tmp, key, step="demos", hash_of_config=config_mod.config_hash(cfg),
                      source=manifest["source"])
    log(f"[demos] {folder} ready")


def export_demos(src: Sources, dest: Path, fmt: str, *, out: Path, pix_fmt: str,
                 log: Log) -> None:
    """OUT/demos (`src.demos_dir`, complete) -> a LeRobot dataset in `dest`."""
    demos_dir = src.demos_dir
    if art.read_marker(demos_dir) is None:
        raise ConfigError(f"export: {demos_dir} holds no complete demos; make them first with "
                          f"`python -m stagejax.run demos --out {out}`")
    lerobot.export(demos_dir, dest, fmt, k_max=src.cfg.data.k_max, pix_fmt=pix_fmt, log=log)
