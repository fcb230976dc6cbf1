"""What a change of source checkpoint does to the interface differences (issue 31 item 1): two
published runs of the same preset, seeds and episodes (LIBERO's fixed states), one per source.

    python benchmarks/source_effect.py experiments/results-cpu/in-domain experiments/results-cpu
    python benchmarks/source_effect.py OLD NEW --arrangement continuation

For each interface B against the baseline (Original) it prints the difference B - Original
with each source, and the change (new - old) of that difference with two 95% intervals: the
paired t over the R per-run changes (df R - 1) and the report's paired bootstrap
(`report.statistics.paired_bootstrap`: runs resampled, then episodes within each task), here
over the per-episode change (new_B - new_O) - (old_B - old_O), pairs = same run, task and
episode in both runs. Writes benchmarks/results/source_effect_<preset>_<arrangement>.json.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from stagejax import interface_registry as registry  # noqa: E402
from stagejax._host import atomic_write_json  # noqa: E402
from stagejax.experiment.report.loading import Results, load_rows, preset_name  # noqa: E402
from stagejax.experiment.report.statistics import paired_bootstrap  # noqa: E402
from stagejax.experiment.stats import paired_t_interval  # noqa: E402
from stagejax.errors import InputError  # noqa: E402


def load(folder: Path, arrangement: str) -> Results:
    path = folder / arrangement / "episodes.csv"
    return Results(load_rows(path), source=str(path))


def change_of_difference(old: Results, new: Results, b: str, base: str) -> dict:
    """B - base with each source and its change, per run and pooled (module doc)."""
    if old.seeds != new.seeds:
        raise InputError(f"{new.source}: train seeds {new.seeds} differ from {old.source}'s "
                         f"{old.seeds}: the comparison pairs runs")
    keys = sorted(set(old.paired_keys(b, base)) & set(new.paired_keys(b, base)))
    if not keys:
        raise InputError(f"{new.source}: no (task, episode) pair in both runs for {b}, {base}")
    rows = []
    for run, seed in enumerate(old.seeds):
        for src, name in ((new, "new"), (old, "old")):
            for task, ep in keys:
                d = src.cells[(b, seed)][(task, ep)] - src.cells[(base, seed)][(task, ep)]
                rows.append({"arrangement": old.arrangement, "interface": name, "run": run,
                             "train_seed": seed, "task_id": task, "task": "", "episode": ep,
                             "success": d})
    # per-episode differences as a two-"interface" Results: new - old is the change
    change = Results(rows, source="change", order=("new", "old"))
    per_run_old = [old.rate(b, s) - old.rate(base, s) for s in old.seeds]
    per_run_new = [new.rate(b, s) - new.rate(base, s) for s in new.seeds]
    per_run = [n - o for n, o in zip(per_run_new, per_run_old)]
    lo, hi = paired_t_interval(per_run)
    boot = paired_bootstrap(change, "new", "old")
    return {"interface": b, "baseline": base, "seeds": old.seeds, "pairs": len(keys),
            "old_per_run": per_run_old, "new_per_run": per_run_new,
            "old_mean": sum(per_run_old) / len(per_run_old),
            "new_mean": sum(per_run_new) / len(per_run_new),
            "change_per_run": per_run, "change_mean": sum(per_run) / len(per_run),
            "t_low": lo, "t_high": hi, "bootstrap_low": boot["low"],
            "bootstrap_high": boot["high"], "bootstrap_mean": boot["mean"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("old", type=Path, help="published results folder of the old source")
    ap.add_argument("new", type=Path, help="published results folder of the new source")
    ap.add_argument("--arrangement", default="direct")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    try:
        old, new = load(args.old, args.arrangement), load(args.new, args.arrangement)
        base = registry.baseline()
        out = [change_of_difference(old, new, b, base)
               for b in old.interfaces if b != base and b in new.interfaces]
    except InputError as e:
        raise SystemExit(f"error: {e}")
    preset = preset_name(args.new / args.arrangement) or "unknown"
    print(f"{args.arrangement}, preset {preset}: old {args.old}, new {args.new}, "
          f"seeds {old.seeds}")
    head = (f"{'difference':<32} {'old':>7} {'new':>7} {'change':>7}  {'paired t 95% CI':<18}"
            f"  {'paired bootstrap 95% CI'}")
    print(head + "\n" + "-" * len(head))
    for r in out:
        name = f"{registry.LABELS[r['interface']]} - {registry.LABELS[base]}"
        t_ci = f"[{r['t_low']:+.2f}, {r['t_high']:+.2f}]"
        print(f"{name:<32} {r['old_mean']:>+7.2f} {r['new_mean']:>+7.2f} "
              f"{r['change_mean']:>+7.2f}  {t_ci:<18}  "
              f"[{r['bootstrap_low']:+.2f}, {r['bootstrap_high']:+.2f}]")
    dest = args.json or ROOT / "benchmarks" / "results" / (
        f"source_effect_{preset}_{args.arrangement}.json")
    atomic_write_json(dest, {"old": str(args.old), "new": str(args.new),
                             "arrangement": args.arrangement, "preset": preset,
                             "differences": out})
    print(f"wrote {dest}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
