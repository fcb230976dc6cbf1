"""Output folders, atomic writes and the DONE markers that make every step resumable.

Layout under `--out` (contracts.md): `demos/`, `pretrain/`, `progress/`,
`direct/{seed}/{interface}/{ckpt,eval}/`, `direct/episodes.csv`, `direct/table.md`, same for
`continuation/`; evaluations over another horizon than the suite's beside them
(`{seed}/{interface}/eval-720/`, `direct/eval-720/episodes.csv`: `eval_horizon`). Each step
folder holds `config.json` (the resolved config) and, written last, `DONE.json` with the hash
of the config fields that determine the artifact. A folder is reused
only when its marker exists and the hash matches; a folder whose marker names another hash was
made by another config, and `check_complete` says which fields differ (unless `force`).

Folders are built in a hidden temp sibling and published with `os.replace`, so a crash leaves
either the old folder or nothing — never half an artifact under the final name
(`publish_step`: build, write config.json and DONE.json, publish).

The study's own keys and folders: `SPECS` (the config fields each step depends on),
`step_key(cfg, step, ...)` (those fields, the upstream steps' hashes, the format versions and,
for grouped cells, the group's members) and `step_folder(out, step, ...)`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import os
import sys
import time
from pathlib import Path
from typing import Iterator, Mapping, Sequence

# The atomic file / folder writers are defined once in stagejax._host (model and data use
# them too); re-exported here, where the runner and the benchmarks look for them.
from stagejax._host import (atomic_path, atomic_write_bytes, atomic_write_json,  # noqa: F401
                            atomic_write_text, atomic_writer, building, clean_stale_temps,
                            publish_dir)
from stagejax import config as config_mod
from stagejax import recipes
from stagejax.config import StudyConfig, to_dict
from stagejax.errors import ConfigError
from stagejax.data import demos, pretrain_corpus
from stagejax.experiment import groups, source_quality
from stagejax.experiment.arrangements import ARRANGEMENTS
from stagejax.model import checkpoint
from stagejax.rollout import csv as rollout_csv

DONE = "DONE.json"
CONFIG = "config.json"
MARKER_FORMAT = "stagejax-done/1"


# ---------------------------------------------------------------------------------------
# layout


def step_dir(out, *parts) -> Path:
    """`OUT/part/part/...` as a Path; parts may be ints (seeds) or strings."""
    return Path(out).joinpath(*(str(p) for p in parts))


_STEP_DIRS = {"demos": ("demos",), "corpus": ("pretrain", "corpus"), "pretrain": ("pretrain", "ckpt"),
              "source_quality": ("pretrain", "quality"), "progress": ("progress", "ckpt")}


def eval_horizon(cfg: StudyConfig) -> int | None:
    """The evaluation horizon when it is not the task suite's own (`rollout.max_steps` other
    than `sim.max_episode_steps`, e.g. NVIDIA's 720 for LIBERO-10's 520), else None. Such
    evaluations go beside the suite's, in folders named with it (`step_folder`,
    `arrangement_folder`)."""
    steps = cfg.rollout.max_steps
    return None if steps == cfg.sim.max_episode_steps else int(steps)


def eval_suffix(pointer: str = "learned", horizon: int | None = None) -> str:
    """What an eval folder's name adds for another pointer or horizon: "-oracle", "-720"."""
    return (f"-{pointer}" if pointer != "learned" else "") + (f"-{horizon}" if horizon else "")


def step_folder(out, step: str, seed=None, interface=None, part=None, *,
                pointer: str = "learned", horizon: int | None = None) -> Path:
    """The folder of a step under `out`: a shared step's (`demos`, `corpus`, `pretrain`,
    `source_quality`, `progress`) or an arrangement cell's part (`ckpt`, `eval`; the
    evaluation of a pointer other than the learned one goes beside it, `eval-<pointer>`, and
    one over another horizon than the suite's too (`eval_horizon`): `eval-720`,
    `eval-oracle-720`; the source check's step 0 at that horizon in `quality-720`)."""
    if step == "source_quality" and horizon:
        return step_dir(out, "pretrain", f"quality-{horizon}")
    if step in _STEP_DIRS:
        return step_dir(out, *_STEP_DIRS[step])
    if step in ARRANGEMENTS:
        if part == "eval":
            part += eval_suffix(pointer, horizon)  # beside the learned pointer's at the suite's
        return step_dir(out, step, seed, interface, part)
    raise ValueError(step)


