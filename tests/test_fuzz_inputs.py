"""Bad input, fuzzed (issue 27, item 2): annotation files, `--set` values, command lines,
LeRobot datasets for `demos --from-lerobot` and checkpoint folders for `eval --ckpt`.

Every input goes through `stagejax.run.main` in-process, with the heavy work (training, the
sim's rollouts) stubbed out, so that only the checks of the input are exercised. Each case must
end in success (status 0) or in one `error:` line and status 2 (argparse's own usage error
counts: its last line is `prog: error: ...`), never in a traceback, and must leave no partial
artifact in `--out` (no step folder, no temp folder). `STAGEJAX_FUZZ_COUNTS=FILE` writes the
number of inputs tried and of tracebacks seen (benchmarks/faults.py reads it).
"""

import json
import os
import shutil
import tempfile
import traceback
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from stagejax import config as C
from stagejax import run
from stagejax.data.stages import annotation_set
from stagejax.experiment import runner as runner_mod

SMOKE = C.get_preset("smoke")
COUNTS = {"inputs": 0, "tracebacks": 0, "by_kind": {}}
FAST = settings(max_examples=int(os.environ.get("STAGEJAX_FUZZ_EXAMPLES", "25")), deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow])


@pytest.fixture(scope="module", autouse=True)
def _write_counts():
    yield
    path = os.environ.get("STAGEJAX_FUZZ_COUNTS")
    if path:
        Path(path).write_text(json.dumps(COUNTS, indent=2, sort_keys=True) + "\n")


@pytest.fixture
def no_heavy_work(monkeypatch):
    """The runner's steps as no-ops: a command that passes its checks succeeds at once."""
    for name in ("make", "run_arrangement", "export_demos", "import_demos"):
        monkeypatch.setattr(runner_mod.Runner, name, lambda self, *a, **k: None)


# Where a step's results would appear: a failed command must leave none of them.
_ALLOWED = {".lock", "logs"}


def _leftovers(out: Path) -> list[str]:
    if not out.exists():
        return []
    return sorted(p.name for p in out.iterdir() if p.name not in _ALLOWED)


def check(kind: str, argv, capsys, out: Path | None = None) -> int:
    """Run the CLI on `argv`; assert it ended in success or in one clean error."""
    COUNTS["inputs"] += 1
    COUNTS["by_kind"][kind] = COUNTS["by_kind"].get(kind, 0) + 1
    capsys.readouterr()
    try:
        try:
            rc = run.main([str(a) for a in argv])
        except SystemExit as e:  # argparse's own errors
            rc = e.code
    except Exception:  # noqa: BLE001 - the very thing counted
        COUNTS["tracebacks"] += 1
        pytest.fail(f"traceback for {argv}:\n{traceback.format_exc()}")
    err = capsys.readouterr().err
    assert rc in (0, 2), (argv, rc, err)
    if rc == 2:
        lines = [ln for ln in err.splitlines() if ln.strip()]
        errors = [ln for ln in lines if ln.startswith("error: ") or ": error: " in ln]
        assert len(errors) == 1 and "Traceback" not in err, (argv, err)
        if out is not None:
            assert _leftovers(out) == [], (argv, _leftovers(out))
    return rc


# ---------------------------------------------------------------------------------------
# annotation files


def _valid_annotations(task: int = 2, demos: int = 2) -> dict:
    from stagejax.model import tokenizer

    phrases = annotation_set("study").phrases[task]
    length, k = 30 * len(phrases), len(phrases)
    bounds = [round(i * length / k) for i in range(k + 1)]
    stages = [{"index": i + 1, "phrase": p, "frames": [bounds[i], bounds[i + 1]],
               "seconds": [bounds[i] / 20, bounds[i + 1] / 20]} for i, p in enumerate(phrases)]
    return {"format": "stagejax-annotations/1", "k_max": SMOKE.data.k_max, "fps": 20,
            "tasks": [{"task_id": task, "task": tokenizer.task_languages()[task],
                       "phrases": [{"index": i + 1, "phrase": p} for i, p in enumerate(phrases)],
                       "demos": [{"demo": d, "length": length, "stages": stages}
                                 for d in range(demos)]}]}


JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers(-3, 10**9) | st.floats(allow_nan=True)
    | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=5), inner,
                                                                max_size=3),
    max_leaves=6)


def _paths(obj, prefix=()):
    yield prefix
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _paths(v, prefix + (i,))


