"""Time the whole protocol: `direct`, `continuation` (and `matched`) for a preset, from scratch.

    python benchmarks/protocol.py --preset smoke            # CPU check
    python benchmarks/protocol.py --preset paper            # one GPU (the issue-7 target)
    python benchmarks/protocol.py --preset paper --devices 8
    python benchmarks/protocol.py --preset smoke --arrangements direct,continuation,matched
    timeout 540 python benchmarks/protocol.py --preset paper --out OUT --resume   # in pieces

With `--resume` the run may be cut into calls (a machine that kills jobs after 10 minutes):
each call appends its wall time to OUT/protocol_calls.json, also when it is stopped by
SIGTERM (`timeout`), and the runner reuses every finished step. The table and JSON are written
by the call that completes the run's arrangements; their total is the sum of all calls' walls.

Prints a table of every step (demos, corpus, pretrain, progress, each fine-tune, each
evaluation): wall time, compile time (JAX's compile events), peak device memory, evaluation env
steps/s; and writes it to benchmarks/results/protocol_<preset>_<device>.json with the card's
name, and the same JSON to OUT/run.json, beside the CSVs, where `stagejax.run report` reads the
date, card and wall time that head the README tables. The run's own output folder keeps
OUT/timings.json and the CSVs and tables. The call that completes the run writes
OUT/protocol_done.json last (its arguments, total wall, calls): `benchmarks/gpu_slot.py`'s
signal that the run is done.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DONE_MARKER = "protocol_done.json"  # written last by a call that completes the run
HARD_EXIT = False  # as a script, SIGTERM ends the process at once (in-process callers: SystemExit)
sys.path.insert(0, str(ROOT))


def _slug(text: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", text.lower()).strip("-") or "device"


def _count_files(path: Path | None) -> int:
    if path is None or not path.is_dir():
        return 0
    return sum(len(files) for _, _, files in os.walk(path))


def _gib(b):
    return None if b is None else round(b / 2**30, 3)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="auto")
    p.add_argument("--out", type=Path, default=None,
                   help="output folder; must be empty or absent (default: a fresh temp folder)")
    p.add_argument("--devices", type=int, default=None)
    p.add_argument("--cold", action="store_true",
                   help="disable JAX's persistent compilation cache (cold compile times)")
    p.add_argument("--results", type=Path, default=ROOT / "benchmarks" / "results")
    p.add_argument("--resume", action="store_true",
                   help="continue a run in --out cut by an earlier call (see the module doc)")
    p.add_argument("--set", dest="overrides", action="append", default=[],
                   metavar="SECTION.FIELD=VALUE", help="config override passed to the runner")
    p.add_argument("--arrangements", default="direct,continuation",
                   help="comma-separated arrangements run in this order (direct and "
                        "continuation always; add matched for the matched budget)")
    p.add_argument("--seeds", default=None,
                   help="the runner's --seeds (a list, or a count N < 101: 101*i, i = 1..N)")
    argv = list(sys.argv[1:] if argv is None else argv)
    args = p.parse_args(argv)
    arrangements = [a.strip() for a in args.arrangements.split(",") if a.strip()]
    from stagejax.experiment.arrangements import ARRANGEMENTS

    unknown = [a for a in arrangements if a not in ARRANGEMENTS]
    if unknown or not {"direct", "continuation"} <= set(arrangements) \
            or len(set(arrangements)) != len(arrangements):
        print(f"error: --arrangements {args.arrangements!r}: name each of "
              f"{', '.join(ARRANGEMENTS)} at most once, direct and continuation included "
              "(the report heads its tables with both walls)", file=sys.stderr)
        return 2

    if args.cold:
        os.environ["STAGEJAX_JAX_CACHE"] = "off"
    from stagejax import config as C
    from stagejax import run
    from stagejax._host import provenance

    preset = C.get_preset(args.preset).name
    out = args.out or Path(tempfile.mkdtemp(prefix=f"stagejax-protocol-{preset}-"))
    ledger_path = out / "protocol_calls.json"
    if out.exists() and any(out.iterdir()) and not (args.resume and ledger_path.is_file()):
        print(f"error: {out} is not empty; the benchmark times a run from an empty folder "
              "(or continues one it started, with --resume)", file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    from stagejax.experiment.artifacts import atomic_write_json

    ledger = json.loads(ledger_path.read_text()) if ledger_path.is_file() else {"calls": []}
    done_path = out / DONE_MARKER
    done_path.unlink(missing_ok=True)  # it speaks for the last call only
    cache = run.compilation_cache_dir()
    cache_files_before = _count_files(cache)
    common = ["--preset", preset, "--out", str(out)]
    for item in args.overrides:
        common += ["--set", item]
    if args.devices:
        common += ["--devices", str(args.devices)]
    if args.seeds:
        common += ["--seeds", args.seeds]

    call = {"started": time.strftime("%Y-%m-%dT%H:%M:%S"), "wall_s": {}, "completed": False}
    ledger["calls"].append(call)
    t_call = time.perf_counter()

    def record(*_):  # SIGTERM from `timeout`: keep this call's wall in the ledger, then stop
        call["total_wall_s"] = round(time.perf_counter() - t_call, 1)
        atomic_write_json(ledger_path, ledger)
        if _:
            print(f"protocol: stopped; {call['total_wall_s']} s recorded in {ledger_path}",
                  file=sys.stderr)
            if HARD_EXIT:
                # SystemExit raised while XLA compiles can be lost (a smoke piece stopped in
                # the demos' compile ran on until SIGKILL); the ledger is written, so go now.
                sys.stdout.flush()
                sys.stderr.flush()
                os._exit(124)
            sys.exit(124)

    signal.signal(signal.SIGTERM, record)
    for command in arrangements:
        t0 = time.perf_counter()
        rc = run.main([command, *common])
        call["wall_s"][command] = round(time.perf_counter() - t0, 1)
        record()
        if rc != 0:
            print(f"error: `{command}` exited with {rc}", file=sys.stderr)
            return rc
    call["completed"] = True
    record()
    walls = {c: sum(k["wall_s"].get(c, 0.0) for k in ledger["calls"]) for c in arrangements}
    # A killed call's wall counts too (its unfinished step is lost work): the total is every
    # call's wall, which can exceed direct + continuation.
    total_wall = sum(k.get("total_wall_s", 0.0) for k in ledger["calls"])

    timings = json.loads((out / "timings.json").read_text())
    steps = timings["steps"]
    prov = provenance(C.config_hash(C.override(C.get_preset(preset), args.overrides)))
    card = prov["device_kind"]
    rows = []
    for name, rec in steps.items():
        rows.append({"step": name, "wall_s": rec.get("wall_s"), "compile_s": rec.get("compile_s"),
                     "peak_device_gib": _gib(rec.get("peak_device_bytes")),
                     "train_steps_per_s": rec.get("train_steps_per_s"),
                     "executed_env_steps_per_s": rec.get("executed_env_steps_per_s"),
                     "simulated_env_steps_per_s": rec.get("simulated_env_steps_per_s"),
                     "success": (f"{rec['successes']}/{rec['episodes']}"
                                 if "episodes" in rec else None)})
    peaks = [r["peak_device_gib"] for r in rows if r["peak_device_gib"] is not None]
    result = {
        "preset": preset, "card": card, "device_count": prov["device_count"],
        "devices_used": args.devices or prov["device_count"],
        "platform": prov["platform"], "jax": prov["jax"], "git_commit": prov["git_commit"],
        "time": prov["time"], "out": str(out),
        "compilation_cache": None if cache is None else str(cache),
        "compilation_cache_files_before": cache_files_before,
        "overrides": args.overrides,
        "calls": len(ledger["calls"]),
        "wall_s": {k: round(v, 1) for k, v in walls.items()},
        "total_wall_s": round(total_wall, 1),
        "total_compile_s": round(sum(r["compile_s"] or 0 for r in rows), 1),
        "peak_device_gib": max(peaks) if peaks else None,
        "steps": rows,
    }
    args.results.mkdir(parents=True, exist_ok=True)
    dest = args.results / f"protocol_{preset}_{_slug(card)}.json"
    atomic_write_json(dest, result)
    # Beside the CSVs too: `stagejax.run report` heads the README tables with it.
    atomic_write_json(out / "run.json", result)
    # Last: the completion signal of benchmarks/gpu_slot.py (exit 0 alone could be anything).
    atomic_write_json(done_path, {"argv": argv, "total_wall_s": result["total_wall_s"],
                                  "calls": result["calls"], "time": prov["time"]})

    head = f"{'step':<34} {'wall s':>8} {'compile s':>9} {'peak GiB':>8} {'env st/s':>9} {'success':>9}"
    print(f"\nprotocol {preset} on {card} x{result['devices_used']}")
    print(head)
    print("-" * len(head))
    for r in rows:
        env = r["simulated_env_steps_per_s"]
        print(f"{r['step']:<34} {r['wall_s'] or 0:>8.1f} {r['compile_s'] or 0:>9.1f} "
              f"{'' if r['peak_device_gib'] is None else r['peak_device_gib']:>8} "
              f"{'' if env is None else env:>9} {r['success'] or '':>9}")
    print(" + ".join(f"{c} {w:.1f} s" for c, w in walls.items())
          + f"; {result['total_wall_s']} s wall over {result['calls']} call(s); wrote {dest}")
    return 0


if __name__ == "__main__":
    HARD_EXIT = True
    sys.exit(main())