def arrangement_folder(out, arrangement: str, horizon: int | None = None) -> Path:
    """Where an arrangement's episodes.csv, tables and report go: OUT/<arrangement>, or, for
    evaluations over another horizon than the suite's, OUT/<arrangement>/eval-<horizon>
    (their CSV beside the suite's, never mixed into it)."""
    folder = step_dir(out, arrangement)
    return folder / f"eval-{horizon}" if horizon else folder


# ---------------------------------------------------------------------------------------
# what determines an artifact

# A dependency spec maps a config section to the fields that change the artifact
# (None = the whole section). Fields that do not change results (n_envs, log cadence of
# progress lines) are left out on purpose so that changing them reuses the cache.
Spec = Mapping[str, Sequence[str] | None]


def select(cfg: StudyConfig, spec: Spec) -> dict:
    """The part of the resolved config named by `spec`, as a JSON-ready dict. A spec's
    "recipe" names a training phase: its recipe record joins the train section
    (`recipes.key_fields`: the fields of before the records by their old names, the others
    once they differ from the phase's defaults)."""
    d = to_dict(cfg)
    out = {}
    for section, fields in spec.items():
        if section == "recipe":
            continue
        if section not in d:
            raise ConfigError(f"dependency spec names unknown config section {section!r}")
        value = d[section]
        if fields is None or not isinstance(value, dict):
            out[section] = value
        else:
            missing = [f for f in fields if f not in value]
            if missing:
                raise ConfigError(f"dependency spec names unknown field(s) {section}.{missing}")
            out[section] = {f: value[f] for f in fields}
    if "recipe" in spec:
        phase = spec["recipe"]
        out.setdefault("train", {}).update(recipes.key_fields(phase, cfg.train.recipe(phase)))
    return out


def hash_key(key: Mapping) -> str:
    """Stable 12-hex fingerprint of a JSON-ready mapping (same recipe as config_hash)."""
    blob = json.dumps(key, sort_keys=True).encode()
    return hashlib.sha256(blob).hexdigest()[:12]


def artifact_key(cfg: StudyConfig, spec: Spec, upstream: Mapping[str, str] | None = None,
                 **extra) -> dict:
    """What an artifact depends on: selected config fields, upstream hashes, extras
    (e.g. seed, interface)."""
    key = {"config": select(cfg, spec)}
    if upstream:
        key["upstream"] = dict(sorted(upstream.items()))
    if extra:
        key["extra"] = {k: extra[k] for k in sorted(extra)}
    return key


# Fields of the config that change each of the study's artifacts. Anything not listed
# (rollout.n_envs, the seed list itself, ...) can change without invalidating the cache;
# results must not depend on it. Upstream artifacts enter through their own hashes. A
# training step's recipe record enters whole (`select`'s "recipe").
_SHARED_SPECS = {
    "demos": {"sim": None, "camera": None, "data": None},
    "corpus": {"sim": None, "camera": None, "data": None},
    "pretrain": {"model": None, "recipe": "pretrain", "train": ["log_every", "pretrain_seed"]},
    "progress": {"model": None, "recipe": "progress", "train": ["log_every", "progress_seed"]},
    "eval": {"sim": None, "camera": None, "model": None,
             # eval_group enters as the group's members (step_key), as train.group does
             "rollout": [f.name for f in dataclasses.fields(config_mod.RolloutConfig)
                         if f.name not in ("n_envs", "eval_group", "source_check_episodes")]},
    # the cells' evaluation settings at the check's own episodes, always the learned pointer
    # (source_quality.check_config); its programs enter as a group does (step_key)
    "source_quality": {"sim": None, "camera": None, "model": None, "interfaces": None,
                       "rollout": [f.name for f in dataclasses.fields(config_mod.RolloutConfig)
                                   if f.name not in ("n_envs", "eval_group", "pointer",
                                                     "episodes_per_task")]},
}


