"""Fault injection on the `smoke` protocol (issue 27, item 1), against one uninterrupted
reference run (`direct` then `continuation`):

- kills: SIGKILL the run's process group inside each kind of step in turn (demos, corpus,
  pretrain, progress, source check, fine-tunes, evaluations, each arrangement's CSV assembly:
  `KILL_TARGETS`), a seeded random fraction of the step's reference wall after it starts,
  and resume with the same command each time; a kill is survived when the final
  `episodes.csv` of both arrangements is byte-identical to the reference and no step that had
  finished before the kill ran again (its DONE.json is unchanged at the end).
- corruptions: truncate / flip a byte in / delete one artifact of each kind in a copy of the
  reference, rerun; detected when the step is rebuilt (and the CSV equals the reference) or
  the run stops with one `error:` line naming the file; never a traceback.
- disk full: `--out` on a small tmpfs (root only): one `error:` line, no published step
  damaged, and once space is freed the rerun ends with the reference CSV.
- two runs: a second `direct` on a busy `--out` is refused at once naming the holder's pid;
  with `--wait` it queues and then reuses what the first made.
- NaN: a fine-tune at `--set train.lr=nan` stops with an error naming the step and publishes
  no checkpoint.
- fuzz: tests/test_fuzz_inputs.py (inputs tried, tracebacks).

    python benchmarks/faults.py [--only kills,corruptions,disk,two_runs,nan,fuzz] [--quick]
        [--seed 27] [--kills 12] [--work /tmp/stagejax-faults] [--reference DIR]

Prints a table and writes benchmarks/results/faults_cpu.json (`summary` holds the figures).
"""

from __future__ import annotations

import argparse
import json
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from stagejax.experiment import artifacts as art  # noqa: E402

SECTIONS = ("kills", "corruptions", "disk", "two_runs", "nan", "fuzz")
ARRANGEMENTS = ("direct", "continuation")


def env(work: Path) -> dict:
    e = dict(os.environ, PYTHONPATH=str(ROOT))
    # one compilation cache for every run here: a resumed run compiles nothing again
    e.setdefault("STAGEJAX_JAX_CACHE", str(work / "jaxcache"))
    return e


def argv(command: str, out: Path, *extra) -> list[str]:
    return [sys.executable, "-m", "stagejax.run", command, "--preset", "smoke", "--out", str(out),
            *map(str, extra)]


def cli(work, command, out, *extra, timeout=3600) -> dict:
    t = time.perf_counter()
    p = subprocess.run(argv(command, out, *extra), cwd=ROOT, env=env(work), capture_output=True,
                       text=True, timeout=timeout)
    return {"rc": p.returncode, "out": p.stdout, "err": p.stderr,
            "wall_s": round(time.perf_counter() - t, 1)}


def protocol(work, out, arrangements=ARRANGEMENTS) -> list[dict]:
    res = []
    for a in arrangements:
        res.append(cli(work, a, out))
        if res[-1]["rc"] != 0:
            break
    return res


def csvs(out: Path) -> dict:
    return {a: (out / a / "episodes.csv").read_bytes() if (out / a / "episodes.csv").is_file()
            else None for a in ARRANGEMENTS}


def markers(out: Path) -> dict:
    return {str(p.relative_to(out)): p.read_bytes() for p in out.rglob(art.DONE)
            if not any(part.startswith(".") for part in p.relative_to(out).parts)}


def error_lines(text: str) -> list[str]:
    return [ln for ln in text.splitlines() if ln.startswith("error: ")]


# ---------------------------------------------------------------------------------------


def reference(work: Path, given: Path | None) -> tuple[Path, float | None]:
    if given is not None:
        return given, None
    ref = work / "reference"
    t = time.perf_counter()
    res = protocol(work, ref)
    if res[-1]["rc"] != 0:
        raise SystemExit(f"reference run failed:\n{res[-1]['err'][-3000:]}")
    return ref, round(time.perf_counter() - t, 1)


def _phase(log_text: str) -> str:
    tags = re.findall(r"^\[([^\]]+)\]", log_text, flags=re.M)
    return tags[-1] if tags else "startup"


