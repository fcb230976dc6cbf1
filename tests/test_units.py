"""Seed units (issue 32): one seed's unit, its bundle, and bundles merged into the report.

The fast tests run the real CLI, runner, packing and merge on stand-in jobs
(`tests/unit_fakes.py`: results that follow from what each step was built from, as the real
jobs' do): two `smoke` units merged give the same episodes CSVs, byte for byte, as one
`--seeds 101,202` run. The slow test does the same with the real jobs (MJX, training,
closed-loop evaluation), the units reusing the run's shared steps (`--shared-from`)."""

import json
import os
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import pytest

import unit_fakes
from stagejax import config as C
from stagejax import run
from stagejax.errors import ConfigError, InputError
from stagejax.experiment import units, units_merge

ROOT = Path(__file__).resolve().parents[1]
CSVS = ("direct/episodes.csv", "continuation/episodes.csv")


def _main(*argv) -> int:
    return run.main([str(a) for a in argv])


@pytest.fixture(scope="module")
def faked(tmp_path_factory):
    """A faked smoke run with seeds 101,202 (`direct` then `continuation`), and the two units
    101 and 202 run one after the other in one units folder (the second reuses the first's
    shared steps), each bundled."""
    mp = pytest.MonkeyPatch()
    mp.setenv("STAGEJAX_JAX_CACHE", "off")
    unit_fakes.install(mp)
    tmp = tmp_path_factory.mktemp("units")
    full, units_run, bundles = tmp / "full", tmp / "units-run", tmp / "bundles"
    for command in ("direct", "continuation"):
        assert _main(command, "--preset", "smoke", "--seeds", "101,202", "--out", full) == 0
    for seed in (101, 202):
        assert _main("unit", "--preset", "smoke", "--seed", seed, "--out", units_run,
                     "--bundle", bundles / f"smoke-{seed}") == 0
    yield tmp, full, units_run, bundles
    mp.undo()


def test_two_units_merge_to_the_runs_csvs_byte_for_byte(faked, tmp_path):
    tmp, full, _, bundles = faked
    out = tmp_path / "merged"
    assert _main("report", "--units", bundles, "--out", out) == 0
    for rel in CSVS:
        assert (out / rel).read_bytes() == (full / rel).read_bytes(), rel
    # the config beside each CSV is the run's too (the units' config with their seeds)
    assert (out / "direct" / "config.json").read_bytes() == (full / "direct" / "config.json").read_bytes()
    # the headers say how many of the preset's seeds are in, and where each came from
    table = (out / "direct" / "table.md").read_text()
    assert "Units: 2 of 2 seeds: 101 (cpu, commit `" in table and "), 202 (cpu" in table
    assert "Shared steps differ" not in table
    assert "## Units" in (out / "direct" / "report.md").read_text()
    assert (out / "pretrain" / "quality" / units.SOURCE_QUALITY_FILE).is_file()


def test_one_unit_is_one_of_the_studys_seeds_in_the_header(faked, tmp_path):
    _, _, _, bundles = faked
    one = tmp_path / "one"
    shutil.copytree(bundles / "smoke-202", one / "smoke-202")
    out = tmp_path / "merged"
    assert _main("report", "--units", one, "--out", out) == 0
    rows = (out / "direct" / "episodes.csv").read_text().splitlines()[1:]
    assert rows and {r.split(",")[2] for r in rows} == {"1"}  # run 1: its only seed
    note = (out / "README_tables.md").read_text()
    assert "Units: 1 of 2 seeds: 202 (cpu" in note and "not yet 101" in note


def test_bundles_are_small_flat_and_say_what_made_them(faked):
    _, full, units_run, bundles = faked
    for seed in (101, 202):
        b = bundles / f"smoke-{seed}"
        files = list(b.iterdir())
        assert len(files) <= units.MAX_FILES and all(p.is_file() for p in files)
        assert all(p.stat().st_size <= units.MAX_FILE_BYTES for p in files)
        info = json.loads((b / "unit.json").read_text())
        assert info["seed"] == seed and info["study_seeds"] == [101, 202]
        assert info["preset"] == "smoke" and info["card"] == "cpu" and info["commit"]
        assert set(info["libraries"]) >= {"jax", "mujoco", "python"}
        assert set(info["digests"]) == {"demos", "corpus", "source", "progress"}
        assert all(info["digests"].values())
        assert info["episodes"] == {"direct": 12, "continuation": 12}
        assert any(n.startswith(f"direct/{seed}/") for n in info["steps"])
        other = {101: 202, 202: 101}[seed]
        assert not any(f"/{other}/" in n for n in info["steps"])  # not the other seed's steps
    one, two = (json.loads((bundles / f"smoke-{s}" / "unit.json").read_text()) for s in (101, 202))
    assert one["config_hash"] == two["config_hash"]
    assert one["digests"] == two["digests"]  # the same shared steps (the second reused them)
    assert not one["steps"]["demos"]["reused"] and two["steps"]["demos"]["reused"]
    # the full run's shared steps are the same files (the seed list is in no digest)
    assert units.digests(units.folder_entries(full)) == one["digests"]


