"""Every step's cache key is byte-identical to the keys of commit 7c9c44a (before the step
records of `experiment.steps`), so a rerun reuses run folders made by the old code.

tests/step_keys_7c9c44a.json holds the key hashes and folders of 7c9c44a for the smoke and cpu
presets and variants (`tests/step_keys_7c9c44a.py`: its VARIANTS; imported demos and a user's
annotation file, grouped programs, the oracle pointer, another horizon, the recipes, one
interface, a standalone checkpoint's evaluation). It was made, and is made again, from that
commit's own tree with its own API:

    git archive 7c9c44a | tar -x -C /tmp/old
    cd /tmp/old && JAX_PLATFORMS=cpu PYTHONPATH=/tmp/old python \\
        /path/to/tests/step_keys_7c9c44a.py /path/to/tests/step_keys_7c9c44a.json

This test computes the same entries through the step records (`steps.key`, `steps.folder`).
"""

import importlib.util
import json
from pathlib import Path

import pytest

from stagejax import config as C
from stagejax.experiment import artifacts as art
from stagejax.experiment import groups, steps
from stagejax.experiment.arrangements import ARRANGEMENTS
from stagejax.experiment.steps import At, Standalone
from stagejax.model import checkpoint

HERE = Path(__file__).parent
PINNED = json.loads((HERE / "step_keys_7c9c44a.json").read_text())


def _variants():
    # the generator's own table (it imports only what 7c9c44a and this tree share)
    spec = importlib.util.spec_from_file_location("step_keys_7c9c44a", HERE / "step_keys_7c9c44a.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.PRESETS, mod.VARIANTS


PRESETS, VARIANTS = _variants()


def all_keys(cfg, facts: steps.Facts) -> dict:
    out = {}

    def put(name, step, cell=()):
        out[name] = {"hash": art.hash_key(steps.key(cfg, step, cell, facts)),
                     "folder": str(steps.folder("", cfg, step, cell))}

    for step in ("scenes", "demos", "corpus", "pretrain", "progress", "source_quality"):
        put(step, step)
    for a in ARRANGEMENTS:
        try:
            cells = groups.cells(cfg, a)
        except C.ConfigError as e:
            out[f"{a}:cells"] = type(e).__name__
            continue
        for s, i in cells:
            put(f"{a}/{s}/{i}/ckpt", "finetune", At(a, s, i))
            put(f"{a}/{s}/{i}/eval", "eval", At(a, s, i))
        out[f"{a}:csv"] = str(steps.folder("", cfg, "assemble", (a,)) / "episodes.csv")
    for name, progress in (("learned", "PROGRESS"), ("oracle", None)):
        cell = Standalone("CKPT", progress, "eval", "taskctx", -1, Path(""))
        out[f"standalone/{name}"] = {"hash": art.hash_key(steps.key(cfg, "checkpoint_eval",
                                                                    cell, facts)),
                                     "folder": ""}
    return out


@pytest.mark.parametrize("name", sorted(PINNED))
def test_keys_and_folders_are_7c9c44a_s(name, monkeypatch):
    monkeypatch.setattr(checkpoint, "content_hash", lambda p: f"content-of-{p}")
    preset, variant = name.split(":")
    sets, recipe, facts = VARIANTS[variant]
    cfg = C.override(C.apply_recipe(C.get_preset(preset), recipe), sets)
    assert all_keys(cfg, steps.Facts(**facts)) == PINNED[name]


def test_the_pin_covers_every_preset_and_variant():
    assert sorted(PINNED) == sorted(f"{p}:{v}" for p in PRESETS for v in VARIANTS)
