"""Shared tiny configs and synthetic data for the model tests (not a test file)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from stagejax import config
from stagejax.data.stages import STAGE_PHRASES
from stagejax.model import interfaces, tokenizer


def tiny_cfg(**model_kw):
    cfg = config.get_preset("smoke")
    model = dataclasses.replace(cfg.model, width=32, heads=2, encoder_layers=1, top_layers=1,
                                dit_layers=4, **model_kw)
    train = config.replace_train(cfg.train, batch_size=8, log_every=5)
    return dataclasses.replace(cfg, model=model, train=train)


def prompt_table(cfg):
    tok = tokenizer.Tokenizer.build()
    return tok, interfaces.PromptTable.build(tok, cfg.model, tokenizer.task_languages(),
                                             STAGE_PHRASES)



def synthetic_dataset(n=8, res=16, seed=0):
    rng = np.random.default_rng(seed)
    return {
        "images": jnp.asarray(rng.integers(0, 256, (n, 2, res, res, 3), dtype=np.uint8)),
        "state": jnp.asarray(rng.uniform(-1, 1, (n, 8)).astype(np.float32)),
        "actions": jnp.asarray(rng.uniform(-1, 1, (n, 16, 7)).astype(np.float32)),
        "action_mask": jnp.ones((n, 16), jnp.float32).at[0, 10:].set(0.0),
        "task_id": jnp.asarray(np.arange(n) % 10, jnp.int32),
        "stage": jnp.asarray(np.arange(n) % 3 + 1, jnp.int32),
        "progress": jnp.asarray(rng.uniform(0, 1, n).astype(np.float32)),
        "prompt_id": jnp.asarray(np.arange(n) % 10, jnp.int32),
        "phrase_stage": jnp.asarray(np.arange(n) % 3 + 1, jnp.int32),
    }


def sample_all(dataset, key, batch_size):
    """Batch = the first `batch_size` examples, in order (a fixed batch to overfit)."""
    from stagejax.data.dataset import Batch

    return Batch(**{k: v[:batch_size] for k, v in dataset.items()})


def sample_uniform(dataset, key, batch_size):
    from stagejax.data.dataset import Batch

    n = dataset["state"].shape[0]
    idx = jax.random.randint(key, (batch_size,), 0, n)
    return Batch(**{k: v[idx] for k, v in dataset.items()})


def real_env_setup(n_policies: int = 1, **rollout_overrides):
    """The smoke config and real scene, the project's prompt table, `n_policies` random-init
    policies (keys 10, 11, ... when several; key 0 when one), a random-init progress model and
    LIBERO-range norm stats, for rollout tests on the real env. The progress threshold is
    lowered to 0.4 so that the random progress model (p ~ 0.5) moves the pointer."""
    from stagejax import sim
    from stagejax.data.dataset import NormStats
    from stagejax.model import policy

    cfg = config.get_preset("smoke")
    cfg = dataclasses.replace(cfg, rollout=dataclasses.replace(
        cfg.rollout, **{"progress_threshold": 0.4, **rollout_overrides}))
    scene = sim.build_scene(cfg.sim)
    tok = tokenizer.Tokenizer.build()
    prompts = interfaces.PromptTable.build(tok, cfg.model, [t.language for t in sim.TASKS],
                                           STAGE_PHRASES)
    keys = [0] if n_policies == 1 else [10 + j for j in range(n_policies)]
    pols = [policy.init(jax.random.key(k), cfg.model) for k in keys]
    prog = policy.init(jax.random.key(1), cfg.model)
    ns = NormStats(np.array([-0.5, -0.5, 0.5, -3.2, -3.2, -3.2, 0.0, -0.04], np.float32),
                   np.array([0.5, 0.5, 1.5, 3.2, 3.2, 3.2, 0.04, 0.0], np.float32),
                   np.full(7, -1, np.float32), np.ones(7, np.float32))
    return cfg, scene, pols, prog, prompts, ns


def run_on_cpu_devices(code: str, n_devices: int, timeout: int = 300) -> str:
    """Run `code` in a fresh Python with `n_devices` virtual CPU devices (XLA's device count is
    fixed when JAX starts, so it needs its own process); the tests folder is on its path.
    Returns stdout; fails the calling test with the child's stderr when it exits non-zero."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    env = {**os.environ, "XLA_FLAGS": f"--xla_force_host_platform_device_count={n_devices}",
           "JAX_PLATFORMS": "cpu"}
    here = str(Path(__file__).resolve().parent)
    out = subprocess.run([sys.executable, "-c", f"import sys; sys.path.insert(0, {here!r})\n" + code],
                         capture_output=True, text=True, env=env, timeout=timeout)
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout
