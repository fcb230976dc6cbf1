"""Contract: experiment.artifacts — atomic writes, atomic folder publish, DONE markers, resume."""

import dataclasses
import json
import os
import subprocess
import sys

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stagejax import config as C
from stagejax.errors import ConfigError
from stagejax.experiment import artifacts as art
from stagejax.experiment import steps
from stagejax.experiment.runner import RunOptions, Runner


def _listing(folder):
    return sorted(p.name for p in folder.iterdir())


class Boom(RuntimeError):
    pass


def test_crash_inside_a_write_leaves_no_half_file(tmp_path, monkeypatch):
    target = tmp_path / "a.json"
    art.atomic_write_json(target, {"v": 1})

    real_fsync = os.fsync

    def crash(fd):  # the data is in the temp file, the crash comes before os.replace
        raise Boom("disk gone")

    monkeypatch.setattr(os, "fsync", crash)
    with pytest.raises(Boom):
        art.atomic_write_bytes(target, b'{"v": 2, "half')
    monkeypatch.setattr(os, "fsync", real_fsync)
    assert json.loads(target.read_text()) == {"v": 1}  # old content intact
    assert _listing(tmp_path) == ["a.json"]  # no temp file left behind


def test_crash_inside_a_streaming_writer(tmp_path):
    target = tmp_path / "rows.csv"
    with pytest.raises(Boom):
        with art.atomic_writer(target) as f:
            f.write("a,b\n1,2\n")
            raise Boom("killed mid-write")
    assert _listing(tmp_path) == []
    with art.atomic_writer(target) as f:
        f.write("a,b\n")
    assert target.read_text() == "a,b\n"


def test_building_publishes_whole_folders_only(tmp_path):
    final = tmp_path / "step"
    with pytest.raises(Boom):
        with art.building(final) as tmp:
            (tmp / "part1.bin").write_bytes(b"x")
            raise Boom("killed while building")
    assert _listing(tmp_path) == []  # neither the final name nor a temp folder

    # an incomplete folder from an older crash is replaced as a whole
    final.mkdir()
    (final / "stale.bin").write_bytes(b"old")
    with art.building(final) as tmp:
        (tmp / "fresh.bin").write_bytes(b"new")
    assert _listing(final) == ["fresh.bin"]
    assert _listing(tmp_path) == ["step"]


def test_published_files_and_folders_have_the_umasks_permissions(tmp_path):
    """A result written atomically is as readable as one written with open(): mode 0o644 /
    0o755 under umask 022 (the temp files behind it start owner-only)."""
    old = os.umask(0o022)
    try:
        f = art.atomic_write_text(tmp_path / "a" / "episodes.csv", "x\n")
        with art.building(tmp_path / "step") as tmp:
            art.atomic_write_json(tmp / "DONE.json", {"hash": "h"})
    finally:
        os.umask(old)
    assert oct(f.stat().st_mode & 0o777) == oct(0o644)
    assert oct((tmp_path / "step").stat().st_mode & 0o777) == oct(0o755)
    assert oct((tmp_path / "step" / "DONE.json").stat().st_mode & 0o777) == oct(0o644)


def test_markers_decide_reuse(tmp_path):
    cfg = C.get_preset("smoke")
    key = art.artifact_key(cfg, {"data": None}, {"up": "abc"}, seed=101)
    folder = tmp_path / "demos"
    assert not art.check_complete(folder, key)  # missing
    folder.mkdir()
    (folder / art.DONE).write_text('{"hash": "12')  # a marker cut off by a crash
    assert art.read_marker(folder) is None and not art.check_complete(folder, key)
    art.write_config(folder, cfg)
    art.mark_done(folder, key, step="demos")
    assert art.check_complete(folder, key)
    assert art.is_complete(folder, art.hash_key(key))
    assert not art.is_complete(folder, "0" * 12)


