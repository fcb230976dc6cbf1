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

What a key is made of (`select`: config fields; `artifact_key`: those, upstream hashes and
extras; `formats`: the code's format versions) is here; which step's key reads what, and
where each step's folder is, is its record's (`experiment.steps`).
"""

from __future__ import annotations

import contextlib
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
from stagejax.experiment import source_quality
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


def eval_horizon(cfg: StudyConfig) -> int | None:
    """The evaluation horizon when it is not the task suite's own (`rollout.max_steps` other
    than `sim.max_episode_steps`, e.g. NVIDIA's 720 for LIBERO-10's 520), else None. Such
    evaluations go beside the suite's, in folders named with it (the eval step's record in
    `experiment.steps`, `arrangement_folder`)."""
    steps = cfg.rollout.max_steps
    return None if steps == cfg.sim.max_episode_steps else int(steps)


def eval_suffix(pointer: str = "learned", horizon: int | None = None) -> str:
    """What an eval folder's name adds for another pointer or horizon: "-oracle", "-720"."""
    return (f"-{pointer}" if pointer != "learned" else "") + (f"-{horizon}" if horizon else "")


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


def formats() -> dict:
    """Format versions of the artifacts whose content changes with the code, not the config
    (in their keys, so folders made by older code are rebuilt rather than reused)."""
    return {"demos": demos.FORMAT, "corpus": pretrain_corpus.FORMAT,
            "eval": rollout_csv.FORMAT, "checkpoint": checkpoint.FORMAT,
            "source_quality": source_quality.FORMAT}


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
