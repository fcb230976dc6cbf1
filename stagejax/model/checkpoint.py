"""Checkpoints: safetensors (params, optimizer state) + a JSON sidecar.

Layout of a checkpoint directory:
  params.safetensors     keys are flattened param paths, e.g. "dit/blocks/self_a/attn/q/w"
  opt_state.safetensors  optimizer-state leaves by their pytree path (absent if none saved)
  meta.json              format, config, config hash, model hash, step, key, `extra`
                         (e.g. normalisation stats), jax / mujoco versions, param shapes
The directory is written under a temporary name and renamed into place.
"""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import shutil
import tempfile
from typing import Any, NamedTuple

import jax
import numpy as np
from safetensors.numpy import load_file, save_file

from stagejax import config as config_lib
from stagejax.errors import CheckpointError

FORMAT = "stagejax-checkpoint/1"
PARAMS_FILE, OPT_FILE, META_FILE = "params.safetensors", "opt_state.safetensors", "meta.json"
# fields that change numerics but not the parameter tree: a checkpoint may be loaded across them
_COMPATIBLE_MODEL_FIELDS = ("compute_dtype", "num_inference_steps")


class Checkpoint(NamedTuple):
    params: dict
    opt_state: Any  # restored into `opt_template` when given, else a flat {path: array} dict
    step: int
    meta: dict


def _path_str(path) -> str:
    parts = []
    for p in path:
        for attr in ("key", "idx", "name"):
            if hasattr(p, attr):
                parts.append(str(getattr(p, attr)))
                break
        else:
            parts.append(str(p))
    return "/".join(parts)


def flatten(tree) -> dict[str, np.ndarray]:
    flat = {}
    for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]:
        a = np.asarray(leaf)  # (np.ascontiguousarray would turn 0-d counts into 1-d)
        flat[_path_str(path)] = a if a.flags.c_contiguous else a.copy()
    return flat


def unflatten_params(flat: dict[str, np.ndarray]) -> dict:
    tree: dict = {}
    for k in sorted(flat):
        node = tree
        *parents, leaf = k.split("/")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = flat[k]
    return tree


def restore_into(template, flat: dict[str, np.ndarray], where: str):
    """Fill `template`'s leaves from `flat` by path (shapes and dtypes checked)."""
    leaves, _ = jax.tree_util.tree_flatten_with_path(template)
    out = []
    missing = [_path_str(p) for p, _ in leaves if _path_str(p) not in flat]
    if missing:
        raise CheckpointError(f"{where}: missing entries {missing[:5]} (of {len(missing)})")
    for path, leaf in leaves:
        v = flat[_path_str(path)]
        if tuple(v.shape) != tuple(np.shape(leaf)):
            raise CheckpointError(f"{where}: entry {_path_str(path)!r} has shape {v.shape}, "
                                  f"expected {np.shape(leaf)}")
        out.append(jax.numpy.asarray(v, dtype=getattr(leaf, "dtype", v.dtype)))
    return jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(template), out)


def _versions() -> dict:
    v = {"jax": jax.__version__, "jaxlib": getattr(jax.lib, "__version__", None)}
    try:
        import mujoco  # noqa: PLC0415

        v["mujoco"] = mujoco.__version__
    except ImportError:
        v["mujoco"] = None
    try:
        import stagejax  # noqa: PLC0415

        v["stagejax"] = stagejax.__version__
    except (ImportError, AttributeError):
        pass
    return v


def _model_cfg(cfg):
    return cfg.model if hasattr(cfg, "model") else cfg


def _json_default(o):
    if isinstance(o, np.ndarray) or isinstance(o, jax.Array):
        return np.asarray(o).tolist()
    if isinstance(o, (np.integer, np.floating)):
        return o.item()
    if dataclasses.is_dataclass(o):
        return dataclasses.asdict(o)
    if hasattr(o, "to_dict"):
        return o.to_dict()
    raise TypeError(f"cannot store {type(o).__name__} in a checkpoint sidecar")