def test_marker_from_another_config_names_file_and_fields(tmp_path):
    cfg = C.get_preset("smoke")
    other = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, demos_generated=7))
    folder = tmp_path / "demos"
    folder.mkdir()
    art.write_config(folder, other)
    art.mark_done(folder, art.artifact_key(other, {"data": None, "sim": None}), step="demos")
    key = art.artifact_key(cfg, {"data": None, "sim": None})
    with pytest.raises(ConfigError) as e:
        art.check_complete(folder, key)
    msg = str(e.value)
    assert str(folder / art.DONE) in msg and "data.demos_generated: 7 -> 2" in msg
    assert "--force" in msg and "sim." not in msg  # only the differing field is named
    assert art.check_complete(folder, key, force=True) is False  # force: rebuild


def test_marker_without_key_falls_back_to_saved_config(tmp_path):
    cfg = C.get_preset("smoke")
    other = dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim,
                                                          iterations=cfg.sim.iterations + 4))
    folder = tmp_path / "x"
    folder.mkdir()
    art.write_config(folder, other)
    art.atomic_write_json(folder / art.DONE, {"hash": "deadbeef0000"})
    with pytest.raises(ConfigError, match=rf"sim\.iterations: {cfg.sim.iterations + 4} -> "
                                          rf"{cfg.sim.iterations}"):
        art.check_complete(folder, art.artifact_key(cfg, {"sim": None}))


@settings(max_examples=30, deadline=None)
@given(a=st.dictionaries(st.sampled_from("abcd"), st.integers(0, 3), max_size=4),
       b=st.dictionaries(st.sampled_from("abcd"), st.integers(0, 3), max_size=4))
def test_key_differences_is_empty_exactly_for_equal_keys(a, b):
    diffs = art.key_differences({"config": {"s": a}}, {"config": {"s": b}})
    assert (diffs == []) == (a == b)
    assert len(diffs) == sum(a.get(k, None) != b.get(k, None) for k in set(a) | set(b))
    assert (art.hash_key({"s": a}) == art.hash_key({"s": b})) == (a == b)


def _thing(monkeypatch, build, seed=None, in_place=False, name="thing"):
    """A step record `name` (folder OUT/<name>, key: the data section and `seed`) whose job
    is `build(folder)`."""
    extra = (lambda cfg, cell: {"seed": seed}) if seed is not None else (lambda cfg, cell: {})
    monkeypatch.setitem(steps._RECORDS, name, steps.Step(
        name, lambda out, cfg, cell: out / name, lambda run, call: build(call.dest[()]),
        spec=lambda cell: {"data": None}, extra=extra, in_place=in_place))


def test_runner_step_reuses_redoes_and_refuses(tmp_path, monkeypatch):
    """A real step (a function that writes a file) through Runner.make."""
    cfg = C.get_preset("smoke")
    calls = []

    def build(tmp):
        calls.append(1)
        (tmp / "payload.txt").write_text(f"made {len(calls)}")

    r = Runner(cfg, RunOptions(out=tmp_path), stream=open(os.devnull, "w"))
    folder = tmp_path / "thing"
    key = art.artifact_key(cfg, {"data": None})
    _thing(monkeypatch, build)
    assert r.key("thing") == key
    r.make("thing")
    r.make("thing")
    assert len(calls) == 1  # second call reused it
    saved = json.loads((folder / art.CONFIG).read_text())
    assert C.from_dict(saved) == cfg  # the resolved config sits beside the result
    assert "thing" in json.loads((tmp_path / "timings.json").read_text())["steps"]

    def crashing(tmp):
        (tmp / "payload.txt").write_text("half")
        raise Boom("killed")

    other = art.artifact_key(cfg, {"data": None}, seed=1)
    _thing(monkeypatch, crashing, seed=1)
    assert r.key("thing") == other
    with pytest.raises(ConfigError, match="made by another config"):
        r.make("thing")
    r_force = Runner(cfg, RunOptions(out=tmp_path, force=True), stream=open(os.devnull, "w"))
    with pytest.raises(Boom):
        r_force.make("thing")
    assert (folder / "payload.txt").read_text() == "made 1"  # the crash changed nothing
    _thing(monkeypatch, build, seed=1)
    r_force.make("thing")
    assert (folder / "payload.txt").read_text() == "made 2"
    assert art.check_complete(folder, other)
    assert _listing(tmp_path) == ["thing", "timings.json"]


