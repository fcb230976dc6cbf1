"""Time the whole protocol: `direct` then `continuation` for a preset, from an empty folder.

    python benchmarks/protocol.py --preset smoke            # CPU check
    python benchmarks/protocol.py --preset paper            # one GPU (the issue-7 target)
    python benchmarks/protocol.py --preset paper --devices 8

Prints a table of every step (demos, corpus, pretrain, progress, each fine-tune, each
evaluation): wall time, compile time (JAX's compile events), peak device memory, evaluation env
steps/s; and writes it to benchmarks/results/protocol_<preset>_<device>.json with the card's
name. The run's own output folder keeps OUT/timings.json and the CSVs and tables.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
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
    args = p.parse_args(argv)

    if args.cold:
        os.environ["STAGEJAX_JAX_CACHE"] = "off"
    from stagejax import config as C
    from stagejax import run
    from stagejax.experiment.provenance import provenance

    preset = C.get_preset(args.preset).name
    out = args.out or Path(tempfile.mkdtemp(prefix=f"stagejax-protocol-{preset}-"))
    if out.exists() and any(out.iterdir()):
        print(f"error: {out} is not empty; the benchmark times a run from an empty folder",
              file=sys.stderr)
        return 2
    cache = run.compilation_cache_dir()
    cache_files_before = _count_files(cache)
    common = ["--preset", preset, "--out", str(out)]
    if args.devices:
        common += ["--devices", str(args.devices)]

    walls = {}
    for command in ("direct", "continuation"):
        t0 = time.perf_counter()
        rc = run.main([command, *common])
        walls[command] = time.perf_counter() - t0
        if rc != 0:
            print(f"error: `{command}` exited with {rc}", file=sys.stderr)
            return rc

    timings = json.loads((out / "timings.json").read_text())
    steps = timings["steps"]
    prov = provenance(C.config_hash(C.get_preset(preset)))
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
        "wall_s": {k: round(v, 1) for k, v in walls.items()},
        "total_wall_s": round(sum(walls.values()), 1),
        "total_compile_s": round(sum(r["compile_s"] or 0 for r in rows), 1),
        "peak_device_gib": max(peaks) if peaks else None,
        "steps": rows,
    }
    args.results.mkdir(parents=True, exist_ok=True)
    dest = args.results / f"protocol_{preset}_{_slug(card)}.json"
    from stagejax.experiment.artifacts import atomic_write_json

    atomic_write_json(dest, result)

    head = f"{'step':<34} {'wall s':>8} {'compile s':>9} {'peak GiB':>8} {'env st/s':>9} {'success':>9}"
    print(f"\nprotocol {preset} on {card} x{result['devices_used']}")
    print(head)
    print("-" * len(head))
    for r in rows:
        env = r["simulated_env_steps_per_s"]
        print(f"{r['step']:<34} {r['wall_s'] or 0:>8.1f} {r['compile_s'] or 0:>9.1f} "
              f"{'' if r['peak_device_gib'] is None else r['peak_device_gib']:>8} "
              f"{'' if env is None else env:>9} {r['success'] or '':>9}")
    print(f"direct {walls['direct']:.1f} s + continuation {walls['continuation']:.1f} s = "
          f"{result['total_wall_s']} s wall; wrote {dest}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