class _Specs(Mapping):
    """The shared steps' specs, then each arrangement's (`arrangements.ARRANGEMENTS`, read
    live: a record registered after import has its spec): the model, the fine-tune recipe
    and the record's budget fields."""

    def __getitem__(self, step):
        if step in _SHARED_SPECS:
            return _SHARED_SPECS[step]
        return {"model": None, "recipe": "finetune",
                "train": ["log_every", *ARRANGEMENTS[step].budget]}

    def __iter__(self):
        return iter((*_SHARED_SPECS, *ARRANGEMENTS))

    def __len__(self):
        return len(_SHARED_SPECS) + len(ARRANGEMENTS)


SPECS = _Specs()


def formats() -> dict:
    """Format versions of the artifacts whose content changes with the code, not the config
    (in their keys, so folders made by older code are rebuilt rather than reused)."""
    return {"demos": demos.FORMAT, "corpus": pretrain_corpus.FORMAT,
            "eval": rollout_csv.FORMAT, "checkpoint": checkpoint.FORMAT,
            "source_quality": source_quality.FORMAT}


def step_key(cfg: StudyConfig, step: str, *, arrangement: str | None = None,
             seed: int | None = None, interface: str | None = None,
             demos_source: str | None = None, annotations: str | None = None) -> dict:
    """The artifact key of one of the study's steps: `SPECS[step]`'s config fields, the
    upstream steps' hashes and extras. seed / interface name an arrangement cell (and, with
    `arrangement`, its evaluation, step "eval"). demos_source: the fingerprint of a dataset the
    demos were imported from (their DONE marker's `source`); annotations: the hash of a
    user's annotation file (`--annotations FILE`)."""
    def key(name, **cell):
        return step_key(cfg, name, demos_source=demos_source, annotations=annotations, **cell)

    fmt = formats()
    if step in ("demos", "corpus"):
        # The format names the code's version of the artifact, so a folder made by older
        # code (another keep rule, other prompts) is rebuilt, not silently reused.
        return artifact_key(cfg, SPECS[step], format=fmt[step])
    if step == "pretrain":
        return artifact_key(cfg, SPECS[step], {"corpus": hash_key(key("corpus"))},
                            format=fmt["checkpoint"])
    up = {"demos": hash_key(key("demos"))}
    if demos_source:  # demos imported from a dataset (demos --from-lerobot), not generated
        up["demos_source"] = hash_key({"source": demos_source})
    if annotations:
        up["annotations"] = annotations
    up["pretrain"] = hash_key(key("pretrain"))
    if step == "progress":
        return artifact_key(cfg, SPECS[step], up, format=fmt["checkpoint"])
    if step == "source_quality":
        # the source, the demos' norm stats and prompts (demos, their source, a user's
        # annotation: `up`), the progress model that drives the pointer; the programs as a
        # group's members (float rounding differs with the vmapped width)
        up["progress"] = hash_key(key("progress"))
        programs = source_quality.check_programs(cfg)
        more = {"programs": [list(m) for m in programs]} if any(len(m) > 1 for m in programs) \
            else {}
        return artifact_key(cfg, SPECS[step], up, format=fmt["source_quality"], **more)
    if step in ARRANGEMENTS:
        init = ARRANGEMENTS[step].init  # another arrangement's cell of the seed: its hash
        if init is not None:
            up["source"] = hash_key(key(init[0], seed=seed, interface=init[1]))
        more = {}
        members = groups.train_group(cfg, step, seed, interface)
        if len(members) > 1:  # a vmapped program: its members are part of what made it
            more["group"] = [list(m) for m in members]
        # the checkpoint format: folders written by older code are rebuilt, not reused
        return artifact_key(cfg, SPECS[step], up, seed=seed, interface=interface,
                            format=fmt["checkpoint"], **more)
    if step == "eval":
        up = {"ckpt": hash_key(key(arrangement, seed=seed, interface=interface)),
              "progress": hash_key(key("progress"))}
        more = {}
        members = groups.eval_group(cfg, arrangement, seed, interface)
        if len(members) > 1:  # one vmapped program: records differ in float rounding
            more["group"] = [list(m) for m in members]
        return artifact_key(cfg, SPECS["eval"], up, arrangement=arrangement, seed=seed,
                            interface=interface, format=fmt["eval"], **more)
    raise ValueError(step)


