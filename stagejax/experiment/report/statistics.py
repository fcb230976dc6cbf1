"""The report's numbers: mean and sample std over runs, the paired bootstrap and the paired t
interval of each interface pair's difference (`difference_rows`), win counts against the
study's published per-run values, the orderings it agrees with, and the seeds a ±3-point
interval needs (`precision_rows`). Wilson and Student's t come from `experiment.stats`.

Paired bootstrap (documented, seeded): episodes are paired across interfaces by
(run, task_id, episode) -- the same init state and rollout key. One resample draws R runs with
replacement from the R runs, and for each drawn run resamples its paired episodes with
replacement *within each task* (keeping the 10-task mix); the statistic is the mean over the
drawn runs of the difference in success rate (percentage points). 10,000 resamples from
`numpy.random.default_rng(seed)` (seed 0); the interval is the 2.5 / 97.5 percentiles.
Only (task, episode) pairs present for both interfaces in every run enter the bootstrap.
With R = 3 runs the run level of that resampling has 10 distinct draws, so the report also
gives the paired t interval over the R per-run differences (df = R - 1; `stats.paired_t_interval`),
which assumes they are normal but does not pretend three runs say more than they do.
"""

from __future__ import annotations

import math

import numpy as np

from stagejax import interface_registry as registry
from stagejax.experiment.report.loading import Results
from stagejax.experiment.stats import Z95, paired_t_interval

BOOTSTRAP_RESAMPLES = 10_000
BOOTSTRAP_SEED = 0

# The pairs (A, B) whose difference A - B is reported are `interface_registry.pairs()`: each
# interface against every earlier one, for the study's three its discussion order.

# The study's published tables (paper, Tables 2 and 3), verbatim. The published std of
# direct TaskCtx (6.32) comes from unrounded per-run rates; from the rounded ones it is 6.33.
# Only the study's three interfaces are in it: any other is left out of the comparisons with it.
PUBLISHED = {
    "direct": {
        "original": ((64.80, 58.96, 48.60), "57.45", "8.20"),
        "taskctx": ((44.62, 49.00, 57.09), "50.24", "6.32"),
        "stage_state": ((45.80, 62.08, 55.20), "54.36", "8.17"),
    },
    "continuation": {
        "original": ((47.60, 52.00, 47.60), "49.07", "2.54"),
        "taskctx": ((53.89, 49.20, 46.91), "50.00", "3.56"),
        "stage_state": ((57.57, 54.69, 49.00), "53.75", "4.36"),
    },
}


def mean_std(values) -> tuple[float, float]:
    """Mean and sample standard deviation (ddof 1; nan for fewer than two values)."""
    v = np.asarray(values, np.float64)
    if v.size == 0:
        return math.nan, math.nan
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else math.nan


def fmt(x: float, digits: int = 2) -> str:
    if x is None or not math.isfinite(x):
        return "n/a"
    text = f"{x:.{digits}f}"
    return text[1:] if text.startswith("-") and float(text) == 0 else text  # no "-0.00"


def fmt_signed(x: float) -> str:
    return "n/a" if not math.isfinite(x) else f"{x + 0.0:+.2f}".replace("-0.00", "+0.00")


