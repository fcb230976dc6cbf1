"""How the pretraining corpus of each preset covers the study's words and token positions
(issue 24 item 1), and how near its prompts come to the study's (issue 31), without the
simulator.

    python benchmarks/corpus_coverage.py [--presets paper,cpu,smoke] [--corpus disjoint,in_domain]
                                         [--corpus-seeds 1,2,3]

A corpus episode is (task, source demo, fine stage) for the preset's corpus tasks
(`pretrain_corpus.corpus_task_ids`: the disjoint corpus's sub-tasks, or the study's tasks for
`in_domain`), `data.pretrain_demos_per_stage` demos each and every fine stage, as
`build_corpus` makes it when every expert demo succeeds (they do: `benchmarks/experts.py
--corpus`); its prompt comes from `pretrain_corpus.episode_prompts`, the builder's own draw.
The study's prompts are the preset's tasks' instructions and TaskCtx / progress prompts under
every annotation set, as the models read them (formalised). Also per row: the share of the
operative sentence's words (the corpus prompt without its context clause) at token positions
>= 16, beside the share of the stage phrases' words there in the study's TaskCtx prompts, and
the longest run of consecutive words any prompt the corpus can hold shares with a study
instruction, stage phrase or TaskCtx prompt (`pretrain_corpus.longest_shared_run`; the
disjoint corpus's bound is `MAX_SHARED_RUN`). A real run's figures, from its own corpus.json,
are in `pretrain/ckpt/summary.json`. Prints a table and writes
benchmarks/results/corpus_coverage.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

LATE = 16  # the token position from which issue 31 counted "late" words


def _sentence_positions(prompt: str, sentence: str) -> np.ndarray:
    """Token positions of `sentence`'s words inside `prompt` (it starts or ends it)."""
    from stagejax.data.stages import split_words

    p, s = split_words(prompt), split_words(sentence)
    first = 0 if p[:len(s)] == s else len(p) - len(s)
    return np.arange(first, first + len(s))


def study_phrase_late_share(tasks) -> float:
    """Share of the stage phrases' words at positions >= LATE in the study's TaskCtx prompts."""
    from stagejax import task_registry
    from stagejax.data.stages import ANNOTATION_SETS, split_words, stage_prompt

    late = total = 0
    for aset in ANNOTATION_SETS.values():
        for t in tasks:
            inst = task_registry.TASKS[t].language
            for phrase in aset.phrases[t]:
                n = len(split_words(stage_prompt(inst, phrase)))
                pos = np.arange(n - len(split_words(phrase)), n)
                late += int((pos >= LATE).sum())
                total += len(pos)
    return late / max(total, 1)


def preset_coverage(preset: str, corpus: str | None = None, corpus_seed: int | None = None) -> dict:
    from stagejax.config import get_preset
    from stagejax.data import pretrain_corpus as P

    cfg = get_preset(preset)
    if corpus is not None:
        cfg = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, corpus=corpus))
    seed = cfg.data.corpus_seed if corpus_seed is None else corpus_seed
    n = cfg.data.pretrain_demos_per_stage
    ids = P.corpus_task_ids(cfg.data)
    texts, late, total = [], 0, 0
    for t in ids:
        k = len(P.subtasks(t))
        demos = np.repeat(np.arange(n), k)
        stage = np.tile(np.arange(1, k + 1), n)
        prompts = P.episode_prompts(seed, t, demos, stage)
        picks = P.template_choices(seed, t, demos, stage)
        for prompt, s, pick in zip(prompts, stage, picks):
            pos = _sentence_positions(prompt, P.stage_sentences(t, int(s))[int(pick)])
            late += int((pos >= LATE).sum())
            total += len(pos)
        texts += prompts
    cov = P.coverage(texts, P.study_prompts(cfg.data.tasks))
    run = P.longest_shared_run(P.corpus_prompts(ids), P.study_quotes())
    return {"preset": preset, "corpus": cfg.data.corpus, "corpus_seed": seed,
            "tasks": list(cfg.data.tasks), "corpus_tasks": [P.TASK_TABLE[t].name or t for t in ids],
            "demos_per_stage": n, **cov,
            "sentence_words_late_share": round(late / max(total, 1), 4),
            "study_phrase_words_late_share": round(study_phrase_late_share(cfg.data.tasks), 4),
            "longest_shared_run": run}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--presets", default="paper,cpu,smoke")
    p.add_argument("--corpus", default="disjoint,in_domain", help="corpus kinds to measure")
    p.add_argument("--corpus-seeds", default="", help="extra corpus seeds for the first preset")
    p.add_argument("--json", type=Path, default=ROOT / "benchmarks" / "results" /
                   "corpus_coverage.json")
    args = p.parse_args(argv)
    from stagejax.data.pretrain_corpus import MAX_SHARED_RUN

    presets = [x for x in args.presets.split(",") if x]
    kinds = [x for x in args.corpus.split(",") if x]
    rows = [preset_coverage(name, kind) for kind in kinds for name in presets]
    rows += [preset_coverage(presets[0], kinds[0], int(s)) for s in args.corpus_seeds.split(",") if s]
    head = (f"{'preset':<7} {'corpus':<9} {'seed':>4} {'episodes':>8} {'words >=20':>11} "
            f"{'positions >=20':>15} {'fewest word/pos':>16} {f'late {LATE}+ corpus/study':>23} "
            f"{'longest run':>11}")
    print(head)
    print("-" * len(head))
    for r in rows:
        w, q = r["words"], r["positions"]
        print(f"{r['preset']:<7} {r['corpus']:<9} {r['corpus_seed']:>4} {r['episodes']:>8} "
              f"{w['covered']:>5}/{w['needed']:<5} {q['covered']:>7}/{q['needed']:<7} "
              f"{w['min']:>8}/{q['min']:<7} "
              f"{r['sentence_words_late_share']:>11.0%}/{r['study_phrase_words_late_share']:<11.0%} "
              f"{r['longest_shared_run']['words']:>11}")
    for r in rows:
        if r["words"]["below"]:
            print(f"{r['preset']} {r['corpus']}: words below 20: " + ", ".join(
                f"{k} {v}" for k, v in r["words"]["below"].items()))
    for kind in kinds:
        run = next(r["longest_shared_run"] for r in rows if r["corpus"] == kind)
        print(f"longest shared run ({kind}, {run['words']} words): {run['run']!r} in "
              f"{run['prompt']!r}, of {run['quote']!r}")
    print(f"bound for the disjoint corpus: MAX_SHARED_RUN = {MAX_SHARED_RUN} words")
    from stagejax._host import atomic_write_json, provenance

    args.json.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(args.json, {"provenance": provenance(), "max_shared_run": MAX_SHARED_RUN,
                                  "late_position": LATE, "rows": rows})
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
