"""stagejax: a pure-JAX rerun of the stage-information interface study on LIBERO-10 (MJX).

Subpackages: `sim` (LIBERO-10 on MJX), `data` (experts, demos, annotations, batches),
`model` (GR00T-style policy and progress model), `rollout` (stage pointer, closed loop,
evaluation), `experiment` (runner, jobs, artifacts, report). The presets and every protocol
number live in `config`. The CLI is `python -m stagejax.run` (or `python -m stagejax`).
JAX-free modules below them all: `config`, `errors`, the registries (`interface_registry`,
`task_registry`, `corpus_registry`, `recipes`; `_registry` is their shared shape),
`_optional` (the optional extras), `_host` (atomic writes, the JSON reader, folder locks,
durations, versions and provenance, the `--devices` check, LIBERO's init-state count).
"""

__version__ = "0.1.0"