# ---------------------------------------------------------------------------------------
# markers


def write_config(folder, cfg: StudyConfig) -> Path:
    return atomic_write_json(Path(folder) / CONFIG, to_dict(cfg))


def write_step_config(folder, cfg: StudyConfig) -> None:
    """A step folder's config.json; a checkpoint's own config.json (the same resolved config
    plus its `interface` and `checkpoint` sections, `model.checkpoint`) is kept."""
    try:
        if "checkpoint" in json.loads((Path(folder) / CONFIG).read_text()):
            return
    except (FileNotFoundError, json.JSONDecodeError, TypeError):
        pass
    write_config(folder, cfg)


def finish_step(folder, cfg: StudyConfig, key: Mapping, step: str) -> Path:
    """The last writes of a step folder: its config.json, then its DONE marker."""
    write_step_config(folder, cfg)
    return mark_done(folder, key, step=step, hash_of_config=config_mod.config_hash(cfg))


@contextlib.contextmanager
def publish_step(folder, cfg: StudyConfig, key: Mapping, step: str) -> Iterator[Path]:
    """Build a step folder in a temp folder (yielded), finish it (`finish_step`) and publish
    it whole under `folder`; nothing is published if the body raises."""
    with building(folder) as tmp:
        yield tmp
        finish_step(tmp, cfg, key, step)


def mark_done(folder, key: Mapping, step: str, **info) -> Path:
    """Write DONE.json last: the artifact in `folder` is complete and made by `key`.

    It also records the size and sha256 of every file in the folder (`files`), checked
    whenever the step is reused, and a sha256 of the marker itself (`marker_sha256`): a
    file truncated, altered or deleted after publication makes the step incomplete (rebuilt),
    never silently reused."""
    marker = {"format": MARKER_FORMAT, "step": step, "hash": hash_key(key), "key": key,
              "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"), **info,
              "files": content_manifest(folder)}
    marker["marker_sha256"] = _marker_digest(marker)
    return atomic_write_json(Path(folder) / DONE, marker)


def _marker_digest(marker: Mapping) -> str:
    body = {k: v for k, v in marker.items() if k != "marker_sha256"}
    return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()


_DIGESTS: dict = {}  # (path, size, mtime_ns) -> sha256: each file is hashed once a process


def file_digest(path: Path) -> str:
    st = path.stat()
    memo = (str(path), st.st_size, st.st_mtime_ns)
    if memo not in _DIGESTS:
        with open(path, "rb") as f:
            _DIGESTS[memo] = hashlib.file_digest(f, "sha256").hexdigest()
    return _DIGESTS[memo]


def content_manifest(folder) -> dict:
    """{relative path: [size, sha256]} of every file under `folder` but its DONE marker and
    its videos (views of the results that a later `--video` run adds to or rewrites)."""
    folder = Path(folder)
    out = {}
    for root, dirs, files in os.walk(folder):
        dirs[:] = sorted(d for d in dirs if d != "videos")
        for name in sorted(files):
            p = Path(root) / name
            rel = p.relative_to(folder).as_posix()
            if rel != DONE and p.is_file():
                out[rel] = [p.stat().st_size, file_digest(p)]
    return out


def damaged_files(folder, marker: Mapping | None = None) -> list[tuple[Path, str]]:
    """(path, what) for each file the marker recorded that is now missing, of another size
    or another content (files added since, e.g. videos, are not checked). [] for a marker
    written before the manifest existed."""
    folder = Path(folder)
    marker = read_marker(folder) if marker is None else marker
    out = []
    for rel, rec in sorted(((marker or {}).get("files") or {}).items()):
        p = folder / rel
        try:
            size, digest = rec
            if not p.is_file():
                out.append((p, "missing"))
            elif p.stat().st_size != size:
                out.append((p, f"{p.stat().st_size} bytes, {size} when published"))
            elif file_digest(p) != digest:
                out.append((p, "content changed since it was published (sha256)"))
        except (TypeError, ValueError, OSError) as e:
            out.append((p, f"unreadable ({e})"))
    return out


