"""Is the behaviour of two commits the same? The `smoke` protocol (`direct`, then
`continuation`) run from scratch at each, side by side in one run, and the sha256 of what it
made compared: both arrangements' `episodes.csv` and every demo file (issue 26's check that a
refactor changed nothing).

    python benchmarks/same_behaviour.py BEFORE [AFTER]      # AFTER: this checkout (default)
    python benchmarks/same_behaviour.py 76c36f8 --jobs 1      # one side at a time (less memory)
    python benchmarks/same_behaviour.py 76c36f8 --before-run DIR   # reuse a finished run of BEFORE

Each side is `git archive`d into a temp folder (a commit) or used as it is (a folder), run
with its own PYTHONPATH and compilation cache, the two runs at once unless `--jobs 1`. Prints a
table (file, before, after, same) and writes benchmarks/results/same_behaviour_<preset>.json.
Exit status 0 when every compared file is identical, 1 when one differs or is missing.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from stagejax._host import atomic_write_json, fmt_seconds, git_commit, provenance  # noqa: E402

ARRANGEMENTS = ("direct", "continuation")


def checkout(rev: str, work: Path) -> tuple[Path, str]:
    """The tree to run for `rev`: a folder as it is, else the commit unpacked under `work`."""
    if Path(rev).is_dir():
        return Path(rev).resolve(), git_commit(Path(rev)) or rev
    sha = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--verify", f"{rev}^{{commit}}"],
                         capture_output=True, text=True)
    if sha.returncode != 0:
        raise SystemExit(f"error: {rev!r} is neither a folder nor a commit of {ROOT}")
    tree = work / f"tree-{sha.stdout.strip()[:12]}"
    tree.mkdir(parents=True, exist_ok=True)
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", sha.stdout.strip()],
                             capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(tree)], input=archive, check=True)
    return tree, sha.stdout.strip()


def run_protocol(tree: Path, out: Path, preset: str, log: Path) -> float:
    env = dict(os.environ, PYTHONPATH=str(tree), STAGEJAX_JAX_CACHE=str(out) + "-jaxcache")
    t = time.perf_counter()
    with open(log, "w") as f:
        for arrangement in ARRANGEMENTS:
            p = subprocess.run([sys.executable, "-m", "stagejax.run", arrangement, "--preset",
                                preset, "--out", str(out)], cwd=tree, env=env, stdout=f,
                               stderr=subprocess.STDOUT)
            if p.returncode != 0:
                raise SystemExit(f"error: {arrangement} at {tree} exited {p.returncode}; see {log}")
    return time.perf_counter() - t


def digests(out: Path) -> dict[str, str | None]:
    files = [f"{a}/episodes.csv" for a in ARRANGEMENTS]
    files += sorted(str(p.relative_to(out)) for p in (out / "demos").glob("*.npz"))
    return {rel: (hashlib.sha256((out / rel).read_bytes()).hexdigest()
                  if (out / rel).is_file() else None) for rel in files}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("before", help="commit (or folder) of the code before")
    ap.add_argument("after", nargs="?", default=str(ROOT), help="commit or folder (this checkout)")
    ap.add_argument("--preset", default="smoke")
    ap.add_argument("--work", type=Path, default=None, help="scratch folder (default: a temp one)")
    ap.add_argument("--before-run", type=Path, default=None,
                    help="a finished run folder of BEFORE to compare against instead of running it")
    ap.add_argument("--jobs", type=int, default=2, choices=(1, 2))
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    work = args.work or Path(tempfile.mkdtemp(prefix="same-behaviour-"))
    work.mkdir(parents=True, exist_ok=True)

    sides = {}
    for name, rev in (("before", args.before), ("after", args.after)):
        tree, commit = checkout(rev, work)
        sides[name] = {"tree": tree, "commit": commit, "out": work / f"run-{name}"}
    todo = [n for n in sides if not (n == "before" and args.before_run)]
    if args.before_run:
        sides["before"]["out"] = args.before_run.resolve()
    t0 = time.perf_counter()
    with ThreadPoolExecutor(args.jobs) as pool:
        walls = dict(zip(todo, pool.map(lambda n: run_protocol(
            sides[n]["tree"], sides[n]["out"], args.preset, work / f"{n}.log"), todo)))
    a, b = digests(sides["before"]["out"]), digests(sides["after"]["out"])
    rows = [{"file": f, "before": a.get(f), "after": b.get(f),
             "same": a.get(f) is not None and a.get(f) == b.get(f)} for f in sorted(set(a) | set(b))]
    print(f"\n{'file':34s} {'before':>14s} {'after':>14s}  same")
    for r in rows:
        print(f"{r['file']:34s} {(r['before'] or '-')[:12]:>14s} {(r['after'] or '-')[:12]:>14s}"
              f"  {'yes' if r['same'] else 'NO'}")
    same = all(r["same"] for r in rows)
    print(f"\n{sum(r['same'] for r in rows)}/{len(rows)} files identical "
          f"(before {sides['before']['commit']}, after {sides['after']['commit']}); "
          f"wall {fmt_seconds(time.perf_counter() - t0)}")
    result = {"preset": args.preset, "identical": same,
              "before": {"commit": sides["before"]["commit"], "out": str(sides["before"]["out"]),
                         "wall_s": round(walls.get("before", 0), 1) or None},
              "after": {"commit": sides["after"]["commit"], "out": str(sides["after"]["out"]),
                        "wall_s": round(walls.get("after", 0), 1)},
              "jobs": args.jobs, "files": rows, "provenance": provenance()}
    path = args.json or ROOT / "benchmarks" / "results" / f"same_behaviour_{args.preset}.json"
    atomic_write_json(path, result)
    print(f"wrote {path}")
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