@st.composite
def mutated_json(draw, base):
    """`base` with a few nodes replaced by random JSON values or removed."""
    obj = json.loads(json.dumps(base))
    for _ in range(draw(st.integers(1, 3))):
        paths = [p for p in _paths(obj) if p]
        if not paths:
            break
        path = draw(st.sampled_from(paths))
        parent = obj
        for part in path[:-1]:
            parent = parent[part]
        if draw(st.booleans()) and isinstance(parent, dict):
            parent.pop(path[-1])
        elif isinstance(parent, list) and draw(st.booleans()):
            parent.pop(path[-1])
        else:
            parent[path[-1]] = draw(JSON_VALUES)
    return obj


def _structural(kind: str, data) -> dict:
    """The rules the brief names: K > K_max, overlapping / unordered frames, unknown tasks."""
    ann = _valid_annotations()
    demo = ann["tasks"][0]["demos"][0]
    stages = demo["stages"]
    if kind == "k_over_max":
        n = SMOKE.data.k_max + 1
        demo["length"] = 10 * n
        demo["stages"] = [{"index": i + 1, "phrase": stages[i % len(stages)]["phrase"],
                           "frames": [10 * i, 10 * i + 10], "seconds": [i / 2, i / 2 + .5]}
                          for i in range(n)]
    elif kind == "overlap":
        stages[1]["frames"][0] -= 5
    elif kind == "unordered":
        stages.reverse()
    elif kind == "gap":
        stages[1]["frames"][0] += 3
    elif kind == "unknown_task":
        ann["tasks"][0]["task_id"] = 17
    elif kind == "unknown_instruction":
        ann["tasks"][0]["task"] = "juggle the moka pots"
    elif kind == "duplicate_task":
        ann["tasks"].append(json.loads(json.dumps(ann["tasks"][0])))
    elif kind == "empty_stage":
        stages[0]["frames"][1] = stages[0]["frames"][0]
    elif kind == "past_end":
        stages[-1]["frames"][1] += 40
    return ann


@given(data=st.data())
@FAST
def test_annotation_files(tmp_path, capsys, no_heavy_work, data):
    kind = data.draw(st.sampled_from(["mutated", "k_over_max", "overlap", "unordered", "gap",
                                      "unknown_task", "unknown_instruction", "duplicate_task",
                                      "empty_stage", "past_end", "not_json", "valid"]))
    work = Path(tempfile.mkdtemp(dir=tmp_path))
    path = work / "ann.json"
    if kind == "mutated":
        path.write_text(json.dumps(data.draw(mutated_json(_valid_annotations()))))
    elif kind == "not_json":
        path.write_bytes(data.draw(st.binary(max_size=40)))
    elif kind == "valid":
        path.write_text(json.dumps(_valid_annotations()))
    else:
        path.write_text(json.dumps(_structural(kind, data)))
    out = work / "out"
    rc = check("annotations", ["direct", "--preset", "smoke", "--out", out, "--annotations", path],
               capsys, out)
    if kind == "valid":
        assert rc == 0
    elif kind not in ("mutated", "not_json"):
        assert rc == 2, kind


# ---------------------------------------------------------------------------------------
# --set values


def _fields():
    d = C.to_dict(SMOKE)
    nested = [f"{s}.{f}.{g}" for s, sec in d.items() if isinstance(sec, dict)
              for f, sub in sec.items() if isinstance(sub, dict) for g in sub]  # train.finetune.lr
    return [f"{s}.{f}" for s, sec in d.items() if isinstance(sec, dict) for f in sec] + \
        [s for s, v in d.items() if not isinstance(v, dict)] + nested


VALUES = st.one_of(
    st.integers(-5, 10**6).map(str), st.floats(allow_nan=True, allow_infinity=True).map(str),
    st.sampled_from(["", "true", "false", "none", "null", "nan", "inf", "-1", "0", "1e309",
                     "0,1", "0,,1", "[1,2]", "{}", "cell", "all", "study", "fine", "original",
                     "bfloat16", "float16", "1,2,3,4,5,6,7,8,9,10,11", "a=b", "1.5"]),
    st.text(max_size=6))


@given(field=st.sampled_from(_fields() + ["train.nope", "nosection.x", "train", ".", "=", ""]),
       value=VALUES, sep=st.sampled_from(["=", "==", ":", ""]))
@FAST
def test_set_values(tmp_path, capsys, no_heavy_work, field, value, sep):
    out = Path(tempfile.mkdtemp(dir=tmp_path)) / "out"
    check("set", ["direct", "--preset", "smoke", "--out", out, "--set", f"{field}{sep}{value}"],
          capsys, out)


# ---------------------------------------------------------------------------------------
# command lines

