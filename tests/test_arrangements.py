"""Contract: stagejax.experiment.arrangements — one record per arrangement; the CLI's commands
and help, the artifact specs and keys, the cells and the runner's choice of where a fine-tune
starts derive from it. A test-only fifth arrangement (Original continued from the matched
checkpoint) is registered for a test and removed afterwards."""

import os
from pathlib import Path

import pytest

from conftest import registered
from stagejax import config as C
from stagejax import run
from stagejax.errors import ConfigError
from stagejax.experiment import arrangements, groups, jobs
from stagejax.experiment import artifacts as art
from stagejax.experiment.arrangements import Arrangement
from stagejax.experiment.runner import RunOptions, Runner

SMOKE = C.get_preset("smoke")
FIFTH = Arrangement("after_matched", "After-matched arrangement: continue each seed's matched "
                    "Original checkpoint for the continuation steps, then evaluate.",
                    ("continuation_steps",), init=("matched", "original"),
                    interfaces=("original",), title="Original after the matched budget")


def test_the_study_arrangements_in_order():
    assert arrangements.names() == ("direct", "continuation", "matched")
    direct, cont, matched = arrangements.ARRANGEMENTS.values()
    assert direct.init is None and matched.init is None and cont.init == ("direct", "original")
    assert matched.steps(SMOKE.train) == SMOKE.train.direct_steps + SMOKE.train.continuation_steps
    assert [a.report_section for a in (direct, cont, matched)] == ["study", "study", "matched"]
    assert direct.title == "Direct fine-tuning" and cont.title == "Baseline-first continuation"


def test_bad_records_are_clear_errors():
    with pytest.raises(ConfigError, match="TrainConfig fields"):
        Arrangement("x", "X", ("no_such_steps",))
    with pytest.raises(ConfigError, match="init"):
        Arrangement("x", "X", ("direct_steps",), init=("nowhere", "original"))
    with pytest.raises(ConfigError, match="report_section"):
        Arrangement("x", "X", ("direct_steps",), report_section="somewhere")
    with pytest.raises(ConfigError, match="already registered"):
        arrangements.register(Arrangement("direct", "X", ("direct_steps",)))
    with pytest.raises(ConfigError, match="start from it"):
        arrangements.unregister("direct")  # continuation starts from it
    with pytest.raises(ConfigError, match="unknown arrangement"):
        groups.cells(SMOKE, FIFTH.name)  # gone once unregistered (never registered yet)


def test_fifth_arrangement_reaches_the_cli(tmp_path, monkeypatch):
    ran = []
    monkeypatch.setattr(Runner, "run_arrangement",
                        lambda self, name: ran.append((name, self.cfg.train.seeds)))
    monkeypatch.setenv("STAGEJAX_JAX_CACHE", "off")
    with registered(arrangements, FIFTH):
        assert run.commands().index(FIFTH.name) == run.commands().index("matched") + 1
        sub = run.build_parser()._subparsers._group_actions[0].choices[FIFTH.name]
        assert "matched Original checkpoint" in sub.format_help()
        assert "--seeds" in sub.format_help() and "--pointer" in sub.format_help()
        assert run.main([FIFTH.name, "--preset", "smoke", "--seeds", "2", "--out",
                         str(tmp_path / "o")]) == 0
    assert ran == [(FIFTH.name, (101, 202))]
    assert FIFTH.name not in run.commands()
    with pytest.raises(SystemExit):  # an unknown command again: argparse's usage error
        run.build_parser().parse_args([FIFTH.name])


def test_fifth_arrangement_reaches_the_artifact_specs_and_keys():
    with registered(arrangements, FIFTH):
        assert art.SPECS[FIFTH.name] == {"model": None, "recipe": "finetune",
                                         "train": ["log_every", "continuation_steps"]}
        assert FIFTH.name in list(art.SPECS)
        key = art.step_key(SMOKE, FIFTH.name, seed=202, interface="original")
        # built from the seed's matched checkpoint: its hash is the upstream "source"
        matched = art.step_key(SMOKE, "matched", seed=202, interface="original")
        assert key["upstream"]["source"] == art.hash_key(matched)
        longer = C.override(SMOKE, ["train.continuation_steps=99"])
        assert art.step_key(longer, FIFTH.name, seed=202, interface="original") != key
        other = C.override(SMOKE, ["train.direct_steps=99"])  # changes it through matched only
        assert (art.step_key(other, FIFTH.name, seed=202, interface="original")["config"]
                == key["config"])
        assert art.step_folder("x", FIFTH.name, 202, "original", "eval",
                               pointer="oracle") == Path("x/after_matched/202/original/eval-oracle")
        assert groups.cells(SMOKE, FIFTH.name) == [(s, "original") for s in SMOKE.train.seeds]
        assert FIFTH.name in jobs.datasets.downstream_steps()
    assert FIFTH.name not in list(art.SPECS)


def test_fifth_arrangement_starts_from_its_init_checkpoint(tmp_path, monkeypatch):
    """The runner trains the fifth arrangement's cell from the seed's matched checkpoint,
    which it makes first (from the source, for direct + continuation steps)."""
    calls = []
    for step in ("demos", "pretrain"):  # (folders only: nothing of them is read)
        monkeypatch.setattr(Runner, step, lambda self, *a, step=step: self.folder(step))
    monkeypatch.setattr(jobs, "train_finetune", lambda src, init, tmp, **kw: calls.append(
        (Path(init).relative_to(tmp_path).as_posix(), kw["interface"], kw["steps"], kw["seed"]))
        or {})
    with registered(arrangements, FIFTH):
        r = Runner(SMOKE, RunOptions(out=tmp_path), stream=open(os.devnull, "w"))
        folder, _ = r.finetune(FIFTH.name, 202, "original")
        assert folder == tmp_path / FIFTH.name / "202" / "original" / "ckpt"
        assert art.check_complete(folder, r.key(FIFTH.name, seed=202, interface="original"))
    t = SMOKE.train
    assert calls == [("pretrain/ckpt", "original", t.direct_steps + t.continuation_steps, 202),
                     ("matched/202/original/ckpt", "original", t.continuation_steps, 202)]
