"""Writes tests/step_keys_7c9c44a.json: every step's cache key hash and folder for the smoke
and cpu presets (and variants: imported demos with a user's annotation file, grouped
programs, the oracle pointer, another horizon, the recipes, one interface), computed by the
code of commit 7c9c44a (before the step records) through its own API (`artifacts.step_key`,
the runner's scenes key, `jobs.standalone.step_key`). Run it on that commit's tree, never
on a later one (`tests/test_step_keys.py` says how):

    git archive 7c9c44a | tar -x -C /tmp/old
    cd /tmp/old && JAX_PLATFORMS=cpu PYTHONPATH=/tmp/old python \\
        /path/to/tests/step_keys_7c9c44a.py /path/to/tests/step_keys_7c9c44a.json
"""
import json
import sys

from stagejax import config as C
from stagejax.experiment import artifacts as art, groups
from stagejax.experiment.arrangements import ARRANGEMENTS
from stagejax.experiment.jobs import standalone
from stagejax.model import checkpoint

# name -> (--set overrides, --recipe, run facts: an imported demos' source, a user's annotation
# file's hash)
VARIANTS = {
    "default": ([], None, {}),
    "imported": ([], None, {"demos_source": "lerobot:0123abcd", "annotations": "a1b2c3d4e5f6"}),
    "seed_groups": (["train.group=seed", "rollout.eval_group=seed"], None, {}),
    "all_groups_capped": (["train.group=all", "rollout.eval_group=all", "train.group_size=4",
                           "train.eval_group_size=4"], None, {}),
    "oracle": (["rollout.pointer=oracle"], None, {}),
    "horizon": (["rollout.max_steps=720"], None, {}),
    "gr00t": ([], "gr00t", {}),
    "libero10": ([], "libero10", {}),
    "taskctx_only": (["interfaces=taskctx"], None, {}),
}
PRESETS = ("smoke", "cpu")


def all_keys(cfg, facts):
    out = {}
    hz = art.eval_horizon(cfg)

    def put(name, key, folder):
        out[name] = {"hash": art.hash_key(key), "folder": str(folder)}

    put("scenes", art.artifact_key(cfg, {"sim": None, "camera": None}), art.step_dir("", "scenes"))
    for step in ("demos", "corpus", "pretrain", "progress", "source_quality"):
        put(step, art.step_key(cfg, step, **facts),
            art.step_folder("", step, horizon=hz, pointer=cfg.rollout.pointer))
    for a in ARRANGEMENTS:
        try:
            cells = groups.cells(cfg, a)
        except C.ConfigError as e:
            out[f"{a}:cells"] = type(e).__name__
            continue
        for s, i in cells:
            put(f"{a}/{s}/{i}/ckpt", art.step_key(cfg, a, seed=s, interface=i, **facts),
                art.step_folder("", a, s, i, "ckpt"))
            put(f"{a}/{s}/{i}/eval", art.step_key(cfg, "eval", arrangement=a, seed=s,
                                                  interface=i, **facts),
                art.step_folder("", a, s, i, "eval", pointer=cfg.rollout.pointer, horizon=hz))
        out[f"{a}:csv"] = str(art.arrangement_folder("", a, hz) / "episodes.csv")
    # a standalone checkpoint's evaluation (content hashes stand in for real folders)
    class Progress:  # a progress model's bundle
        path = "PROGRESS"

    real = checkpoint.content_hash
    checkpoint.content_hash = lambda p: f"content-of-{p}"
    try:
        for prog in (Progress(), None):
            key = standalone.step_key(cfg, "CKPT", prog, annotations=facts.get("annotations"),
                                      arrangement="eval", interface="taskctx")
            put(f"standalone/{'learned' if prog else 'oracle'}", key, "")
    finally:
        checkpoint.content_hash = real
    return out


def main(path):
    res = {}
    for preset in PRESETS:
        for name, (sets, recipe, facts) in VARIANTS.items():
            cfg = C.override(C.apply_recipe(C.get_preset(preset), recipe), sets)
            res[f"{preset}:{name}"] = all_keys(cfg, facts)
    with open(path, "w") as f:
        json.dump(res, f, indent=1, sort_keys=True)
        f.write("\n")


if __name__ == "__main__":
    main(sys.argv[1])
