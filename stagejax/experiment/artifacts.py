"""Output folders, atomic writes and the DONE markers that make every step resumable.

Layout under `--out` (contracts.md): `demos/`, `pretrain/`, `progress/`,
`direct/{seed}/{interface}/{ckpt,eval}/`, `direct/episodes.csv`, `direct/table.md`, same for
`continuation/`. Each step folder holds `config.json` (the resolved config) and, written last,
`DONE.json` with the hash of the config fields that determine the artifact. A folder is reused
only when its marker exists and the hash matches; a folder whose marker names another hash was
made by another config, and `check_complete` says which fields differ (unless `force`).

Folders are built in a hidden temp sibling and published with `os.replace`, so a crash leaves
either the old folder or nothing — never half an artifact under the final name.
"""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path
from typing import Mapping, Sequence

# The atomic file / folder writers are defined once in stagejax._host (model and data use
# them too); re-exported here, where the runner and the benchmarks look for them.
from stagejax._host import (atomic_path, atomic_write_bytes, atomic_write_json,  # noqa: F401
                            atomic_write_text, atomic_writer, building, clean_stale_temps,
                            publish_dir)
from stagejax.config import StudyConfig, to_dict
from stagejax.errors import ConfigError

DONE = "DONE.json"
CONFIG = "config.json"
MARKER_FORMAT = "stagejax-done/1"


# ---------------------------------------------------------------------------------------
# layout


def step_dir(out, *parts) -> Path:
    """`OUT/part/part/...` as a Path; parts may be ints (seeds) or strings."""
    return Path(out).joinpath(*(str(p) for p in parts))


# ---------------------------------------------------------------------------------------
# what determines an artifact

# A dependency spec maps a config section to the fields that change the artifact
# (None = the whole section). Fields that do not change results (n_envs, log cadence of
# progress lines) are left out on purpose so that changing them reuses the cache.
Spec = Mapping[str, Sequence[str] | None]


def select(cfg: StudyConfig, spec: Spec) -> dict:
    """The part of the resolved config named by `spec`, as a JSON-ready dict."""
    d = to_dict(cfg)
    out = {}
    for section, fields in spec.items():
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


# ---------------------------------------------------------------------------------------
# markers


def write_config(folder, cfg: StudyConfig) -> Path:
    return atomic_write_json(Path(folder) / CONFIG, to_dict(cfg))


def mark_done(folder, key: Mapping, step: str, **info) -> Path:
    """Write DONE.json last: the artifact in `folder` is complete and made by `key`."""
    marker = {"format": MARKER_FORMAT, "step": step, "hash": hash_key(key), "key": key,
              "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"), **info}
    return atomic_write_json(Path(folder) / DONE, marker)


def read_marker(folder) -> dict | None:
    """The DONE.json of `folder`, or None if it is missing or unreadable (= incomplete)."""
    p = Path(folder) / DONE
    try:
        marker = json.loads(p.read_text())
    except (FileNotFoundError, NotADirectoryError, json.JSONDecodeError, UnicodeDecodeError):
        return None
    return marker if isinstance(marker, dict) and "hash" in marker else None


def is_complete(folder, expected_hash: str) -> bool:
    """True when `folder` has a DONE marker carrying `expected_hash`."""
    marker = read_marker(folder)
    return marker is not None and marker.get("hash") == expected_hash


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