def test_the_config_hash_ignores_the_seed_list_only():
    smoke = C.get_preset("smoke")
    more = C.override(smoke, ["train.seeds=101,202,303,404"])
    assert units.unit_config_hash(smoke) == units.unit_config_hash(more)
    assert units.unit_config_hash(smoke) != units.unit_config_hash(
        C.override(smoke, ["train.lr=0.001"]))
    assert "seeds" not in units.unit_config(smoke)["train"]


def test_digests_from_a_sha256sum_listing_equal_the_folders(faked, tmp_path):
    _, full, _, _ = faked
    if shutil.which("sha256sum") is None:
        pytest.skip("no sha256sum")
    files = sorted(str(p.relative_to(full)) for p in full.rglob("*") if p.is_file())
    rel = subprocess.run(["sha256sum", *files], cwd=full, capture_output=True, text=True,
                         check=True).stdout
    absolute = subprocess.run(["sha256sum", *[str(full / f) for f in files]],
                              capture_output=True, text=True, check=True).stdout
    want = units.digests(units.folder_entries(full))
    assert units.digests(units.listing_entries(rel)) == want
    assert units.digests(units.listing_entries(absolute)) == want  # its root found
    # the module doc's shell line gives the demos digest
    shell = ("find demos -maxdepth 1 -type f ! -name DONE.json ! -name config.json ! -name "
             "manifest.json | LC_ALL=C sort | xargs sha256sum | sha256sum")
    out = subprocess.run(["bash", "-c", shell], cwd=full, capture_output=True, text=True,
                         check=True).stdout.split()[0]
    assert out == want["demos"]
    with pytest.raises(InputError, match="listing line 1"):
        units.listing_entries("not a listing\n")