FLAGS = {
    "--preset": st.sampled_from(["smoke", "cpu", "paper", "auto", "nope", ""]),
    "--seeds": st.sampled_from(["101", "7,", "0", "-3", "3", "101,101", "a", ",", "1e3",
                                "99999999999999999999", "101,202"]),
    "--tasks": st.sampled_from(["0", "2,5", "10", "-1", "x", "", "0,0", "9,0"]),
    "--interfaces": st.sampled_from(["original", "taskctx,stage_state", "stage", "", "ORIGINAL",
                                     "original,original"]),
    "--episodes": st.sampled_from(["1", "0", "-2", "50", "51", "x"]),
    "--n-envs": st.sampled_from(["1", "0", "-1", "3", "1.5"]),
    "--group-size": st.sampled_from(["0", "-1", "4", "x"]),
    "--eval-group-size": st.sampled_from(["0", "-4", "2"]),
    "--devices": st.sampled_from(["1", "0", "2", "-1", "x"]),
    "--pointer": st.sampled_from(["learned", "oracle", "other"]),
    "--train-group": st.sampled_from(["cell", "seed", "all", "x"]),
    "--eval-group": st.sampled_from(["cell", "all", "x"]),
    "--annotations": st.sampled_from(["study", "fine", "subgoal", "studdy", "/nonexistent.json",
                                      "."]),
    "--only": st.sampled_from(["train", "eval", "both"]),
    "--video": st.sampled_from(["none", "all", "failures", "some"]),
    "--format": st.sampled_from(["lerobot-v3", "lerobot-v2.1", "v4"]),
    "--ckpt": st.sampled_from(["/nonexistent", ".", "/dev/null"]),
    "--interface": st.sampled_from(["original", "taskctx,original", "x"]),
    "--from-lerobot": st.sampled_from(["/nonexistent", "/dev/null"]),
    "--readme": st.sampled_from(["/nonexistent/README.md"]),
    "--recipe": st.sampled_from(["gr00t", "libero10", "libero", ""]),
    "--max-steps": st.sampled_from(["720", "nvidia", "libero", "0", "-5", "x", "1e3"]),
}
SWITCHES = ["--force", "--wait", "--no-report", "--check", "--tensorboard", "--help-me"]


@given(command=st.sampled_from(list(run.commands()) + ["nope", ""]),
       flags=st.lists(st.sampled_from(sorted(FLAGS)), max_size=4, unique=True),
       switches=st.lists(st.sampled_from(SWITCHES), max_size=2, unique=True), data=st.data())
@FAST
def test_command_lines(tmp_path, capsys, no_heavy_work, monkeypatch, command, flags, switches,
                       data):
    monkeypatch.chdir(tmp_path)  # a default --out lands in the test's folder
    out = Path(tempfile.mkdtemp(dir=tmp_path)) / "out"
    argv = [command, "--out", out]
    for flag in flags:
        argv += [flag, data.draw(FLAGS[flag])]
    argv += switches
    check("cli", argv, capsys, out)


# ---------------------------------------------------------------------------------------
# LeRobot datasets for demos --from-lerobot

@pytest.fixture(scope="module")
def lerobot_sets(tmp_path_factory):
    """A two-task export of stand-in demos in both formats (test_lerobot_export's recipe) and
    the --set flags that make a smoke config fit it."""
    import dataclasses

    pytest.importorskip("pyarrow")  # the lerobot extra; the other inputs need none of it
    pytest.importorskip("av")
    from stagejax.data import demos, lerobot
    from test_demos import _cfg, _recorder

    cfg = _cfg()
    cfg = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, tasks=(5, 9)))
    root = tmp_path_factory.mktemp("lerobot")
    demos.generate_demos(cfg, root / "demos", tasks=[5, 9], recorder=_recorder(cfg),
                         log=lambda m: None, videos=False)
    for fmt in lerobot.FORMATS:
        lerobot.export(root, root / fmt, fmt, log=lambda m: None)
    flags = ["--set", "data.tasks=5,9", "--set", f"data.demos_generated={cfg.data.demos_generated}",
             "--set", f"data.demos_per_task={cfg.data.demos_per_task}"]
    return {fmt: root / fmt for fmt in lerobot.FORMATS}, flags


def _rewrite_parquet(path: Path, fn) -> None:
    import pyarrow.parquet as pq

    table = pq.read_table(path)
    pq.write_table(fn(table), path)


def _list_column(table, name, fn):
    import pyarrow as pa

    col = table.column(name).to_pylist()
    i = table.column_names.index(name)
    return table.set_column(i, name, pa.array([fn(v) for v in col]))


