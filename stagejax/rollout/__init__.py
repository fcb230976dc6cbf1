"""Closed-loop evaluation: `pointer.update` (the stage pointer), `loop` (one episode as a
`lax.scan`, vmapped over envs), `evaluate(scene, Agent, cfg, ...) -> [EpisodeRecords]` (M
checkpoints as one program, one checkpoint the group of one; in `evaluation`, with `Agent`:
the evaluated policy params stacked over members, the progress params, the M interfaces,
prompts, norm stats and `Views` (the centre crop each model was trained with) in one bundle,
and `stack_params`), `csv`
(the episodes CSV: `records_to_rows`, `write_rows`, `read_rows`, `write_provenance`) and
`video.save_videos`.

Submodules load lazily so that CSV readers (the report) never import JAX. (The module is
`evaluation`, not `evaluate`, so that `rollout.evaluate` is always the function.)
"""

import importlib

_SUBMODULES = ("pointer", "loop", "evaluation", "csv", "video")
_NAMES = {"evaluate": "evaluation", "stack_params": "evaluation", "EpisodeRecords": "evaluation",
          "Agent": "evaluation", "Views": "evaluation", "save_videos": "video"}


def __getattr__(name):
    if name in _SUBMODULES:
        return importlib.import_module(f"stagejax.rollout.{name}")
    if name in _NAMES:
        return getattr(importlib.import_module(f"stagejax.rollout.{_NAMES[name]}"), name)
    raise AttributeError(f"module 'stagejax.rollout' has no attribute {name!r}")