def save(ckpt_dir, params, opt_state, step: int, cfg, extra: dict | None = None, key=None) -> None:
    """Write a checkpoint directory atomically. cfg: StudyConfig (or ModelConfig)."""
    ckpt_dir = pathlib.Path(ckpt_dir)
    ckpt_dir.parent.mkdir(parents=True, exist_ok=True)
    flat_params = flatten(params)
    meta = {
        "format": FORMAT,
        "step": int(step),
        "config": config_lib.to_dict(cfg),
        "config_hash": config_lib.config_hash(cfg),
        "model_config": config_lib.to_dict(_model_cfg(cfg)),
        "model_hash": config_lib.config_hash(_model_cfg(cfg)),
        "key": None if key is None else np.asarray(jax.random.key_data(key)
                                                   if jax.numpy.issubdtype(key.dtype, jax.dtypes.prng_key)
                                                   else key).tolist(),
        "extra": extra or {},
        "versions": _versions(),
        "params": {k: list(v.shape) for k, v in flat_params.items()},
        "has_opt_state": opt_state is not None,
    }
    tmp = pathlib.Path(tempfile.mkdtemp(dir=ckpt_dir.parent, prefix=f".{ckpt_dir.name}.tmp-"))
    try:
        save_file(flat_params, str(tmp / PARAMS_FILE))
        if opt_state is not None:
            save_file(flatten(opt_state), str(tmp / OPT_FILE))
        (tmp / META_FILE).write_text(json.dumps(meta, indent=1, default=_json_default))
        old = None
        if ckpt_dir.exists():
            old = ckpt_dir.with_name(f".{ckpt_dir.name}.old-{os.getpid()}")
            os.replace(ckpt_dir, old)
        os.replace(tmp, ckpt_dir)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def read_meta(ckpt_dir) -> dict:
    path = pathlib.Path(ckpt_dir) / META_FILE
    if not path.exists():
        raise CheckpointError(f"{path}: no checkpoint sidecar (missing or incomplete checkpoint)")
    try:
        meta = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise CheckpointError(f"{path}: corrupt sidecar ({e})") from None
    if meta.get("format") != FORMAT:
        raise CheckpointError(f"{path}: format {meta.get('format')!r}, expected {FORMAT!r}")
    return meta


def check_compatible(meta: dict, expected_cfg, where: str) -> None:
    """CheckpointError naming every model field that differs from `expected_cfg`."""
    want = config_lib.to_dict(_model_cfg(expected_cfg))
    have = meta.get("model_config", {})
    bad = [f"model.{k} (checkpoint {have.get(k)!r}, expected {v!r})"
           for k, v in sorted(want.items())
           if k not in _COMPATIBLE_MODEL_FIELDS and have.get(k) != v]
    if bad:
        raise CheckpointError(f"{where}: checkpoint was made by an incompatible config: "
                              + "; ".join(bad))


def load(ckpt_dir, expected_cfg, opt_template=None) -> Checkpoint:
    """Restore params (float32, exact), optimizer state and step; check the config first.

    opt_template: an optimizer state of the right structure (e.g. `tx.init(params)`); the
    stored leaves are put into it. Without it `opt_state` is the flat dict (or None).
    """
    ckpt_dir = pathlib.Path(ckpt_dir)
    meta = read_meta(ckpt_dir)
    check_compatible(meta, expected_cfg, str(ckpt_dir / META_FILE))
    pfile = ckpt_dir / PARAMS_FILE
    try:
        flat = load_file(str(pfile))
    except Exception as e:  # noqa: BLE001 - safetensors raises several types
        raise CheckpointError(f"{pfile}: cannot read ({e})") from None
    from stagejax.model import policy  # noqa: PLC0415

    ref = jax.eval_shape(lambda: policy.init(jax.random.PRNGKey(0), _model_cfg(expected_cfg)))
    params = restore_into(ref, flat, str(pfile))
    opt_state = None
    if meta.get("has_opt_state"):
        ofile = ckpt_dir / OPT_FILE
        try:
            oflat = load_file(str(ofile))
        except Exception as e:  # noqa: BLE001
            raise CheckpointError(f"{ofile}: cannot read ({e})") from None
        opt_state = oflat if opt_template is None else restore_into(opt_template, oflat, str(ofile))
    return Checkpoint(params, opt_state, int(meta["step"]), meta)
