"""Contract: stagejax.interface_registry — one record per interface, everything else derives
from it (config, model inputs, report, figures, CLI). A test-only fourth interface, TaskCtx's
text together with Stage-State's z, is registered for a test and removed afterwards."""

import csv
import dataclasses
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import registered
from stagejax import config as C
from stagejax import interface_registry as registry
from stagejax.data.stages import K_MAX, NUM_STAGES, STAGE_PHRASES
from stagejax.errors import ConfigError, InputError

BOTH = registry.Interface("taskctx_stage_state", "TaskCtx + Stage-State", "#c44e52",
                          prompt="task+phrase", state="z", aliases=("both",))


def _paper_z(k):  # z_t = 2 (k_t - 1) / (K_max - 1) - 1, K_max = 6, clipped
    return float(np.clip(2.0 * (k - 1) / (6 - 1) - 1.0, -1.0, 1.0))


# ----------------------------------------------------------------------------- the study's three


def test_the_study_interfaces_in_its_order():
    # Paper, Table 2: Original, TaskCtx, Ordinal Stage-State; codes 0, 1, 2 (contracts.md).
    assert C.INTERFACES == registry.names() == ("original", "taskctx", "stage_state")
    assert dict(C.INTERFACE_LABELS) == {"original": "Original", "taskctx": "TaskCtx",
                                        "stage_state": "Ordinal Stage-State"}
    what = {r.name: (r.prompt, r.state) for r in registry.records()}
    assert what == {"original": ("task", "none"), "taskctx": ("task+phrase", "none"),
                    "stage_state": ("task", "z")}
    # the study's discussion order of the differences
    assert registry.pairs() == (("taskctx", "original"), ("stage_state", "original"),
                                ("stage_state", "taskctx"))
    assert len(set(registry.colors().values())) == 3


def test_bad_records_are_clear_errors():
    with pytest.raises(ConfigError, match="prompt 'phrase'"):
        registry.Interface("x", "X", "k", prompt="phrase", state="none")
    with pytest.raises(ConfigError, match="state 'k'"):
        registry.Interface("x", "X", "k", prompt="task", state="k")
    with pytest.raises(ConfigError, match="lower-case identifier"):
        registry.Interface("Two Words", "X", "k", prompt="task", state="none")
    with pytest.raises(ConfigError, match="'ordinal' already names interface 'stage_state'"):
        registry.register(registry.Interface("x", "X", "k", prompt="task", state="none",
                                             aliases=("Ordinal",)))
    with pytest.raises(ConfigError, match="interface 'taskctx' is already registered"):
        registry.register(dataclasses.replace(BOTH, name="taskctx"))
    with pytest.raises(ConfigError, match="only the last-registered"):
        registry.unregister("original")
    assert registry.names() == ("original", "taskctx", "stage_state")


# ----------------------------------------------------------------------------- a fourth one


def test_fourth_interface_policy_inputs():
    import jax.numpy as jnp

    from model_fixtures import prompt_table, tiny_cfg
    from stagejax.model import interfaces, tokenizer

    cfg = tiny_cfg()
    tok, prompts = prompt_table(cfg)
    lang = tokenizer.task_languages()
    tasks = np.array([0, 3, 9, 5, 7, 2], np.int32)
    ks = np.array([1, 2, NUM_STAGES[9], 1, NUM_STAGES[7], 2], np.int32)
    state = np.random.default_rng(0).uniform(-1, 1, (6, 8)).astype(np.float32)
    with registered(registry, BOTH):
        assert interfaces.interface_code("taskctx_stage_state") == 3
        # one batch mixing all four codes, as a vmapped training batch does
        codes = jnp.asarray([3, 3, 3, 0, 1, 2], jnp.int32)
        tokens, s64 = interfaces.policy_inputs(codes, prompts, prompt_id=tasks, k=ks, state8=state,
                                               k_max=K_MAX, max_state_dim=64)
    tokens, s64 = np.asarray(tokens), np.asarray(s64)
    for row, t, k, code in zip(tokens, tasks, ks, [3, 3, 3, 0, 1, 2]):
        words = tokenizer.split_words(lang[t])
        if code in (1, 3):  # task text, then the active stage phrase (formalised: no ".")
            words = [*words, *tokenizer.split_words(STAGE_PHRASES[t][k - 1])]
        assert tok.decode(row) == " ".join(words)
    want_z = [_paper_z(k) if code in (2, 3) else 0.0 for k, code in zip(ks, [3, 3, 3, 0, 1, 2])]
    np.testing.assert_allclose(s64[:, 8], want_z, atol=1e-6)
    np.testing.assert_array_equal(s64[:, :8], state)
    assert np.all(s64[:, 9:] == 0.0)
    with pytest.raises(InputError, match="unknown interface 'taskctx_stage_state'"):
        interfaces.interface_code("taskctx_stage_state")  # gone with its record


