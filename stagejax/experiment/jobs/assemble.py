"""The assemble job: OUT/<arrangement>/episodes.csv from its cells' CSVs, in the order given,
with the run's config and the annotation it used beside it."""

from __future__ import annotations

import csv
from pathlib import Path

from stagejax.errors import ConfigError
from stagejax.experiment import artifacts as art
from stagejax.experiment.files import ANNOTATION_INFO
from stagejax.experiment.jobs.sources import Sources
from stagejax.rollout import csv as rollout_csv


def cell_rows(path: Path, *, arrangement: str, run: int, seed: int) -> list[dict]:
    """A cell's CSV rows as written (strings), with the columns that name the cell's place in
    this run set: its text is copied, not re-made from its records."""
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        if tuple(reader.fieldnames or ()) != rollout_csv.COLUMNS:
            raise ConfigError(f"{path} has columns {reader.fieldnames}, expected "
                              f"{list(rollout_csv.COLUMNS)}")
        rows = list(reader)
    for row in rows:
        row["arrangement"], row["run"], row["train_seed"] = arrangement, str(run), str(seed)
    return rows


def assemble(src: Sources, dest: Path, cells, *, arrangement: str) -> Path:
    """dest (OUT/<arrangement>/episodes.csv) from `cells`: (eval folder, train seed) pairs,
    complete, in the file's order; `run` is the seed's position (1-based) in the config's
    seed list. config.json and the annotation in use (`ANNOTATION_INFO`) go beside it."""
    cfg = src.cfg
    rows = []
    for folder, seed in cells:
        rows += cell_rows(Path(folder) / "episodes.csv", arrangement=arrangement,
                          run=cfg.train.seeds.index(seed) + 1, seed=seed)
    rollout_csv.write_rows(dest, rows)
    art.write_config(dest.parent, cfg)
    art.atomic_write_json(dest.parent / ANNOTATION_INFO, src.annotation_info())
    return dest
