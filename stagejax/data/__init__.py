"""Scripted demos, stage annotations and training batches.

Public API: `annotations` (build/save/load -> Annotations, progress_targets, frame_stages),
`dataset` (z_value, NormStats, Dataset, Batch, sample_batch, load_dataset),
`demos.generate_demos(cfg, demos_dir)`, `pretrain_corpus` (build_corpus(cfg, dir),
load_corpus(dir) -> Corpus; the `disjoint` or `in_domain` corpus, `data.corpus`), its prompts
in `corpus_prompts` (templates, coverage, longest_shared_run), `lerobot` (export(run, dest,
fmt) to LeRobot v2.1 / v3, import_lerobot(dir, demos_dir, cfg)); stage phrases and
`formalize_language` (every prompt as GR00T N1.6 reads it) in `stages`, the scripted experts
in `experts`.
"""
