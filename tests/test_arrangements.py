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
from stagejax.experiment import steps
from stagejax.experiment.runner import RunOptions, Runner
from stagejax.experiment.steps import At
from step_fakes import skip_steps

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


def test_fifth_arrangement_reaches_the_step_records_and_keys():
    def key(cfg, a):
        return steps.key(cfg, "finetune", At(a, 202, "original"))

    with registered(arrangements, FIFTH):
        assert steps.get("finetune").spec(At(FIFTH.name, 202, "original")) == {
            "model": None, "recipe": "finetune", "train": ["log_every", "continuation_steps"]}
        k = key(SMOKE, FIFTH.name)
        # built from the seed's matched checkpoint: its hash is the upstream "source"
        assert k["upstream"]["source"] == art.hash_key(key(SMOKE, "matched"))
        longer = C.override(SMOKE, ["train.continuation_steps=99"])
        assert key(longer, FIFTH.name) != k
        other = C.override(SMOKE, ["train.direct_steps=99"])  # changes it through matched only
        assert key(other, FIFTH.name)["config"] == k["config"]
        oracle = C.override(SMOKE, ["rollout.pointer=oracle"])
        assert steps.folder("x", oracle, "eval", At(FIFTH.name, 202, "original")) == Path(
            "x/after_matched/202/original/eval-oracle")
        assert groups.cells(SMOKE, FIFTH.name) == [(s, "original") for s in SMOKE.train.seeds]
        assert FIFTH.name in steps.downstream_of_demos()
    assert FIFTH.name not in steps.downstream_of_demos()


def test_fifth_arrangement_starts_from_its_init_checkpoint(tmp_path, monkeypatch):
    """The runner trains the fifth arrangement's cell from the seed's matched checkpoint,
    which it makes first (from the source, for direct + continuation steps)."""
    calls = []
    skip_steps(monkeypatch, "demos", "pretrain")  # (folders only: nothing of them is read)

    def finetune(src, inits, recipe, cells, **kw):
        ((seed, interface),), (init,) = cells, inits
        calls.append((Path(init).relative_to(tmp_path).as_posix(), interface, recipe.steps, seed))
        return [None], None

    monkeypatch.setattr(jobs, "finetune", finetune)
    monkeypatch.setattr(jobs, "save_cell", lambda *a, **k: {})
    with registered(arrangements, FIFTH):
        r = Runner(SMOKE, RunOptions(out=tmp_path), stream=open(os.devnull, "w"))
        folder, _ = r.make("finetune", At(FIFTH.name, 202, "original"))
        assert folder == tmp_path / FIFTH.name / "202" / "original" / "ckpt"
        assert art.check_complete(folder, r.key("finetune", At(FIFTH.name, 202, "original")))
    t = SMOKE.train
    assert calls == [("pretrain/ckpt", "original", t.direct_steps + t.continuation_steps, 202),
                     ("matched/202/original/ckpt", "original", t.continuation_steps, 202)]