def test_stale_temps_of_dead_processes_are_cleaned(tmp_path):
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True).stdout.strip()
    (tmp_path / f".ckpt.building.{dead}.abc").mkdir()  # left by a killed run
    (tmp_path / f".eval.old.{dead}.123").mkdir()
    mine = tmp_path / f".ckpt.building.{os.getpid()}.xyz"  # a live piece is building it
    mine.mkdir()
    (tmp_path / "ckpt").mkdir()
    art.clean_stale_temps(tmp_path)
    assert _listing(tmp_path) == sorted([mine.name, "ckpt"])


@pytest.mark.parametrize("damage", ["truncate", "flip", "delete"])
def test_a_file_damaged_after_publication_makes_the_step_incomplete(tmp_path, capsys, damage):
    """DONE.json records each file's size and sha256: a truncated, altered or deleted file
    is named in one warning and the step is rebuilt, not reused."""
    cfg = C.get_preset("smoke")
    key = art.artifact_key(cfg, {"data": None})
    with art.publish_step(tmp_path / "step", cfg, key, "demos") as tmp:
        (tmp / "sub").mkdir()
        (tmp / "sub" / "a.bin").write_bytes(bytes(range(200)))
    folder = tmp_path / "step"
    assert art.check_complete(folder, key)
    victim = folder / "sub" / "a.bin"
    if damage == "truncate":
        victim.write_bytes(victim.read_bytes()[:100])
    elif damage == "flip":  # same size, one byte other
        data = bytearray(victim.read_bytes())
        data[50] ^= 0xFF
        victim.write_bytes(bytes(data))
    else:
        victim.unlink()
    assert not art.check_complete(folder, key)
    assert not art.is_complete(folder, art.hash_key(key))
    assert [p for p, _ in art.damaged_files(folder)] == [victim]
    err = capsys.readouterr().err
    assert err.count("warning:") == 1 and str(victim) in err and "rebuilding" in err
    (folder / "videos").mkdir()  # files added later (videos) are not part of the record
    (folder / "videos" / "x.mp4").write_bytes(b"v")
    assert [p for p, _ in art.damaged_files(folder)] == [victim]


def test_an_altered_marker_reads_as_no_marker(tmp_path):
    cfg = C.get_preset("smoke")
    key = art.artifact_key(cfg, {"data": None})
    folder = tmp_path / "step"
    folder.mkdir()
    art.mark_done(folder, key, step="demos")
    assert art.check_complete(folder, key)
    text = (folder / art.DONE).read_text()
    (folder / art.DONE).write_text(text.replace('"step": "demos"', '"step": "demoz"'))
    assert art.read_marker(folder) is None and not art.check_complete(folder, key)


def test_an_in_place_step_makes_a_damaged_file_again(tmp_path, monkeypatch):
    """The demos step resumes from the files it finds: a file damaged since publication is
    removed first, so the builder makes it again instead of keeping it."""
    cfg = C.get_preset("smoke")
    r = Runner(cfg, RunOptions(out=tmp_path), stream=open(os.devnull, "w"))
    made = []

    def build(folder):
        if not (folder / "task0.npz").exists():  # the resume rule of the demos builder
            made.append(1)
            (folder / "task0.npz").write_bytes(b"good data")

    folder = tmp_path / "demos"
    _thing(monkeypatch, build, in_place=True, name="demos")
    key = r.key("demos")
    r.make("demos")
    (folder / "task0.npz").write_bytes(b"bad! data")  # same size, other bytes
    r.make("demos")
    assert len(made) == 2 and (folder / "task0.npz").read_bytes() == b"good data"
    assert art.check_complete(folder, key)
