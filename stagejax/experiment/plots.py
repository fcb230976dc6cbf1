"""Report figures (matplotlib, Agg backend): per-task success by interface, the stage
pointer over time against a demonstration's annotated stage boundaries, the headline bar chart
(mean +- sample std per interface and arrangement, each run's dot), a forest plot of the paired
differences beside the study's, and a stage funnel. Every figure is written as PNG and SVG."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np

from stagejax import interface_registry as registry
from stagejax._host import atomic_write_bytes
from stagejax.config import INTERFACE_LABELS  # live view of the registry's labels
from stagejax.experiment.stats import wilson_interval


def _color(interface: str) -> str:
    """The registry's colour of an interface (black for a name it does not know)."""
    return registry.colors().get(interface, "k")


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path, svg: bool = False) -> Path:
    """PNG at `path` (and, with svg, the same figure beside it as .svg)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120, bbox_inches="tight",
                metadata={"Software": None})  # no version stamp: same CSV -> same bytes
    if svg:
        vec = io.BytesIO()
        # a fixed hash salt and no date keep the SVG's bytes a function of the CSV alone
        import matplotlib

        with matplotlib.rc_context({"svg.hashsalt": "stagejax"}):
            fig.savefig(vec, format="svg", bbox_inches="tight", metadata={"Date": None})
        atomic_write_bytes(Path(path).with_suffix(".svg"), vec.getvalue())
    _pyplot().close(fig)
    return atomic_write_bytes(path, buf.getvalue())


def per_task_plot(res, path) -> Path:
    """Grouped bars: success % per task and interface, pooled over runs, Wilson 95% bars."""
    plt = _pyplot()
    tasks = res.tasks
    fig, ax = plt.subplots(figsize=(max(6, 1.1 * len(tasks) + 2), 3.6))
    width = 0.8 / max(1, len(res.interfaces))
    for j, i in enumerate(res.interfaces):
        ks = np.array([sum(res.counts(i, s, t)[0] for s in res.seeds) for t in tasks])
        ns = np.array([sum(res.counts(i, s, t)[1] for s in res.seeds) for t in tasks])
        rate = 100 * ks / np.maximum(ns, 1)
        ci = np.array([wilson_interval(int(k), int(n)) for k, n in zip(ks, ns)]) * 100
        x = np.arange(len(tasks)) + (j - (len(res.interfaces) - 1) / 2) * width
        ax.bar(x, rate, width, label=INTERFACE_LABELS[i], color=_color(i))
        ax.errorbar(x, rate, yerr=[rate - ci[:, 0], ci[:, 1] - rate], fmt="none", ecolor="k",
                    elinewidth=0.8, capsize=2)
    ax.set_xticks(np.arange(len(tasks)), [str(t) for t in tasks])
    ax.set_xlabel("LIBERO-10 task")
    ax.set_ylabel("success (%)")
    ax.set_ylim(0, 105)
    ax.set_title(f"{res.arrangement}: per-task success, pooled over {len(res.seeds)} run(s)")
    ax.legend(fontsize=8, ncol=len(res.interfaces))
    return _save(fig, path)


def pointer_trace(advance_steps, steps, k0: int = 1):
    """(t, k) step-function points of the pointer from its advance steps, up to `steps`."""
    t, k = [0], [k0]
    for s in advance_steps:
        t += [s, s]
        k += [k[-1], k[-1] + 1]
    t.append(max(steps, t[-1]))
    k.append(k[-1])
    return np.array(t), np.array(k)


def _pick_episodes(rows, max_episodes):
    """A few episodes of the task with most stages: round-robin over the interfaces
    (last-registered first: Stage-State for the study's), each time the episode whose pointer
    advanced most; deterministic."""
    if not rows:
        return None, []
    task = max(sorted({r["task_id"] for r in rows}),
               key=lambda t: max(r["K"] for r in rows if r["task_id"] == t))
    queues = []
    for iface in reversed(registry.names()):
        cand = [r for r in rows if r["task_id"] == task and r["interface"] == iface]
        cand.sort(key=lambda r: (-len(r["advance_steps"]), r["train_seed"], r["episode"]))
        queues.append(cand)
    chosen = []
    while len(chosen) < max_episodes and any(queues):
        for q in queues:
            if q and len(chosen) < max_episodes:
                chosen.append(q.pop(0))
    return task, chosen


def pointer_plot(rows, path, annotations_path=None, max_episodes: int = 4) -> Path:
    """The pointer over control steps for a few episodes of one task (from the CSV's
    advance_steps), with demo 0's annotated stage boundaries (annotations.json) if given."""
    plt = _pyplot()
    task, chosen = _pick_episodes(rows, max_episodes)
    fig, ax = plt.subplots(figsize=(7, 3.4))
    k_tau = max((r["K"] for r in chosen), default=1)
    if annotations_path is not None:
        try:
            ann = json.loads(Path(annotations_path).read_text())
            entry = next(t for t in ann["tasks"] if t["task_id"] == task)
            demo = entry["demos"][0]
            for st in demo["stages"]:
                b, e = st["frames"]
                ax.plot([b, e], [st["index"], st["index"]], color="0.5", lw=6, alpha=0.35,
                        solid_capstyle="butt")
                if st["index"] > 1:
                    ax.axvline(b, color="0.5", ls=":", lw=0.8)
            ax.plot([], [], color="0.5", lw=6, alpha=0.35, label=f"demo {demo['demo']} stages")
        except (OSError, ValueError, KeyError, StopIteration, TypeError):
            ax.text(0.01, 0.02, "annotations.json unreadable: boundaries omitted",
                    transform=ax.transAxes, fontsize=7)
    for n, r in enumerate(chosen):
        t, k = pointer_trace(r["advance_steps"], r["steps"])
        off = (n - (len(chosen) - 1) / 2) * 0.06  # keep overlapping traces visible
        outcome = "success" if r["success"] else "failure"
        ax.plot(t, k + off, lw=1.4, color=_color(r["interface"]),
                ls=["-", "--", "-.", ":"][n % 4],
                label=f"{INTERFACE_LABELS.get(r['interface'], r['interface'])} seed "
                      f"{r['train_seed']} ep {r['episode']} ({outcome})")
    ax.set_yticks(range(1, k_tau + 1))
    ax.set_xlabel("control step (after wait steps)")
    ax.set_ylabel("stage pointer k")
    ax.set_title(f"task {task}: stage pointer vs annotated boundaries" if task is not None
                 else "no episodes")
    ax.legend(fontsize=7, loc="lower right")
    return _save(fig, path)


def headline_plot(results: dict, path) -> Path:
    """Bars: mean success (%) over runs per interface, grouped by arrangement, sample-std
    whiskers, each run's rate as a dot. results: {arrangement: Results}."""
    plt = _pyplot()
    arrangements = list(results)
    fig, ax = plt.subplots(figsize=(2.4 + 2.2 * len(arrangements), 3.6))
    interfaces = [i for i in INTERFACE_LABELS if any(i in r.interfaces for r in results.values())]
    width = 0.8 / max(1, len(interfaces))
    for g, arr in enumerate(arrangements):
        res = results[arr]
        for j, i in enumerate(interfaces):
            if i not in res.interfaces:
                continue
            rates = np.array(res.run_rates(i), np.float64)
            x = g + (j - (len(interfaces) - 1) / 2) * width
            std = float(np.std(rates, ddof=1)) if len(rates) > 1 else 0.0
            ax.bar(x, rates.mean(), width, color=_color(i), alpha=0.85,
                   label=INTERFACE_LABELS[i] if g == 0 else None)
            ax.errorbar(x, rates.mean(), yerr=std, fmt="none", ecolor="k", elinewidth=0.9,
                        capsize=3)
            spread = np.linspace(-0.25, 0.25, len(rates)) * width if len(rates) > 1 else [0.0]
            ax.scatter(x + np.asarray(spread), rates, s=12, color="k", zorder=3)
    ax.set_xticks(range(len(arrangements)), arrangements)
    ax.set_ylabel("success (%), mean ± sample std over runs")
    ax.set_ylim(0, 100)
    ax.set_title("success per interface (dots: runs)")
    ax.legend(fontsize=8, loc="upper right")
    return _save(fig, path, svg=True)


def forest_plot(diffs_by_arrangement: dict, published: dict, path) -> Path:
    """Paired differences (points) with their paired bootstrap 95% intervals, one row per
    (arrangement, pair), and the study's difference of means as a hollow marker.

    diffs_by_arrangement: {arrangement: report.difference_rows(...)};
    published: {arrangement: {interface: the study's mean %}} (may miss arrangements)."""
    plt = _pyplot()
    rows = [(arr, d) for arr, diffs in diffs_by_arrangement.items() for d in diffs]
    fig, ax = plt.subplots(figsize=(6.4, 0.5 * len(rows) + 1.2))
    for y, (arr, d) in enumerate(reversed(rows)):
        lo, hi = d["boot_low"], d["boot_high"]
        ax.plot([lo, hi], [y, y], color="k", lw=1.2)
        ax.plot(d["mean"], y, "o", color=_color(d["a"]),
                label="ours (paired bootstrap 95% CI)" if y == 0 else None)
        pub = published.get(arr, {})
        if d["a"] in pub and d["b"] in pub:
            ax.plot(pub[d["a"]] - pub[d["b"]], y, "D", mfc="none", mec="0.3",
                    label="the study" if y == 0 else None)
    ax.axvline(0, color="0.6", lw=0.8, ls=":")
    ax.set_yticks(range(len(rows)), [f"{arr}: {INTERFACE_LABELS[d['a']]} − "
                                     f"{INTERFACE_LABELS[d['b']]}" for arr, d in reversed(rows)],
                  fontsize=8)
    ax.set_xlabel("difference in success (points)")
    ax.set_title("paired differences")
    if rows:
        ax.legend(fontsize=7, loc="lower right")
    return _save(fig, path, svg=True)


def funnel_fractions(rows) -> dict:
    """{interface: fraction of episodes whose pointer reached stage k, k = 1..max K} from the
    CSV rows' final_stage (the pointer never moves back, so reaching k means final >= k)."""
    out = {}
    k_max = max((r["K"] for r in rows), default=1)
    for i in INTERFACE_LABELS:
        finals = np.array([r["final_stage"] for r in rows if r["interface"] == i])
        if finals.size:
            out[i] = [float(np.mean(finals >= k)) for k in range(1, k_max + 1)]
    return out


def funnel_plot(rows, path, title: str = "") -> Path:
    """Stage funnel: the fraction of episodes whose stage pointer reached each stage, per
    interface (pooled over tasks and runs)."""
    plt = _pyplot()
    fr = funnel_fractions(rows)
    fig, ax = plt.subplots(figsize=(5.6, 3.4))
    for i, f in fr.items():
        ax.plot(range(1, len(f) + 1), 100 * np.asarray(f), "o-", color=_color(i),
                label=INTERFACE_LABELS[i])
    ax.set_xlabel("stage k")
    ax.set_ylabel("episodes whose pointer reached k (%)")
    ax.set_ylim(0, 105)
    ax.set_xticks(range(1, max((len(f) for f in fr.values()), default=1) + 1))
    ax.set_title(title or "stage funnel")
    ax.legend(fontsize=8)
    return _save(fig, path, svg=True)


__all__ = ["per_task_plot", "pointer_plot", "pointer_trace", "headline_plot", "forest_plot",
           "funnel_fractions", "funnel_plot"]
