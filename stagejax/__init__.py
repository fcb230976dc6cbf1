"""stagejax: a pure-JAX rerun of the stage-information interface study on LIBERO-10 (MJX).

Subpackages: `sim` (LIBERO-10 on MJX), `data` (experts, demos, annotations, batches),
`model` (GR00T-style policy and progress model), `rollout` (stage pointer, closed loop,
evaluation), `experiment` (presets, runner, report). The CLI is `python -m stagejax.run`.
JAX-free modules below them all: `config`, `errors`, `interface_registry`, `_host` (atomic
writes, durations, versions and provenance, the `--devices` check, LIBERO-10's sizes).
"""

__version__ = "0.1.0"

