"""Checkpoints that stand alone: safetensors weights + the JSON a user needs to run them.

Layout of a checkpoint directory (format `stagejax-checkpoint/2`):
  model.safetensors      params; keys are flattened param paths, e.g. "dit/blocks/self_a/attn/q/w"
  config.json            the resolved study config (its `model` section is the architecture),
                         `interface` (the policy interface and the LIBERO-10 prompts it runs
                         with: instructions, stage phrases, k_max) and `checkpoint` (format,
                         phase, step, hashes, `extra`, versions, param shapes)
  tokenizer.json         the word list (ids = positions) and its fingerprint
  norm_stats.json        the min-max normalisation of state and action (data.dataset.NormStats)
  training_state/        only what resuming training needs: optimizer.safetensors (optimizer
                         leaves by pytree path, absent if none saved) and state.json (step, key)
The directory is written under a temporary name and renamed into place.
`load_pretrained(dir)` rebuilds the policy from the folder alone; `load(dir, cfg)` restores
params and optimizer state for a config that must match.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import pathlib
from typing import Any, NamedTuple

import jax
import numpy as np
from safetensors.numpy import load_file, save_file

from stagejax import config as config_lib
from stagejax import recipes
from stagejax._host import building, library_versions, read_json, umask_mode
from stagejax.data.dataset import NormStats
from stagejax.data.stages import K_MAX
from stagejax.errors import CheckpointError, StagejaxError
from stagejax.interface_registry import names as interface_names
from stagejax.model import policy
from stagejax.model.interfaces import PromptTable
from stagejax.model.tokenizer import Tokenizer

FORMAT = "stagejax-checkpoint/2"
OLD_FORMATS = ("stagejax-checkpoint/1",)
PARAMS_FILE, CONFIG_FILE = "model.safetensors", "config.json"
TOKENIZER_FILE, NORM_FILE = "tokenizer.json", "norm_stats.json"
STATE_DIR = "training_state"
OPT_FILE, STATE_FILE = f"{STATE_DIR}/optimizer.safetensors", f"{STATE_DIR}/state.json"
TOKENIZER_FORMAT = "stagejax-tokenizer/1"
OLD_META_FILE = "meta.json"  # format 1's sidecar (its weights were params.safetensors)
# fields that change numerics but not the parameter tree: a checkpoint may be loaded across them
COMPATIBLE_MODEL_FIELDS = ("compute_dtype", "num_inference_steps")
_SECTIONS = ("interface", "checkpoint")  # config.json keys beside the study config's


@dataclasses.dataclass(frozen=True)
class InterfaceSpec:
    """What the policy is prompted with: the interface (None for a progress model) and one
    prompt row per LIBERO-10 task (its instruction and stage phrases, canonical order)."""

    name: str | None  # original | taskctx | stage_state
    k_max: int
    instructions: tuple[str, ...]
    stage_phrases: tuple[tuple[str, ...], ...]
    annotations: str | None = None  # the annotation set (or file) the phrases came from

    def to_dict(self) -> dict:
        return {"name": self.name, "k_max": int(self.k_max),
                "instructions": list(self.instructions),
                "stage_phrases": [list(p) for p in self.stage_phrases],
                "annotations": self.annotations}

    @staticmethod
    def from_dict(d, where: str) -> "InterfaceSpec":
        if not isinstance(d, dict):
            raise CheckpointError(f"{where}: field 'interface' missing or not an object")
        for name in ("name", "k_max", "instructions", "stage_phrases"):
            if name not in d:
                raise CheckpointError(f"{where}: field 'interface.{name}' missing")
        if d["name"] is not None and d["name"] not in interface_names():
            raise CheckpointError(f"{where}: interface.name {d['name']!r} is not one of "
                                  f"{list(interface_names())} (or null for a progress model)")
        if not isinstance(d["k_max"], int) or not 2 <= d["k_max"] <= K_MAX:
            raise CheckpointError(f"{where}: interface.k_max {d['k_max']!r} must be an "
                                  f"integer 2..{K_MAX}")
        inst, phrases = d["instructions"], d["stage_phrases"]
        if (not isinstance(inst, list) or not inst
                or not all(isinstance(s, str) and s.strip() for s in inst)):
            raise CheckpointError(f"{where}: interface.instructions must be a non-empty list "
                                  "of non-empty strings")
        if not isinstance(phrases, list) or len(phrases) != len(inst):
            raise CheckpointError(f"{where}: interface.stage_phrases must hold one list per "
                                  f"instruction ({len(inst)})")
        for t, ph in enumerate(phrases):
            if (not isinstance(ph, list) or len(ph) > K_MAX
                    or not all(isinstance(s, str) and s.strip() for s in ph)):
                raise CheckpointError(f"{where}: interface.stage_phrases[{t}] must be at most "
                                      f"{K_MAX} non-empty strings, got {ph!r}")
        return InterfaceSpec(d["name"], d["k_max"], tuple(inst),
                             tuple(tuple(p) for p in phrases), d.get("annotations"))


class Pretrained(NamedTuple):
    """Everything `load_pretrained` rebuilds from a checkpoint folder."""

    params: dict
    model: Any  # config.ModelConfig: the architecture
    interface: InterfaceSpec
    tokenizer: Any  # model.tokenizer.Tokenizer
    norm_stats: Any  # data.dataset.NormStats
    config: Any  # config.StudyConfig it was trained under (None if saved with a ModelConfig)
    step: int
    phase: str | None  # pretrain | progress | finetune (from `extra`)
    path: pathlib.Path
    meta: dict  # config.json's `checkpoint` section

    @property
    def crop_scale(self) -> float:
        """The crop this model was trained with, which it sees at evaluation (1: none)."""
        if self.config is None or self.phase not in recipes.PHASES:
            return 1.0
        return float(self.config.train.recipe(self.phase).crop_scale)

    def prompts(self):
        """The interface's PromptTable (one row per task) under this tokenizer."""
        return PromptTable.build(self.tokenizer, self.model, list(self.interface.instructions),
                                 [list(p) for p in self.interface.stage_phrases])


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