_WARNED: set = set()


def _warn_damaged(folder: Path, damaged: list) -> None:
    if str(folder) not in _WARNED:  # once a process, however often the step is asked about
        _WARNED.add(str(folder))
        (path, what), more = damaged[0], len(damaged) - 1
        print(f"warning: {path}: {what}{f' (and {more} more)' if more else ''}; rebuilding "
              f"{folder}", file=sys.stderr, flush=True)


def read_marker(folder) -> dict | None:
    """The DONE.json of `folder`, or None if it is missing, unreadable or altered
    (= incomplete)."""
    p = Path(folder) / DONE
    try:
        marker = json.loads(p.read_text())
    except (FileNotFoundError, NotADirectoryError, json.JSONDecodeError, UnicodeDecodeError):
        return None
    if not isinstance(marker, dict) or "hash" not in marker:
        return None
    if "marker_sha256" in marker and marker["marker_sha256"] != _marker_digest(marker):
        return None  # (markers written before the digest existed have none)
    return marker


def is_complete(folder, expected_hash: str) -> bool:
    """True when `folder` has a DONE marker carrying `expected_hash` and its files are whole."""
    marker = read_marker(folder)
    return (marker is not None and marker.get("hash") == expected_hash
            and not damaged_files(folder, marker))


def _flatten(d, prefix=""):
    flat = {}
    if isinstance(d, dict):
        for k, v in d.items():
            flat.update(_flatten(v, f"{prefix}{k}."))
    else:
        flat[prefix[:-1]] = d
    return flat


def key_differences(saved: Mapping, current: Mapping) -> list[str]:
    """Human-readable `field: saved -> current` lines for two artifact keys."""
    a, b = _flatten(dict(saved)), _flatten(dict(current))
    lines = []
    for name in sorted(set(a) | set(b)):
        if a.get(name, "<absent>") != b.get(name, "<absent>"):
            label = name.removeprefix("config.").removeprefix("extra.")
            lines.append(f"{label}: {a.get(name, '<absent>')!r} -> {b.get(name, '<absent>')!r}")
    return lines


def check_complete(folder, key: Mapping, *, force: bool = False) -> bool:
    """True if `folder` holds a complete artifact made by `key` (reuse it).

    False if it is missing or incomplete (make it). A complete artifact made by another
    config raises ConfigError naming the file and the differing fields — unless `force`,
    in which case it is treated as missing and rebuilt.
    """
    folder = Path(folder)
    marker = read_marker(folder)
    if marker is None:
        return False
    expected = hash_key(key)
    if marker.get("hash") == expected:
        damaged = damaged_files(folder, marker)
        if damaged:
            _warn_damaged(folder, damaged)
            return False
        return True
    if force:
        return False
    saved_key = marker.get("key")
    if isinstance(saved_key, dict):
        diffs = key_differences(saved_key, key)
    else:
        diffs = []
    if not diffs:  # an old marker without its key: fall back to the saved config.json
        try:
            saved_cfg = json.loads((folder / CONFIG).read_text())
            diffs = key_differences({"config": {s: saved_cfg.get(s) for s in key["config"]}},
                                    {"config": key["config"]})
        except (FileNotFoundError, json.JSONDecodeError, KeyError):
            diffs = []
    upstream = [d for d in diffs if d.startswith("upstream.")]
    own = [d for d in diffs if not d.startswith("upstream.")]
    detail = "; ".join(own) if own else "no field of its own differs"
    if upstream:
        names = ", ".join(d.split(":")[0].removeprefix("upstream.") for d in upstream)
        detail += f" (and it was built from a different {names})"
    raise ConfigError(
        f"{folder / DONE} was made by another config (hash {marker.get('hash')}, now "
        f"{expected}): {detail}. Saved config: {folder / CONFIG}. Use another --out, or pass "
        f"--force to rebuild it."
    )