# Where the kills land: one point in each kind of step of the run, in its order (the issue's
# list: demos, corpus, pretrain, progress, the source check, fine-tunes, evaluations, the CSV
# assembly and table of each arrangement). A target is a log line that starts the step; the
# kill comes a seeded random fraction of the step's reference wall time after it, so it
# lands inside the step's work (the assembly: at once, it takes milliseconds).
KILL_TARGETS = (
    "demos", "corpus", "pretrain", "progress", "source check",
    "direct/101/original/train", "direct/101/original/eval", "direct/202/taskctx/train",
    "assemble direct", "continuation/101/original/train", "continuation/202/stage_state/eval",
    "assemble continuation",
)


def _trigger(target: str) -> re.Pattern:
    if target.startswith("assemble "):  # the arrangement's last progress line (n/n cells)
        return re.compile(rf"^\[{target.split()[1]} (\d+)/\1 \|", re.M)
    return re.compile(rf"^\[{re.escape(target)}\] building", re.M)


def _reference_walls(ref: Path) -> dict:
    try:
        steps = json.loads((ref / "timings.json").read_text())["steps"]
    except (OSError, ValueError, KeyError):
        return {}
    return {k: float(v.get("wall_s") or 0) for k, v in steps.items()}


def kills(work: Path, ref: Path, n: int, rng: random.Random, ref_wall: float) -> dict:
    """One folder, killed n times over its run and resumed with the same command each time:
    kill i lands inside target i (`KILL_TARGETS`, spread evenly when n differs from their
    number), a seeded fraction of that step's reference wall after the step starts."""
    out = work / "kills"
    shutil.rmtree(out, ignore_errors=True)
    shell = " && ".join(" ".join(f"'{w}'" for w in argv(a, out)) for a in ARRANGEMENTS)
    walls = _reference_walls(ref)
    idx = [round(i * (len(KILL_TARGETS) - 1) / max(n - 1, 1)) for i in range(n)]
    plan = [KILL_TARGETS[i] for i in idx]
    records, before = [], []
    p = None
    for i in range(n + 1):  # n kills, then the final run to the end
        log = work / f"kills-{i}.log"
        with open(log, "w") as f:
            p = subprocess.Popen(["sh", "-c", shell], cwd=ROOT, env=env(work), stdout=f,
                                 stderr=subprocess.STDOUT, start_new_session=True)
        if i == n:
            p.wait()
            break
        target = plan[i]
        pattern = _trigger(target)
        while p.poll() is None and not pattern.search(log.read_text()):
            time.sleep(0.1)
        if p.poll() is not None:  # the run ended before reaching the target
            records.append({"kill": i + 1, "target": target, "missed": "run ended first"})
            break
        frac = rng.uniform(0.1, 0.9)
        delay = 0.0 if target.startswith("assemble ") else frac * walls.get(target, 5.0)
        deadline = time.perf_counter() + delay
        while p.poll() is None and time.perf_counter() < deadline:
            time.sleep(0.05)
        if p.poll() is not None:
            records.append({"kill": i + 1, "target": target, "missed": "run ended first"})
            break
        before.append(markers(out))
        os.killpg(p.pid, signal.SIGKILL)
        p.wait()
        records.append({"kill": i + 1, "target": target, "after_s": round(delay, 2),
                        "phase": _phase(log.read_text())})
        print(f"  kill {i + 1}: {target} (+{delay:.1f}s, last line tag "
              f"{records[-1]['phase']!r})", flush=True)
    final_rc = p.returncode if p is not None else None
    same = csvs(out) == csvs(ref)
    end = markers(out)
    landed = [r for r in records if "missed" not in r]
    for rec, had in zip(landed, before):
        rerun = sorted(k for k, v in had.items() if end.get(k) != v)
        rec["steps_run_again"] = rerun
        rec["survived"] = bool(same and final_rc == 0 and not rerun)
    return {"tried": len(landed), "survived": sum(r["survived"] for r in landed),
            "missed": len(records) - len(landed), "final_rc": final_rc, "csv_identical": same,
            "kills": records, "targets": plan}