def test_a_record_registered_after_import_reaches_config_cells_and_csv():
    """stagejax.config is already imported (its INTERFACES tuple is the study's three); a
    record registered now must still be accepted by the config, scheduled by the runner's
    cells and named in the CSV rows (code 3 -> its name), as a record in the file would be."""
    from stagejax.experiment import groups
    from stagejax.rollout import csv as ecsv
    from stagejax.rollout.evaluation import EpisodeRecords

    smoke = C.get_preset("smoke")
    with pytest.raises(ConfigError, match="unknown interface"):
        dataclasses.replace(smoke, interfaces=(*C.INTERFACES, BOTH.name))
    with registered(registry, BOTH):
        assert C.INTERFACES == ("original", "taskctx", "stage_state")  # taken at import
        cfg = dataclasses.replace(smoke, interfaces=(*C.INTERFACES, BOTH.name))
        assert groups.cells(cfg, "direct")[-1] == (cfg.train.seeds[-1], BOTH.name)
        z = np.zeros(1, np.int32)
        rec = EpisodeRecords(task_id=z, episode=z, init_state=z, success=np.ones(1, bool),
                             steps=z + 9, final_stage=z + 2, num_stages=z + 2,
                             advance_steps=np.full((1, 5), -1, np.int32),
                             progress=np.zeros((1, 2), np.float32),
                             stage=np.ones((1, 2), np.int32), interface=3, rollout_seed=7001)
        (row,) = ecsv.records_to_rows(rec, arrangement="direct", run=1, train_seed=101)
        assert row["interface"] == BOTH.name


def test_fourth_interface_cli():
    from stagejax import run

    with registered(registry, BOTH):
        assert run.parse_interfaces("Both,original") == ("original", "taskctx_stage_state")
        assert run.parse_interfaces("taskctx_stage_state,ordinal") == (
            "stage_state", "taskctx_stage_state")
        sub = run.build_parser()._subparsers._group_actions[0].choices["direct"]
        assert "taskctx_stage_state" in sub.format_help()
    with pytest.raises(ConfigError, match="unknown interface 'both'"):
        run.parse_interfaces("both")


SEEDS = (11, 22, 33)
# successes of the 20 episodes (2 tasks x 10) of each run, per interface
WINS = {"original": (10, 12, 8), "taskctx": (9, 9, 12), "stage_state": (14, 11, 10),
        "taskctx_stage_state": (16, 15, 13)}


def _rows(arrangement):
    rows = []
    for iface, wins in WINS.items():
        for r, (seed, n) in enumerate(zip(SEEDS, wins)):
            for pos in range(20):
                t, e = pos // 10, pos % 10
                ok = int(pos < n)
                rows.append({"arrangement": arrangement, "interface": iface, "run": r + 1,
                             "train_seed": seed, "task_id": t, "task": f"task {t} text",
                             "episode": e, "init_state": e, "success": ok, "steps": 100,
                             "final_stage": 1 + (pos % 3), "K": 3, "advance_steps": "",
                             "rollout_seed": 7001, "goal_terms": f"Goal{t}()={ok}",
                             "failed_terms": "" if ok else f"Goal{t}()"})
    return rows