def _key_list(key):
    if key is None:
        return None
    data = jax.random.key_data(key) if jax.numpy.issubdtype(key.dtype, jax.dtypes.prng_key) else key
    return np.asarray(data).tolist()


def tokenizer_dict(tok) -> dict:
    return {"format": TOKENIZER_FORMAT, "words": list(tok.words), "fingerprint": tok.fingerprint}


def load_tokenizer(folder):
    """The Tokenizer of a checkpoint folder; CheckpointError naming the file and field."""
    path = pathlib.Path(folder) / TOKENIZER_FILE
    d = _read_json(path, "the tokenizer")
    words = d.get("words") if isinstance(d, dict) else None
    if not isinstance(words, list) or len(words) < 3 or not all(isinstance(w, str) for w in words):
        raise CheckpointError(f"{path}: field 'words' missing or not a list of strings")
    tok = Tokenizer(words=tuple(words))
    if d.get("fingerprint") not in (None, tok.fingerprint):
        raise CheckpointError(f"{path}: field 'fingerprint' {d['fingerprint']!r} does not match "
                              f"its words ({tok.fingerprint}); the file was edited or truncated")
    return tok


def _read_json(path: pathlib.Path, what: str):
    """`_host.read_json` for a checkpoint's file; a missing one also says what to do with a
    folder of the old format."""
    try:
        return read_json(path, CheckpointError, f"{what} of the checkpoint in {path.parent}")
    except CheckpointError as e:
        hint = _old_hint(path.parent) if not path.exists() else ""
        raise CheckpointError(f"{e}{hint}") from None


def _old_hint(folder: pathlib.Path) -> str:
    """What to do with a folder written by format 1 (no config.json sections, norm stats or
    model.safetensors): it can only be rebuilt."""
    old = folder / OLD_META_FILE
    if not old.is_file():
        return ""
    try:
        fmt = read_json(old, CheckpointError, kind=dict).get("format")
    except CheckpointError:  # only a hint: an unreadable old file says "format ?"
        fmt = None
    return (f". It holds {OLD_META_FILE} (format {fmt or '?'}): a checkpoint made by older "
            f"stagejax, without the files {FORMAT} needs ({PARAMS_FILE}, {CONFIG_FILE} with "
            f"'interface' and 'checkpoint', {TOKENIZER_FILE}, {NORM_FILE}); rebuild it with "
            "this version (rerun its step with --force)")


