"""Stand-in jobs for the runner (not a test file): every step writes small files whose bytes
follow from what it was built from, the way the real jobs' results do (a fine-tune's weights
from its start checkpoint, seed, interface and steps; an evaluation's successes from its
checkpoint, the progress model and the rollout settings), and nothing depends on which other
cells a run has. So a run with these jobs has the real runner's keys, folders, groups, resume
and CSV assembly in seconds, without MJX.

`install()` puts them in place of `stagejax.experiment.jobs`' functions (the runner calls them
through that namespace); `UNIT_FAKES_SLEEP` seconds makes each fine-tune wait. As a script, `python tests/unit_fakes.py ARGS...` installs them and
runs `python -m stagejax.run ARGS...` (the cluster launcher's and the lease driver's tests run
it as their unit command).
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _digest(*parts) -> str:
    h = hashlib.sha256()
    for p in parts:
        h.update(p if isinstance(p, bytes) else str(p).encode())
        h.update(b"|")
    return h.hexdigest()


def _weights(ckpt: Path) -> bytes:
    return (Path(ckpt) / "model.safetensors").read_bytes()


def _write(path: Path, data) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data if isinstance(data, bytes) else str(data).encode())


def install(monkeypatch=None) -> None:
    """Put the stand-ins in place (through `monkeypatch.setattr` when given, so a test module
    can take them away again)."""
    from stagejax.config import to_dict
    from stagejax.experiment import jobs, source_quality
    from stagejax.rollout import csv as rollout_csv

    def cfg_key(cfg, *sections):
        d = to_dict(cfg)
        return json.dumps({s: d[s] for s in sections}, sort_keys=True)

    def make_demos(src, folder, *, tasks=None, log):
        key = cfg_key(src.cfg, "sim", "camera", "data")
        for t in src.cfg.data.tasks:
            _write(Path(folder) / f"task{t}.npz", _digest("demos", key, t))
        _write(Path(folder) / "norm_stats.json", _digest("norm", key))
        _write(Path(folder) / "manifest.json", json.dumps({"seconds": 1.0}))
        return []

    def make_corpus(src, folder, *, log):
        key = cfg_key(src.cfg, "sim", "camera", "data")
        _write(Path(folder) / "corpus.json", _digest("corpus", key))
        return {"episodes": 1}

    def train_pretrain(src, corpus_dir, dest, *, snapshot, logs, log):
        cfg = src.cfg
        corpus = (Path(corpus_dir) / "corpus.json").read_bytes()
        _write(Path(dest) / "model.safetensors", _digest("source", corpus, cfg_key(cfg, "model")))
        return {"train_steps_per_s": 1.0}

    def check_source(src, source, progress_ckpt, dest, *, log, devices=None):
        # the real check's schema (source_quality.result) on no successes: one episode of
        # each task per interface, plus the source's digest so a changed source shows
        cfg = source_quality.check_config(src.cfg)
        tasks = list(cfg.rollout.tasks)
        zeros = np.zeros(len(tasks), bool)
        res = source_quality.result(
            cfg, {i: (np.asarray(tasks), zeros, zeros) for i in source_quality.check_interfaces(cfg)},
            {t: ["goal_0", "goal_1", "goal_2"] for t in tasks})
        res["weights"] = _digest(_weights(source))
        _write(Path(dest) / source_quality.FILE, json.dumps(res, indent=1))
        return {}

    def train_progress(src, source, dest, *, snapshot, logs):
        _write(Path(dest) / "model.safetensors", _digest("progress", _weights(source)))
        return {}

    def finetune(src, inits, recipe, cells, **kw):
        # a "result" is what the weights follow from; save_cell writes them
        time.sleep(float(os.environ.get("UNIT_FAKES_SLEEP", "0")))  # a unit that takes time
        return [(init, recipe.steps) for init in inits], None

    def save_cell(src, dest, result, tok, *, cell, init_ckpt, members):
        (seed, interface), (init, steps) = cell, result
        _write(Path(dest) / "model.safetensors",
               _digest("finetune", _weights(init), interface, steps, seed))
        return {"train_steps_per_s": 2.0}

    def cell_inputs(src, ckpts, progress_ckpt):  # (nothing loaded: write_eval reads the files)
        return jobs.EvalInputs(None, None, list(ckpts), progress_ckpt, [])

    def run_eval(src, inputs, interfaces, *, label, log, devices):
        return [None] * len(interfaces), 0.0

    def eval_summary(src, records_list, eval_s):
        return {}

    def write_eval(src, records, ckpt, progress_ckpt, dest, *, interface, arrangement, seed,
                   eval_s, key_hash, group=None, group_records=None):
        cfg = src.cfg
        base = _digest(_weights(ckpt), _weights(progress_ckpt), cfg_key(cfg, "rollout"))
        rows, wins = [], 0
        for t in cfg.rollout.tasks:
            for e in range(cfg.rollout.episodes_per_task):
                win = int(_digest(base, t, e)[0], 16) % 2
                wins += win
                rows.append({"arrangement": arrangement, "interface": interface,
                             "run": cfg.train.seeds.index(seed) + 1, "train_seed": seed,
                             "task_id": t, "task": f"task {t}", "episode": e, "init_state": e,
                             "success": win, "steps": 10 + e, "final_stage": 1, "K": 3,
                             "advance_steps": "", "rollout_seed": cfg.rollout.rollout_seed,
                             "goal_terms": "", "failed_terms": "",
                             "pointer": cfg.rollout.pointer})
        rollout_csv.write_rows(Path(dest) / "episodes.csv", rows)
        summary = {"successes": wins, "episodes": len(rows)}
        _write(Path(dest) / "summary.json", json.dumps(summary))
        return summary

    for name, fn in (("make_demos", make_demos), ("make_corpus", make_corpus),
                     ("train_pretrain", train_pretrain), ("check_source", check_source),
                     ("train_progress", train_progress), ("finetune", finetune),
                     ("save_cell", save_cell), ("cell_inputs", cell_inputs),
                     ("run_eval", run_eval), ("eval_summary", eval_summary),
                     ("write_eval", write_eval)):
        (monkeypatch.setattr if monkeypatch is not None else setattr)(jobs, name, fn)


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    if "--plan" not in sys.argv:  # (a plan runs no job: spare it JAX's import)
        install()
    from stagejax import run

    sys.exit(run.main(sys.argv[1:]))
