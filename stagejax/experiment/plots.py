"""Report figures (matplotlib, Agg backend): per-task success by interface, and the stage
pointer over time against a demonstration's annotated stage boundaries."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np

from stagejax.config import INTERFACE_LABELS

COLORS = {"original": "#4c72b0", "taskctx": "#dd8452", "stage_state": "#55a868"}


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path) -> Path:
    from stagejax.experiment.artifacts import atomic_write_bytes

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120, bbox_inches="tight",
                metadata={"Software": None})  # no version stamp: same CSV -> same bytes
    _pyplot().close(fig)
    return atomic_write_bytes(path, buf.getvalue())


def per_task_plot(res, path) -> Path:
    """Grouped bars: success % per task and interface, pooled over runs, Wilson 95% bars."""
    from stagejax.experiment.report import wilson_interval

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
        ax.bar(x, rate, width, label=INTERFACE_LABELS[i], color=COLORS[i])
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
    (Stage-State first), each time the episode whose pointer advanced most; deterministic."""
    if not rows:
        return None, []
    task = max(sorted({r["task_id"] for r in rows}),
               key=lambda t: max(r["K"] for r in rows if r["task_id"] == t))
    queues = []
    for iface in ("stage_state", "taskctx", "original"):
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
        ax.plot(t, k + off, lw=1.4, color=COLORS.get(r["interface"]),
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


__all__ = ["per_task_plot", "pointer_plot", "pointer_trace"]