def save(ckpt_dir, params, opt_state, step: int, cfg, extra: dict | None = None, key=None, *,
         tokenizer=None, norm_stats=None, interface: InterfaceSpec | None = None) -> None:
    """Write a checkpoint directory atomically. cfg: StudyConfig (or ModelConfig).

    tokenizer, norm_stats, interface: what `load_pretrained` needs; a checkpoint saved without
    them still restores with `load`, and `load_pretrained` names the missing piece.
    """
    ckpt_dir = pathlib.Path(ckpt_dir)
    ckpt_dir.parent.mkdir(parents=True, exist_ok=True)
    flat_params = flatten(params)
    model_cfg = _model_cfg(cfg)
    study = config_lib.to_dict(cfg) if hasattr(cfg, "model") else {"model": config_lib.to_dict(cfg)}
    extra = dict(extra or {})
    files = [PARAMS_FILE, CONFIG_FILE]
    if tokenizer is not None:
        files.append(TOKENIZER_FILE)
    if norm_stats is not None:
        files.append(NORM_FILE)
    section = {
        "format": FORMAT,
        "phase": extra.get("phase"),
        "step": int(step),
        "config_hash": config_lib.config_hash(cfg),
        "model_hash": config_lib.config_hash(model_cfg),
        "extra": extra,
        "versions": library_versions(),
        "params": {k: list(v.shape) for k, v in flat_params.items()},
        "files": files,
        "has_opt_state": opt_state is not None,
    }
    doc = {**study, "interface": None if interface is None else interface.to_dict(),
           "checkpoint": section}
    state = {"format": FORMAT, "step": int(step), "key": _key_list(key),
             "has_opt_state": opt_state is not None}
    with building(ckpt_dir) as tmp:  # the whole folder appears at once, or not at all
        save_file(flat_params, str(tmp / PARAMS_FILE))
        (tmp / STATE_DIR).mkdir()
        if opt_state is not None:
            save_file(flatten(opt_state), str(tmp / OPT_FILE))
        (tmp / STATE_FILE).write_text(json.dumps(state, indent=1))
        if tokenizer is not None:
            (tmp / TOKENIZER_FILE).write_text(json.dumps(tokenizer_dict(tokenizer), indent=1))
        if norm_stats is not None:
            (tmp / NORM_FILE).write_text(json.dumps(norm_stats.to_dict(), indent=1))
        (tmp / CONFIG_FILE).write_text(json.dumps(doc, indent=1, default=_json_default))
        _readable(tmp)


def _readable(folder: pathlib.Path) -> None:
    """Give a published folder the umask's permissions (safetensors writes owner-only files),
    so that a shared checkpoint can be read by others."""
    for path in [folder, *folder.rglob("*")]:
        os.chmod(path, umask_mode(directory=path.is_dir()))


def _read_config(ckpt_dir: pathlib.Path) -> dict:
    """config.json of a checkpoint, with its `checkpoint` section checked (format)."""
    path = ckpt_dir / CONFIG_FILE
    if not ckpt_dir.is_dir():
        raise CheckpointError(f"{ckpt_dir}: no such checkpoint folder (a checkpoint holds "
                              f"{CONFIG_FILE}, {PARAMS_FILE}, {TOKENIZER_FILE}, {NORM_FILE})")
    doc = _read_json(path, "the model config and interface")
    section = doc.get("checkpoint") if isinstance(doc, dict) else None
    if not isinstance(section, dict):
        raise CheckpointError(f"{path}: field 'checkpoint' missing (not a checkpoint's config)"
                              + _old_hint(ckpt_dir))
    if section.get("format") != FORMAT:
        raise CheckpointError(f"{path}: checkpoint.format {section.get('format')!r}, expected "
                              f"{FORMAT!r}")
    if not isinstance(doc.get("model"), dict):
        raise CheckpointError(f"{path}: field 'model' missing or not an object")
    return doc