def test_pack_only_bundles_a_finished_read_only_run_folder(faked, tmp_path):
    _, full, _, bundles = faked
    ro = tmp_path / "ro"
    shutil.copytree(full, ro)
    for p in [ro, *ro.rglob("*")]:
        p.chmod(p.stat().st_mode & ~(stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH))
    try:
        assert _main("unit", "--pack-only", "--out", ro, "--seed", 202,
                     "--bundle", tmp_path / "b202") == 0
    finally:
        for p in [ro, *ro.rglob("*")]:
            p.chmod(p.stat().st_mode | stat.S_IWUSR)
    for name in (*units.CSV_FILES.values(), units.SOURCE_QUALITY_FILE):
        assert (tmp_path / "b202" / name).read_bytes() == (bundles / "smoke-202" / name).read_bytes()
    info = json.loads((tmp_path / "b202" / "unit.json").read_text())
    unit = json.loads((bundles / "smoke-202" / "unit.json").read_text())
    assert info["pack_only"] and info["config_hash"] == unit["config_hash"]
    assert info["digests"] == unit["digests"] and info["provenance_from"] == "timings.json"
    assert info["wall_s"] is None
    # What benchmarks/gpu_slot.py brings back (the CSVs, timings.json, run.json, no config),
    # the command line's config and a listing for the digests of files it lacks.
    bare = tmp_path / "bare"
    for rel in (*CSVS, "timings.json"):
        (bare / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(full / rel, bare / rel)
    (bare / "run.json").write_text(json.dumps({"card": "NVIDIA H100 80GB HBM3",
                                               "git_commit": "abc1234", "platform": "gpu"}))
    listing = tmp_path / "listing.txt"
    listing.write_text("".join(f"{h}  ./{rel}\n" for rel, h in units.folder_entries(full).items()))
    assert _main("unit", "--pack-only", "--preset", "smoke", "--out", bare, "--seed", 101,
                 "--listing", listing, "--bundle", tmp_path / "b101") == 0
    got = json.loads((tmp_path / "b101" / "unit.json").read_text())
    assert got["digests"] == unit["digests"] and got["config_hash"] == unit["config_hash"]
    assert got["card"] == "NVIDIA H100 80GB HBM3" and got["provenance_from"] == "run.json"
    assert got["study_seeds"] == [101, 202] and got["seed"] == 101


def test_pack_only_refuses_seeds_that_trained_together(tmp_path):
    cfg = C.to_dict(C.override(C.get_preset("smoke"), ["train.group=all"]))
    (tmp_path / "direct").mkdir()
    (tmp_path / "direct" / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(ConfigError, match="trained or evaluated together"):
        units.pack_only(tmp_path, 101, tmp_path / "b", flags_config=None)


def _edited_copy(src: Path, dest: Path, edit) -> Path:
    shutil.copytree(src, dest)
    info = json.loads((dest / "unit.json").read_text())
    edit(info)
    info["config_hash"] = units.unit_config_hash(info["config"])
    (dest / "unit.json").write_text(json.dumps(info))
    return dest


def test_merge_refuses_other_configs_and_a_seed_twice_naming_the_bundles(faked, tmp_path, capsys):
    _, _, _, bundles = faked
    mixed = tmp_path / "mixed"
    shutil.copytree(bundles / "smoke-101", mixed / "a-101")
    _edited_copy(bundles / "smoke-202", mixed / "b-202",
                 lambda i: i["config"]["train"].update(lr=0.5))
    assert _main("report", "--units", mixed, "--out", tmp_path / "m1") == 2
    err = capsys.readouterr().err
    assert "different configs" in err and "a-101" in err and "b-202" in err
    assert not (tmp_path / "m1").exists()  # refused before anything is written
    twice = tmp_path / "twice"
    shutil.copytree(bundles / "smoke-101", twice / "x")
    shutil.copytree(bundles / "smoke-101", twice / "y")
    with pytest.raises(ConfigError, match=r"seed 101: .*twice/x, .*twice/y"):
        units_merge.merge(twice, tmp_path / "m2")


def test_differing_shared_steps_are_merged_and_flagged_with_their_digests(faked, tmp_path):
    _, full, _, bundles = faked
    other = tmp_path / "other"
    shutil.copytree(bundles / "smoke-101", other / "smoke-101")
    _edited_copy(bundles / "smoke-202", other / "smoke-202",
                 lambda i: i["digests"].update(demos="ab" * 32))
    out = tmp_path / "merged"
    assert _main("report", "--units", other, "--out", out) == 0
    assert (out / CSVS[0]).read_bytes() == (full / CSVS[0]).read_bytes()
    record = json.loads((out / "units.json").read_text())
    assert list(record["digests_differ"]) == ["demos"]
    assert record["digests_differ"]["demos"]["ab" * 32] == [202]
    block = (out / "README_tables.md").read_text()
    assert f"Shared steps differ between units: demos `{record['units'][0]['digests']['demos'][:12]}` " \
           f"(101), `{'ab' * 6}` (202)." in block
    assert "Shared steps differ between units (demos)" in (out / "direct" / "table.md").read_text()


def test_a_changed_bundle_file_is_refused(faked, tmp_path):
    _, _, _, bundles = faked
    b = tmp_path / "b"
    shutil.copytree(bundles / "smoke-101", b)
    with open(b / units.CSV_FILES["direct"], "a") as f:
        f.write("\n")
    with pytest.raises(InputError, match="direct_episodes.csv: content differs"):
        units.load_bundle(b)


def test_readme_tables_from_merged_units(faked, tmp_path):
    _, _, _, bundles = faked
    readme = tmp_path / "README.md"
    shutil.copy(ROOT / "README.md", readme)
    out = tmp_path / "results"
    assert _main("report", "--units", bundles, "--out", out, "--readme", readme) == 0
    text = readme.read_text()
    assert "Units: 2 of 2 seeds: 101 (cpu" in text
    assert _main("report", "--out", out, "--readme", readme, "--check") == 0
    assert _main("report", "--units", bundles, "--out", out, "--readme", readme, "--check") == 2


def test_unit_command_line_errors(tmp_path, capsys):
    assert _main("unit", "--preset", "smoke", "--out", tmp_path / "o") == 2
    assert "--seed S" in capsys.readouterr().err
    assert _main("unit", "--preset", "smoke", "--seed", 303, "--out", tmp_path / "o") == 2
    assert "not one of the study's seeds 101,202" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
    assert _main("unit", "--preset", "smoke", "--plan", "--seeds", "3") == 0
    plan = json.loads(capsys.readouterr().out)
    assert plan["study_seeds"] == [101, 202, 303] and plan["out"] == "runs/smoke-units"
    assert plan["config_hash"] == units.unit_config_hash(C.get_preset("smoke"))


# ----------------------------------------------------------------------------- end to end


@pytest.mark.slow
def test_real_smoke_units_merge_to_the_runs_csvs(tmp_path):
    """The smoke protocol with the real jobs, then its two seeds as units on the run's shared
    steps, merged: the same CSVs byte for byte (every smoke cell is trained and evaluated on
    its own, `train.group` = `rollout.eval_group` = cell, so no cell sees the other seed)."""
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "STAGEJAX_JAX_CACHE": str(tmp_path / "jax"),
           "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}

    def cli(*args):
        proc = subprocess.run([sys.executable, "-m", "stagejax.run", *map(str, args)], env=env,
                              capture_output=True, text=True, timeout=3600)
        assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]

    full = tmp_path / "full"
    for command in ("direct", "continuation"):
        cli(command, "--preset", "smoke", "--seeds", "101,202", "--out", full)
    for seed in (101, 202):
        cli("unit", "--preset", "smoke", "--seed", seed, "--out", tmp_path / f"u{seed}",
            "--shared-from", full, "--bundle", tmp_path / "bundles" / f"smoke-{seed}")
    cli("report", "--units", tmp_path / "bundles", "--out", tmp_path / "merged")
    for rel in CSVS:
        assert (tmp_path / "merged" / rel).read_bytes() == (full / rel).read_bytes(), rel