def _check_report(d: Path, new_label: str = BOTH.label):
    """The new interface's table row, its differences after the study's three, and the
    comparisons with the study restricted to the study's interfaces."""
    table = list(csv.DictReader((d / "table.csv").open()))
    assert [r["interface"] for r in table][-1] == BOTH.name
    row = table[-1]
    assert row["method"] == new_label
    rates = [100 * n / 20 for n in WINS[BOTH.name]]  # 80, 75, 65
    assert [float(row[f"run_{j}"]) for j in (1, 2, 3)] == rates
    assert float(row["mean"]) == pytest.approx(np.mean(rates), abs=0.005)
    assert float(row["std"]) == pytest.approx(np.std(rates, ddof=1), abs=0.005)
    diffs = list(csv.DictReader((d / "differences.csv").open()))
    assert [(r["a"], r["b"]) for r in diffs] == [
        ("taskctx", "original"), ("stage_state", "original"), ("stage_state", "taskctx"),
        (BOTH.name, "original"), (BOTH.name, "taskctx"), (BOTH.name, "stage_state")]
    new_vs_orig = [a - b for a, b in zip(rates, [100 * n / 20 for n in WINS["original"]])]
    assert float(diffs[3]["mean"]) == pytest.approx(np.mean(new_vs_orig), abs=0.005)
    md = (d / "report.md").read_text()
    assert f"{new_label} − Original" in md
    study = md.split("## The study's published table")[1].split("\n## ")[0]
    assert new_label not in study and "Ordinal Stage-State" in study
    orderings = md.split("## Orderings against the study")[1].split("\n## ")[0]
    pair_rows = [line for line in orderings.splitlines() if line.startswith("|") and " − " in line]
    assert len(pair_rows) == 3 and not any(new_label in line for line in pair_rows)
    assert "of 3 orderings have the study's sign" in orderings
    study_rank, ours_rank = orderings.split("Ranking by mean: the study ")[1].split("; ours ")
    assert new_label not in study_rank
    assert ours_rank.startswith(f"{new_label} > ")  # 73.33, the highest mean here


def test_fourth_interface_report(tmp_path):
    from stagejax.experiment import report
    from stagejax.rollout.csv import write_rows

    with registered(registry, BOTH):
        d = tmp_path / "direct"
        write_rows(d / "episodes.csv", _rows("direct"))
        written = report.build(d, resamples=200, plots=True)
        _check_report(d)
        for name in ("per_task.png", "funnel.png", "pointer.png"):
            assert written[name].stat().st_size > 0
        figures = report.write_summary_figures(tmp_path, resamples=200)
        assert [p.name for p in figures] == ["headline.png", "forest.png"]
    with pytest.raises(InputError, match="unknown interface"):  # gone with its record
        report.load_rows(d / "episodes.csv")


# ----------------------------------------------------------------------------- smoke protocol

# Registers the record in a fresh interpreter before anything imports stagejax.config, as a
# record added to interface_registry.py would be, then runs the CLI.
DRIVER = """
import json, sys
from stagejax import interface_registry as r
r.register(r.Interface(**json.loads(sys.argv[1])))
from stagejax import run
sys.exit(run.main(sys.argv[2:]))
"""


@pytest.mark.slow
def test_fourth_interface_through_the_smoke_protocol(tmp_path):
    root = str(Path(__file__).resolve().parents[1])
    env = {**os.environ, "JAX_PLATFORMS": "cpu",
           "PYTHONPATH": os.pathsep.join([root, os.environ.get("PYTHONPATH", "")])}
    spec = json.dumps({**dataclasses.asdict(BOTH), "aliases": list(BOTH.aliases)})
    out = tmp_path / "run"
    t0 = time.time()
    proc = subprocess.run([sys.executable, "-c", DRIVER, spec, "direct", "--preset", "smoke",
                           "--out", str(out)], env=env, cwd=tmp_path, capture_output=True,
                          text=True, timeout=3600)
    print(f"smoke direct with four interfaces: {time.time() - t0:.0f} s")
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    rows = list(csv.DictReader((out / "direct" / "episodes.csv").open()))
    per_iface = {}
    for r in rows:
        per_iface[r["interface"]] = per_iface.get(r["interface"], 0) + 1
    assert list(per_iface) == [*C.INTERFACES, BOTH.name]  # the fourth last, as many episodes
    assert len(set(per_iface.values())) == 1
    ckpts = sorted(out.glob(f"direct/*/{BOTH.name}/ckpt/config.json"))
    assert ckpts and all(json.loads(p.read_text())["interface"]["name"] == BOTH.name
                         for p in ckpts)
    # the report of that run, in this process, with the record registered here
    from stagejax.experiment import report

    with registered(registry, BOTH):
        report.build(out / "direct", resamples=200, plots=False)
        table = list(csv.DictReader((out / "direct" / "table.csv").open()))
        assert [r["interface"] for r in table] == [*C.INTERFACES, BOTH.name]
        diffs = list(csv.DictReader((out / "direct" / "differences.csv").open()))
        assert len(diffs) == 6