def read_meta(ckpt_dir) -> dict:
    """The `checkpoint` section of config.json, plus `model_config`, `config` (the study
    config's dict) and `key` (from training_state/state.json, None if absent)."""
    ckpt_dir = pathlib.Path(ckpt_dir)
    doc = _read_config(ckpt_dir)
    meta = dict(doc["checkpoint"])
    meta["model_config"] = doc["model"]
    meta["config"] = {k: v for k, v in doc.items() if k not in _SECTIONS}
    meta["interface"] = doc.get("interface")
    try:
        state = read_json(ckpt_dir / STATE_FILE, CheckpointError, default=None)
    except CheckpointError:  # as before: the key is a record, evaluating needs no training state
        state = None
    meta["key"] = state.get("key") if isinstance(state, dict) else None
    return meta


def check_compatible(meta: dict, expected_cfg, where: str) -> None:
    """CheckpointError naming every model field that differs from `expected_cfg`."""
    want = config_lib.to_dict(_model_cfg(expected_cfg))
    have = meta.get("model_config", {})
    bad = [f"model.{k} (checkpoint {have.get(k)!r}, expected {v!r})"
           for k, v in sorted(want.items())
           if k not in COMPATIBLE_MODEL_FIELDS and have.get(k) != v]
    if bad:
        raise CheckpointError(f"{where}: checkpoint was made by an incompatible config: "
                              + "; ".join(bad))


def _load_params(ckpt_dir: pathlib.Path, model_cfg) -> dict:
    pfile = ckpt_dir / PARAMS_FILE
    if not pfile.is_file():
        raise CheckpointError(f"{pfile}: missing (the weights of the checkpoint)")
    try:
        flat = load_file(str(pfile))
    except Exception as e:  # noqa: BLE001 - safetensors raises several types
        raise CheckpointError(f"{pfile}: cannot read ({e})") from None
    ref = jax.eval_shape(lambda: policy.init(jax.random.PRNGKey(0), model_cfg))
    if policy.MASK_TOKEN in flat:  # trained with state dropout: GR00T's learned mask token
        ref = {**ref, policy.MASK_TOKEN: jax.ShapeDtypeStruct((model_cfg.width,), np.float32)}
    return restore_into(ref, flat, str(pfile))


def trained_recipe(meta: dict):
    """The `recipes.Recipe` a checkpoint was trained with, from its config.json (`read_meta`'s
    `config` and `phase`); None when it does not say (a checkpoint saved with a ModelConfig
    only, or without a phase). A config of before the recipe records reads as today's
    defaults (it had no regularisation)."""
    phase, study = meta.get("phase"), meta.get("config") or {}
    if phase not in recipes.PHASES or not isinstance(study.get("train"), dict):
        return None
    try:
        return config_lib.from_dict({"train": study["train"]}).train.recipe(phase)
    except (StagejaxError, TypeError, ValueError) as e:
        raise CheckpointError(f"config.json of a {phase} checkpoint: bad train section ({e})") from None


def view_crop(ckpt_dir) -> float:
    """The crop a checkpoint's model sees at evaluation: the `crop_scale` it was trained with
    (`model.augment.eval_view`; 1: none)."""
    rec = trained_recipe(read_meta(ckpt_dir))
    return 1.0 if rec is None else float(rec.crop_scale)


def load(ckpt_dir, expected_cfg, opt_template=None) -> Checkpoint:
    """Restore params (float32, exact), optimizer state and step; check the config first.

    opt_template: an optimizer state of the right structure (e.g. `tx.init(params)`); the
    stored leaves (training_state/optimizer.safetensors) are put into it. Without it
    `opt_state` is the flat dict (or None).
    """
    ckpt_dir = pathlib.Path(ckpt_dir)
    meta = read_meta(ckpt_dir)
    check_compatible(meta, expected_cfg, str(ckpt_dir / CONFIG_FILE))
    params = _load_params(ckpt_dir, _model_cfg(expected_cfg))
    opt_state = None
    if meta.get("has_opt_state"):
        ofile = ckpt_dir / OPT_FILE
        try:
            oflat = load_file(str(ofile))
        except Exception as e:  # noqa: BLE001
            raise CheckpointError(f"{ofile}: cannot read ({e})") from None
        opt_state = oflat if opt_template is None else restore_into(opt_template, oflat, str(ofile))
    return Checkpoint(params, opt_state, int(meta["step"]), meta)


