"""How the pretraining corpus of each preset covers the study's words and token positions
(issue 24 item 1), without the simulator.

    python benchmarks/corpus_coverage.py [--presets paper,cpu,smoke] [--corpus-seeds 1,2,3]

A corpus episode is (task, source demo, stage) for the preset's tasks,
`data.pretrain_demos_per_stage` demos each and every expert stage, as `build_corpus` makes it
when every expert demo succeeds (they do: `benchmarks/experts.py`); its prompt comes from
`pretrain_corpus.episode_prompts`, the builder's own draw. The study's prompts are the
preset's tasks' instructions and TaskCtx / progress prompts under every annotation set. A real
run's figures, from its own corpus.json, are in `pretrain/ckpt/summary.json`. Prints a table
and writes benchmarks/results/corpus_coverage.json.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def preset_coverage(preset: str, corpus_seed: int | None = None) -> dict:
    from stagejax.config import get_preset
    from stagejax.data import pretrain_corpus as P
    from stagejax.data.stages import NUM_STAGES

    cfg = get_preset(preset)
    seed = cfg.data.corpus_seed if corpus_seed is None else corpus_seed
    n = cfg.data.pretrain_demos_per_stage
    texts = []
    for t in cfg.data.tasks:
        demos = np.repeat(np.arange(n), NUM_STAGES[t])
        stage = np.tile(np.arange(1, NUM_STAGES[t] + 1), n)
        texts += P.episode_prompts(seed, t, demos, stage)
    cov = P.coverage(texts, P.study_prompts(cfg.data.tasks))
    return {"preset": preset, "corpus_seed": seed, "tasks": list(cfg.data.tasks),
            "demos_per_stage": n, **cov}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--presets", default="paper,cpu,smoke")
    p.add_argument("--corpus-seeds", default="", help="extra corpus seeds for the first preset")
    p.add_argument("--json", type=Path, default=ROOT / "benchmarks" / "results" /
                   "corpus_coverage.json")
    args = p.parse_args(argv)
    rows = [preset_coverage(name) for name in args.presets.split(",") if name]
    first = args.presets.split(",")[0]
    rows += [preset_coverage(first, int(s)) for s in args.corpus_seeds.split(",") if s]
    head = (f"{'preset':<7} {'seed':>4} {'episodes':>8} {'words >=20':>11} "
            f"{'positions >=20':>15} {'fewest word/pos':>16}")
    print(head)
    print("-" * len(head))
    for r in rows:
        w, q = r["words"], r["positions"]
        print(f"{r['preset']:<7} {r['corpus_seed']:>4} {r['episodes']:>8} "
              f"{w['covered']:>5}/{w['needed']:<5} {q['covered']:>7}/{q['needed']:<7} "
              f"{w['min']:>8}/{q['min']:<7}")
    from stagejax._host import atomic_write_json, provenance

    args.json.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(args.json, {"provenance": provenance(), "rows": rows})
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