# (kind, path under the run folder); the seeds and interfaces are the smoke preset's
CORRUPTIONS = [
    ("demo file", "demos/task2.npz"),
    ("annotations", "demos/annotations.json"),
    ("norm stats", "demos/norm_stats.json"),
    ("corpus", "pretrain/corpus/corpus.json"),
    ("checkpoint tensors", "pretrain/ckpt/model.safetensors"),
    ("checkpoint tensors", "direct/101/original/ckpt/model.safetensors"),
    ("checkpoint config", "direct/202/taskctx/ckpt/config.json"),
    ("checkpoint config", "progress/ckpt/config.json"),
    ("training state", "direct/101/original/ckpt/training_state/optimizer.safetensors"),
    ("DONE marker", "direct/101/stage_state/eval/DONE.json"),
    ("DONE marker", "pretrain/ckpt/DONE.json"),
    ("eval records", "direct/202/original/eval/records.npz"),
    ("eval CSV", "direct/101/taskctx/eval/episodes.csv"),
    ("eval records", "continuation/101/taskctx/eval/records.npz"),
    ("CSV", "direct/episodes.csv"),
    ("CSV", "continuation/episodes.csv"),
]
DAMAGES = ("truncate", "flip", "delete")


def damage(path: Path, how: str) -> None:
    data = path.read_bytes()
    if how == "truncate":
        path.write_bytes(data[:len(data) // 2])
    elif how == "flip":
        buf = bytearray(data)
        buf[len(buf) // 2] ^= 0xFF
        path.write_bytes(bytes(buf))
    else:
        path.unlink()


def corruptions(work: Path, ref: Path, quick: bool, rng: random.Random) -> dict:
    cases = []
    for kind, rel in CORRUPTIONS:
        if not (ref / rel).is_file():
            cases.append({"kind": kind, "file": rel, "skipped": "not in the reference run"})
            continue
        for how in ([rng.choice(DAMAGES)] if quick else DAMAGES):
            out = work / "corrupt"
            shutil.rmtree(out, ignore_errors=True)
            shutil.copytree(ref, out, symlinks=True)
            (out / ".lock").unlink(missing_ok=True)
            damage(out / rel, how)
            arrangements = ("continuation",) if rel.startswith("continuation/") else ARRANGEMENTS
            res = protocol(work, out, arrangements)
            text = "".join(r["out"] + r["err"] for r in res)
            last = res[-1]
            folder = str((out / rel).parent)
            errors = error_lines(last["err"])
            if "Traceback" in text:
                verdict = "traceback"
            elif last["rc"] == 0:
                rebuilt = (f"building {folder}" in text or f"warning: {out / rel}" in text
                           or rel.endswith("/episodes.csv") and rel.count("/") == 1)
                same = all(csvs(out)[a] == csvs(ref)[a] for a in arrangements)
                verdict = ("rebuilt" if rebuilt and same else
                           "rebuilt, CSV differs" if rebuilt else "silently reused")
            elif last["rc"] == 2 and len(errors) == 1 and (rel in errors[0] or folder in errors[0]):
                verdict = "error naming the file"
            else:
                verdict = f"rc {last['rc']}: {errors or last['err'][-300:]}"
            detected = verdict in ("rebuilt", "error naming the file")
            cases.append({"kind": kind, "file": rel, "damage": how, "verdict": verdict,
                          "detected": detected, "wall_s": round(sum(r["wall_s"] for r in res), 1)})
            print(f"  {how:8s} {rel}: {verdict}", flush=True)
    tried = [c for c in cases if "detected" in c]
    return {"tried": len(tried), "detected": sum(c["detected"] for c in tried), "cases": cases}


def _unmount(path: Path) -> None:
    subprocess.run(["umount", str(path)], capture_output=True)


def disk_full(work: Path, ref: Path) -> dict:
    mnt = work / "tmpfs"
    _unmount(mnt)
    shutil.rmtree(mnt, ignore_errors=True)
    mnt.mkdir(parents=True)
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64m", "tmpfs", str(mnt)]).returncode:
        return {"ok": False, "skipped": "cannot mount a tmpfs (needs root)"}
    try:
        out = mnt / "run"
        # the reference without its evaluations and CSVs: what is left to write must not fit
        shutil.copytree(ref, out, ignore=shutil.ignore_patterns("eval", "continuation",
                                                                 "episodes.csv", ".lock"))
        used = int(subprocess.run(["du", "-sk", str(mnt)], capture_output=True,
                                  text=True).stdout.split()[0])
        size_k = used + 48
        subprocess.run(["mount", "-o", f"remount,size={size_k}k", str(mnt)], check=True)
        full = cli(work, "direct", out)
        errors = error_lines(full["err"])
        damaged = [str(p) for m in out.rglob(art.DONE) for p, _ in art.damaged_files(m.parent)]
        half = [str(p) for p in out.rglob("*") if ".building." in p.name]
        subprocess.run(["mount", "-o", "remount,size=64m", str(mnt)], check=True)
        again = cli(work, "direct", out)
        same = csvs(out)["direct"] == csvs(ref)["direct"]
        ok = (full["rc"] == 2 and len(errors) == 1 and "no space" in errors[0]
              and "Traceback" not in full["err"] and not damaged and again["rc"] == 0 and same)
        return {"ok": ok, "tmpfs_kb": size_k, "rc": full["rc"], "error": errors,
                "damaged_published": damaged, "temp_folders_left": half,
                "resume_rc": again["rc"], "csv_identical_after_resume": same,
                "wall_s": full["wall_s"] + again["wall_s"]}
    finally:
        _unmount(mnt)


def two_runs(work: Path, ref: Path) -> dict:
    out = work / "two"
    shutil.rmtree(out, ignore_errors=True)
    shutil.copytree(ref, out)
    (out / ".lock").unlink(missing_ok=True)
    shutil.rmtree(out / "direct" / "202" / "stage_state" / "eval")  # so the first run works a while
    first = subprocess.Popen(argv("direct", out), cwd=ROOT, env=env(work), stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True, start_new_session=True)
    lock = out / ".lock"
    while first.poll() is None and f'"pid": {first.pid}' not in (
            lock.read_text() if lock.is_file() else ""):
        time.sleep(0.2)
    second = cli(work, "direct", out)
    waiting = subprocess.Popen(argv("direct", out, "--wait"), cwd=ROOT, env=env(work),
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    first_out, first_err = first.communicate()
    wait_out, wait_err = waiting.communicate()
    errors = error_lines(second["err"])
    refused = (second["rc"] == 2 and len(errors) == 1 and f"pid {first.pid}" in errors[0])
    waited = waiting.returncode == 0 and "waiting for" in wait_out + wait_err
    # the queued run reused what the first made: it built nothing
    reused_only = "building" not in wait_out
    same = csvs(out)["direct"] == csvs(ref)["direct"]
    return {"ok": bool(refused and first.returncode == 0 and waited and reused_only and same),
            "refused_error": errors, "refused_in_s": second["wall_s"],
            "first_rc": first.returncode, "waited": waited, "waiter_built_nothing": reused_only,
            "csv_identical": same}


def nan(work: Path, ref: Path) -> dict:
    out = work / "nan"
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    for part in ("demos", "pretrain", "progress"):
        shutil.copytree(ref / part, out / part)
    # --only train: the fine-tune alone (an lr of NaN would also make the progress model,
    # whose key holds train.lr, "another config"); the fine-tune's first step is then NaN
    res = cli(work, "direct", out, "--set", "train.lr=nan", "--seeds", "101,",
              "--interfaces", "original", "--only", "train")
    errors = error_lines(res["err"])
    published = [str(p) for p in (out / "direct").rglob(art.DONE)] if (out / "direct").exists() \
        else []
    named = bool(errors) and re.search(r"not finite at step \d+", errors[0]) is not None
    ok = res["rc"] == 2 and len(errors) == 1 and named and not published \
        and "Traceback" not in res["err"]
    return {"ok": ok, "rc": res["rc"], "error": errors, "published": published,
            "wall_s": res["wall_s"]}


def fuzz(work: Path) -> dict:
    counts = work / "fuzz_counts.json"
    counts.unlink(missing_ok=True)
    t = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                        "tests/test_fuzz_inputs.py"], cwd=ROOT, capture_output=True, text=True,
                       env=dict(env(work), HYPOTHESIS_PROFILE="ci",
                                STAGEJAX_FUZZ_COUNTS=str(counts)))
    c = json.loads(counts.read_text()) if counts.is_file() else {}
    return {"ok": p.returncode == 0, "inputs": c.get("inputs", 0),
            "tracebacks": c.get("tracebacks", 0) if p.returncode == 0 or c else None,
            "by_kind": c.get("by_kind", {}), "pytest": p.stdout.strip().splitlines()[-1:],
            "wall_s": round(time.perf_counter() - t, 1)}


# ---------------------------------------------------------------------------------------


def main(argv_=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", default=",".join(SECTIONS),
                    help=f"comma-separated sections ({','.join(SECTIONS)})")
    ap.add_argument("--quick", action="store_true",
                    help="one damage per artifact (drawn with --seed) instead of all three")
    ap.add_argument("--seed", type=int, default=27, help="draws the kill times and damages")
    ap.add_argument("--kills", type=int, default=12)
    ap.add_argument("--work", type=Path, default=Path("/tmp/stagejax-faults"))
    ap.add_argument("--reference", type=Path, default=None,
                    help="an existing uninterrupted smoke run folder (both arrangements)")
    ap.add_argument("--reference-wall", type=float, default=None,
                    help="its wall seconds (spreads the kills; default: measured)")
    ap.add_argument("--json", type=Path, default=ROOT / "benchmarks/results/faults_cpu.json")
    a = ap.parse_args(argv_)
    only = [s.strip() for s in a.only.split(",") if s.strip()]
    bad = [s for s in only if s not in SECTIONS]
    if bad:
        ap.error(f"unknown section(s) {bad}; choose from {SECTIONS}")
    a.work.mkdir(parents=True, exist_ok=True)
    rng = random.Random(a.seed)
    t0 = time.perf_counter()
    result = {"preset": "smoke", "seed": a.seed, "quick": a.quick, "sections": only,
              "command": " ".join(["python", "benchmarks/faults.py", *(argv_ or sys.argv[1:])])}
    needs_ref = [s for s in only if s not in ("fuzz",)]
    if needs_ref:
        print("[faults] reference run", flush=True)
        ref, wall = reference(a.work, a.reference)
        result["reference"] = {"folder": str(ref), "wall_s": wall or a.reference_wall}
    sections = {}

    def write(done: bool) -> None:
        """The JSON after every section, so that a run cut short leaves its figures so far."""
        g = sections.get
        result["summary"] = {
            "kills_tried": g("kills", {}).get("tried"),
            "kills_survived": g("kills", {}).get("survived"),
            "corruptions_tried": g("corruptions", {}).get("tried"),
            "corruptions_detected": g("corruptions", {}).get("detected"),
            "disk_full_ok": g("disk", {}).get("ok"),
            "two_runs_ok": g("two_runs", {}).get("ok"),
            "nan_ok": g("nan", {}).get("ok"),
            "fuzz_inputs": g("fuzz", {}).get("inputs"),
            "fuzz_tracebacks": g("fuzz", {}).get("tracebacks"),
        }
        result["partial"] = not done or set(only) != set(SECTIONS)
        result["sections_done"] = list(sections)
        result["wall_s"] = round(time.perf_counter() - t0, 1)
        result["sections_detail"] = sections
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps(result, indent=2, sort_keys=True) + "\n")

    for name in only:
        print(f"[faults] {name}", flush=True)
        t = time.perf_counter()
        # The damage cases need markers written by this code: after the kills, their folder
        # (a whole run, its CSVs checked against the reference) is the base for the others.
        k = sections.get("kills", {})
        base = a.work / "kills" if k.get("final_rc") == 0 and k.get("csv_identical") else ref
        if name != "kills" and needs_ref:
            result.setdefault("base", {})[name] = str(base)
        if name == "kills":
            sections[name] = kills(a.work, ref, a.kills, rng,
                                   a.reference_wall or result["reference"]["wall_s"] or 600)
        elif name == "corruptions":
            sections[name] = corruptions(a.work, base, a.quick, rng)
        elif name == "disk":
            sections[name] = disk_full(a.work, base)
        elif name == "two_runs":
            sections[name] = two_runs(a.work, base)
        elif name == "nan":
            sections[name] = nan(a.work, base)
        else:
            sections[name] = fuzz(a.work)
        sections[name]["section_wall_s"] = round(time.perf_counter() - t, 1)
        write(done=False)
    write(done=True)
    print("\n| figure | value |\n|---|---|")
    for k, v in result["summary"].items():
        print(f"| {k} | {v} |")
    print(f"\n{a.json} ({'partial: ' + ','.join(only) if result['partial'] else 'all sections'}; "
          f"{result['wall_s']:.0f}s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