def _model_config_from(d: dict, where: str):
    names = {f.name for f in dataclasses.fields(config_lib.ModelConfig)}
    unknown, missing = sorted(set(d) - names), sorted(names - set(d))
    if unknown:
        raise CheckpointError(f"{where}: unknown field(s) {['model.' + n for n in unknown]}")
    if missing:
        raise CheckpointError(f"{where}: field(s) {['model.' + n for n in missing]} missing")
    for f in dataclasses.fields(config_lib.ModelConfig):
        # every model field is an int (a size, > 0) or a str: anything else (null, a float,
        # a bool) would fail later, deep inside JAX, instead of here naming the field
        kind, value = type(f.default), d[f.name]
        if type(value) is not kind or (kind is int and value <= 0):
            raise CheckpointError(f"{where}: field model.{f.name} is {value!r}; expected "
                                  f"{'a positive integer' if kind is int else 'a ' + kind.__name__}")
    try:
        return config_lib.ModelConfig(**d)
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"{where}: bad model config ({e})") from None


def load_pretrained(ckpt_dir) -> Pretrained:
    """Rebuild a policy (or progress model) from its checkpoint folder alone.

    Reads config.json (model config, interface), model.safetensors, tokenizer.json and
    norm_stats.json; each missing or malformed piece raises CheckpointError naming the file
    and the field. training_state/ is not needed.
    """
    ckpt_dir = pathlib.Path(ckpt_dir)
    doc = _read_config(ckpt_dir)
    where = str(ckpt_dir / CONFIG_FILE)
    model_cfg = _model_config_from(doc["model"], where)
    if doc.get("interface") is None:
        raise CheckpointError(f"{where}: field 'interface' missing (saved without its "
                              "interface and prompts)")
    interface = InterfaceSpec.from_dict(doc["interface"], where)
    study = {k: v for k, v in doc.items() if k not in _SECTIONS}
    cfg = None
    if set(study) - {"model"}:
        try:
            cfg = config_lib.from_dict(study)
        except (StagejaxError, TypeError, ValueError) as e:
            raise CheckpointError(f"{where}: bad study config ({e})") from None
        cfg = dataclasses.replace(cfg, model=model_cfg)
    tok = load_tokenizer(ckpt_dir)
    if tok.vocab_size > model_cfg.vocab_size:
        raise CheckpointError(f"{ckpt_dir / TOKENIZER_FILE}: {tok.vocab_size} words > "
                              f"model.vocab_size {model_cfg.vocab_size} in {where}")
    npath = ckpt_dir / NORM_FILE
    if not npath.is_file():
        raise CheckpointError(f"{npath}: missing (the normalisation stats of the checkpoint)")
    try:
        norm = NormStats.load(npath)
    except StagejaxError as e:
        raise CheckpointError(str(e)) from None
    params = _load_params(ckpt_dir, model_cfg)
    section = doc["checkpoint"]
    return Pretrained(params, model_cfg, interface, tok, norm, cfg, int(section.get("step", 0)),
                      section.get("phase"), ckpt_dir, section)


def content_hash(ckpt_dir) -> str:
    """12-hex fingerprint of what `load_pretrained` reads (weights, config, tokenizer, norm
    stats): the same for a copy of the folder anywhere, different after any change."""
    ckpt_dir = pathlib.Path(ckpt_dir)
    h = hashlib.sha256()
    for name in (PARAMS_FILE, CONFIG_FILE, TOKENIZER_FILE, NORM_FILE):
        h.update(name.encode() + b"\0")
        path = ckpt_dir / name
        if path.is_file():
            with open(path, "rb") as f:
                for block in iter(lambda: f.read(1 << 20), b""):
                    h.update(block)
        h.update(b"\0")
    return h.hexdigest()[:12]