def _damage_file(kind: str, files, data) -> None:
    """Delete, truncate or flip one byte of one of `files`."""
    victim = data.draw(st.sampled_from(files))
    raw = victim.read_bytes()
    if kind == "delete":
        victim.unlink()
    elif kind == "truncate":
        victim.write_bytes(raw[:data.draw(st.integers(0, max(0, len(raw) - 1)))])
    elif raw:
        buf = bytearray(raw)
        buf[data.draw(st.integers(0, len(buf) - 1))] ^= data.draw(st.integers(1, 255))
        victim.write_bytes(bytes(buf))


def _break(kind: str, root: Path, data) -> None:
    files = sorted(p for p in root.rglob("*") if p.is_file())
    parquets = [p for p in files if p.suffix == ".parquet" and "data" in p.parts]
    if kind in ("delete", "truncate", "flip"):
        _damage_file(kind, files, data)
    elif kind == "info_json":
        info = root / "meta" / "info.json"
        info.write_text(json.dumps(data.draw(mutated_json(json.loads(info.read_text())))))
    elif kind == "nan_action":
        _rewrite_parquet(data.draw(st.sampled_from(parquets)), lambda t: _list_column(
            t, "action", lambda v: [float("nan")] + list(v[1:])))
    elif kind == "short_action":
        _rewrite_parquet(data.draw(st.sampled_from(parquets)),
                         lambda t: _list_column(t, "action", lambda v: list(v[:-1])))
    elif kind == "long_state":
        _rewrite_parquet(data.draw(st.sampled_from(parquets)),
                         lambda t: _list_column(t, "observation.state", lambda v: list(v) + [0.0]))
    elif kind == "empty_episodes":
        _rewrite_parquet(data.draw(st.sampled_from(parquets)), lambda t: t.slice(0, 0))
    elif kind == "fps":
        info = root / "meta" / "info.json"
        d = json.loads(info.read_text())
        d["fps"] = data.draw(st.sampled_from([10, 0, -20, "20", None, 20.5]))
        info.write_text(json.dumps(d))


@given(fmt=st.sampled_from(["lerobot-v3", "lerobot-v2.1"]),
       kind=st.sampled_from(["delete", "truncate", "flip", "info_json", "nan_action",
                             "short_action", "long_state", "empty_episodes", "fps", "none"]),
       data=st.data())
@FAST
def test_lerobot_datasets(tmp_path, capsys, lerobot_sets, fmt, kind, data):
    sets, flags = lerobot_sets
    work = Path(tempfile.mkdtemp(dir=tmp_path))
    ds = work / "ds"
    shutil.copytree(sets[fmt], ds)
    _break(kind, ds, data)
    out = work / "out"
    rc = check("lerobot", ["demos", "--preset", "smoke", "--out", out, "--from-lerobot", ds,
                           *flags], capsys, out)
    if kind == "none":
        assert rc == 0
    if kind in ("nan_action", "short_action", "long_state", "fps"):
        assert rc == 2, kind


# ---------------------------------------------------------------------------------------
# checkpoint folders for eval --ckpt


@pytest.fixture(scope="module")
def saved_ckpt(tmp_path_factory):
    from test_checkpoint_standalone import _save

    folder = tmp_path_factory.mktemp("ckpt") / "ckpt"
    _save(folder)
    return folder


def _break_ckpt(kind: str, root: Path, data) -> None:
    files = sorted(p for p in root.rglob("*") if p.is_file())
    if kind in ("delete", "truncate", "flip"):
        _damage_file(kind, files, data)
    elif kind == "json":
        jsons = [p for p in files if p.suffix == ".json"]
        victim = data.draw(st.sampled_from(jsons))
        victim.write_text(json.dumps(data.draw(mutated_json(json.loads(victim.read_text())))))


@given(kind=st.sampled_from(["delete", "truncate", "flip", "json", "json", "none"]),
       data=st.data())
@FAST
def test_checkpoint_folders(tmp_path, capsys, monkeypatch, saved_ckpt, kind, data):
    from test_checkpoint_standalone import _FakeRollout

    with monkeypatch.context() as m:
        _FakeRollout(m)
        work = Path(tempfile.mkdtemp(dir=tmp_path))
        ckpt = work / "ckpt"
        shutil.copytree(saved_ckpt, ckpt)
        _break_ckpt(kind, ckpt, data)
        out = work / "out"
        rc = check("ckpt", ["eval", "--preset", "smoke", "--ckpt", ckpt, "--out", out,
                            "--tasks", "2", "--episodes", "1"], capsys, out)
    if kind == "none":
        assert rc == 0