def paired_bootstrap(results: Results, a: str, b: str, *, resamples: int = BOOTSTRAP_RESAMPLES,
                     seed: int = BOOTSTRAP_SEED) -> dict:
    """Paired bootstrap of the mean (over runs) difference in success rate A - B, in points.

    See the module docstring for the resampling scheme. Returns dict(mean, low, high, n_pairs,
    resamples, seed)."""
    keys = results.paired_keys(a, b)
    if not keys or a not in results.interfaces or b not in results.interfaces:
        return {"mean": math.nan, "low": math.nan, "high": math.nan, "n_pairs": 0,
                "resamples": resamples, "seed": seed}
    # D[r, j] = success_A - success_B of paired episode j in run r.
    d = np.array([[results.cells[(a, s)][k] - results.cells[(b, s)][k] for k in keys]
                  for s in results.seeds], np.float64)
    tasks = np.array([t for t, _ in keys])
    strata = [np.flatnonzero(tasks == t) for t in np.unique(tasks)]
    n_runs, n_eps = d.shape
    rng = np.random.default_rng(seed)
    stats = np.empty(resamples, np.float64)
    chunk = max(1, min(resamples, 2_000_000 // max(1, n_runs * n_eps)))
    for lo in range(0, resamples, chunk):
        m = min(chunk, resamples - lo)
        runs = rng.integers(0, n_runs, size=(m, n_runs))  # drawn runs per resample slot
        total = np.zeros((m, n_runs))
        for idx in strata:  # resample episodes within each task
            pick = idx[rng.integers(0, len(idx), size=(m, n_runs, len(idx)))]
            total += d[runs[..., None], pick].sum(-1)
        stats[lo:lo + m] = (100.0 * total / n_eps).mean(-1)
    low, high = np.percentile(stats, [2.5, 97.5])
    point = float(100.0 * d.mean(1).mean())
    return {"mean": point, "low": float(low), "high": float(high), "n_pairs": len(keys),
            "resamples": resamples, "seed": seed}


def study_wins(arrangement: str) -> dict:
    """{(a, b): (runs with A > B, runs)} of the study, from its published per-run values
    (paired by run number, as its tables are); {} for an arrangement it did not have."""
    pub = PUBLISHED.get(arrangement, {})
    out = {}
    for a, b in registry.pairs():
        if a in pub and b in pub:
            runs = list(zip(pub[a][0], pub[b][0]))
            out[(a, b)] = (sum(1 for x, y in runs if x > y), len(runs))
    return out


def difference_rows(res: Results, *, resamples=BOOTSTRAP_RESAMPLES, seed=BOOTSTRAP_SEED,
                    pairs=None):
    """Paired differences A - B for `pairs` (default: `interface_registry.pairs()`) whose
    interfaces both have rows: per run, their mean, the paired bootstrap interval, the paired
    t interval over runs (t_low, t_high; df = runs - 1) and the runs with A > B."""
    out = []
    for a, b in registry.pairs() if pairs is None else pairs:
        if a not in res.interfaces or b not in res.interfaces:
            continue
        per_run = [res.rate(a, s) - res.rate(b, s) for s in res.seeds]
        boot = paired_bootstrap(res, a, b, resamples=resamples, seed=seed)
        wins = sum(1 for d in per_run if d > 0)
        t_low, t_high = paired_t_interval(per_run)
        out.append({"a": a, "b": b, "per_run": per_run, "mean": float(np.mean(per_run)),
                    "wins": wins, "runs": len(per_run), "t_low": t_low, "t_high": t_high,
                    **{f"boot_{k}": v for k, v in boot.items()}})
    return out


def published_means(arrangement: str) -> dict:
    """The study's mean success rate (%) per interface, from its published table."""
    return {i: float(v[1]) for i, v in PUBLISHED[arrangement].items()}


def _excludes_zero(lo, hi) -> bool:
    return math.isfinite(lo) and math.isfinite(hi) and (lo > 0 or hi < 0)


def agreement_rows(arrangement: str, diffs) -> list[dict]:
    """Per interface pair: the study's difference of means against ours, whether the signs
    agree, and whether our paired bootstrap interval excludes zero (the ordering is then
    resolved by our data, not only by its point estimate). Pairs with an interface the study
    did not have are left out."""
    pub = published_means(arrangement)
    out = []
    for d in diffs:
        if d["a"] not in pub or d["b"] not in pub:
            continue
        study = pub[d["a"]] - pub[d["b"]]
        ours = d["mean"]
        if not math.isfinite(ours):
            verdict = "n/a"
        elif fmt(ours) == fmt(0.0):
            verdict = "no difference in ours"
        elif (ours > 0) == (study > 0):
            verdict = "agrees"
        else:
            verdict = "disagrees"
        out.append({"a": d["a"], "b": d["b"], "study": study, "ours": ours, "verdict": verdict,
                    "ci_excludes_zero": _excludes_zero(d["boot_low"], d["boot_high"]),
                    "t_excludes_zero": _excludes_zero(d.get("t_low", math.nan),
                                                      d.get("t_high", math.nan))})
    return out


HALF_WIDTH_GOAL = 3.0  # points: the target half-width of a paired difference's 95% interval


def seeds_needed(sd: float, half_width: float = HALF_WIDTH_GOAL, z: float = Z95) -> int | None:
    """Paired seeds (runs) whose mean difference has a 95% interval of +-`half_width` points
    when the per-run paired differences spread with sample std `sd`: the normal
    approximation z * sd / sqrt(n) <= half_width, so n = ceil((1.96 * sd / half_width)^2),
    at least 2 (a spread needs two runs). None without a finite sd (fewer than two runs).
    The study's direct Stage-State - Original (-19.0, +3.12, +6.6; sd 13.9) needs 83."""
    if sd is None or not math.isfinite(sd):
        return None
    return max(2, math.ceil((z * sd / half_width) ** 2 - 1e-9))  # (no ceil(9.000000001) = 10)


def precision_rows(diffs) -> list[dict]:
    """Per difference (`difference_rows`): mean, paired bootstrap interval and its half-width,
    the sample std of the per-run differences, the normal half-width z * sd / sqrt(R) of
    the R runs, and the runs a +-HALF_WIDTH_GOAL-point interval needs (`seeds_needed`)."""
    out = []
    for d in diffs:
        _, sd = mean_std(d["per_run"])
        n = len(d["per_run"])
        out.append({"a": d["a"], "b": d["b"], "runs": n, "mean": d["mean"],
                    "boot_low": d["boot_low"], "boot_high": d["boot_high"],
                    "boot_half_width": (d["boot_high"] - d["boot_low"]) / 2, "sd": sd,
                    "normal_half_width": Z95 * sd / math.sqrt(n) if n else math.nan,
                    "seeds_needed": seeds_needed(sd), "t_low": d["t_low"], "t_high": d["t_high"],
                    "t_half_width": (d["t_high"] - d["t_low"]) / 2})
    return out
