"""The one place that maps (interface, task text, stage phrase, pointer k, K_max, state) to
model inputs. Nothing else in the project branches on the interface.

Each interface is a record in `stagejax.interface_registry`; its code (registration order,
a traced int so all of them can be vmapped) selects what its record's `prompt` and `state` say:
  prompt "task"         task tokens            state "none"   state64 = [s_1..s_8, 0, 0, ...]
  prompt "task+phrase"  task + active phrase   state "z"      state64 = [s_1..s_8, z, 0, ...]
The study's three: 0 original (task, none), 1 taskctx (task+phrase, none), 2 stage_state
(task, z), with z = clip(2 (k - 1) / (K_max - 1) - 1, -1, 1) for the one-based pointer k.
z is never normalised by the task's own K_tau (paper, Ordinal Stage-State interface).
The progress model always reads task + active phrase and the eight state values.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from stagejax import interface_registry as registry
from stagejax.data import dataset
from stagejax.data.stages import K_MAX, stage_prompt  # stage_prompt: re-exported
from stagejax.errors import InputError

# The kinds of prompt and state this module builds; a record with another kind needs a branch
# in `policy_inputs` first.
_HANDLED = (("task", "task+phrase"), ("none", "z"))
if _HANDLED != (registry.PROMPTS, registry.STATES):
    raise ImportError(f"model.interfaces builds prompts {_HANDLED[0]} and states {_HANDLED[1]}, "
                      f"the registry has {registry.PROMPTS} and {registry.STATES}")


def interface_code(name_or_code) -> int:
    names = registry.names()
    if isinstance(name_or_code, str):
        if name_or_code not in names:
            raise InputError(f"unknown interface {name_or_code!r}; choose from {list(names)}")
        return names.index(name_or_code)
    code = int(name_or_code)
    if not 0 <= code < len(names):
        raise InputError(f"interface code {code} out of range 0..{len(names) - 1}")
    return code


def _by_code(field: str, value: str):
    """bool (num_interfaces,): which codes' records have `field == value` (read when traced)."""
    return jnp.asarray([getattr(r, field) == value for r in registry.records()])


def z_value(k, k_max: int = K_MAX):
    """Ordinal stage value of the one-based pointer k: 2 (k-1)/(K_max-1) - 1, clipped to [-1, 1]
    (`data.dataset.z_value`, always as an array so it can be traced)."""
    return dataset.z_value(jnp.asarray(k), k_max)


class PromptTable(NamedTuple):
    task_tokens: jax.Array  # i32 (T, L)
    task_stage_tokens: jax.Array  # i32 (T, K_MAX, L); rows past num_stages repeat the last
    num_stages: jax.Array  # i32 (T,)

    @classmethod
    def build(cls, tok, cfg_model, instructions, phrases) -> "PromptTable":
        """instructions: T strings; phrases: T sequences of <= K_MAX stage phrases (may be
        empty for single-instruction corpora: then the stage rows hold the task text alone)."""
        if len(instructions) != len(phrases):
            raise InputError(f"PromptTable.build: {len(instructions)} instructions but "
                             f"{len(phrases)} phrase lists")
        if tok.vocab_size > cfg_model.vocab_size:
            raise InputError(f"tokenizer has {tok.vocab_size} words > model.vocab_size="
                             f"{cfg_model.vocab_size}")
        n = len(instructions)
        length = cfg_model.max_prompt_len
        task = np.zeros((n, length), np.int32)
        stage = np.zeros((n, K_MAX, length), np.int32)
        num = np.zeros((n,), np.int32)
        for i, (text, ph) in enumerate(zip(instructions, phrases)):
            ph = tuple(ph)
            if len(ph) > K_MAX:
                raise InputError(f"prompt {i} ({text!r}) has {len(ph)} stage phrases > K_MAX="
                                 f"{K_MAX}")
            task[i] = tok.encode(text, length)
            rows = [tok.encode(stage_prompt(text, p), length) for p in ph] or [task[i]]
            rows += [rows[-1]] * (K_MAX - len(rows))
            stage[i] = np.stack(rows)
            num[i] = len(ph)
        return cls(jnp.asarray(task), jnp.asarray(stage), jnp.asarray(num))


def _stage_row(prompts: PromptTable, prompt_id, k):
    k_idx = jnp.clip(jnp.asarray(k, jnp.int32) - 1, 0, K_MAX - 1)
    return prompts.task_stage_tokens[prompt_id, k_idx]


def pad_state(state8, slot9, max_state_dim: int):
    """(B, 8) state and (B,) ninth value -> (B, max_state_dim) zero padded."""
    b = state8.shape[0]
    out = jnp.zeros((b, max_state_dim), jnp.float32)
    out = out.at[:, : state8.shape[1]].set(state8.astype(jnp.float32))
    return out.at[:, state8.shape[1]].set(slot9)


def policy_inputs(interface, prompts: PromptTable, *, prompt_id, k, state8, k_max: int = K_MAX,
                  max_state_dim: int = 64, phrase_k=None):
    """Policy inputs for a batch.

    interface: int code, scalar or (B,); prompt_id, k: i32 (B,), k the one-based ordinal
    pointer (drives z); phrase_k: one-based canonical phrase index for the TaskCtx text
    (defaults to k, as at rollout; training passes `Batch.phrase_stage`); state8: f32 (B, 8)
    normalised. Returns (tokens i32 (B, L), state f32 (B, max_state_dim)).
    """
    interface = jnp.asarray(interface, jnp.int32)
    task_tok = prompts.task_tokens[prompt_id]
    stage_tok = _stage_row(prompts, prompt_id, k if phrase_k is None else phrase_k)
    use_phrase = jnp.broadcast_to(_by_code("prompt", "task+phrase")[interface],
                                  (task_tok.shape[0],))
    tokens = jnp.where(use_phrase[:, None], stage_tok, task_tok)
    use_z = jnp.broadcast_to(_by_code("state", "z")[interface], (task_tok.shape[0],))
    slot9 = jnp.where(use_z, z_value(k, k_max), 0.0)
    return tokens, pad_state(state8, slot9, max_state_dim)


def progress_inputs(prompts: PromptTable, prompt_id, k, state8, max_state_dim: int = 64):
    """Progress-model inputs: task + phrase k tokens (k one-based canonical phrase index),
    eight state values (ninth zero)."""
    tokens = _stage_row(prompts, prompt_id, k)
    return tokens, pad_state(state8, jnp.zeros(state8.shape[:1]), max_state_dim)
