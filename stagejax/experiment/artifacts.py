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

import contextlib
import hashlib
import json
import os
import re
import shutil
import tempfile
import time
from pathlib import Path
from typing import Iterator, Mapping, Sequence

from stagejax.config import StudyConfig, to_dict
from stagejax.errors import ConfigError

DONE = "DONE.json"
CONFIG = "config.json"
MARKER_FORMAT = "stagejax-done/1"


# ---------------------------------------------------------------------------------------
# atomic files


def atomic_write_bytes(path, data: bytes) -> Path:
    """Write `data` to `path` via a temp file in the same folder and `os.replace`."""
    with atomic_writer(path, "wb") as f:
        f.write(data)
    return Path(path)


def atomic_write_text(path, text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path, obj) -> Path:
    return atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True) + "\n")


@contextlib.contextmanager
def atomic_writer(path, mode: str = "w") -> Iterator:
    """`with atomic_writer(p) as f: ...` — `p` appears only if the block finishes."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, mode) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


@contextlib.contextmanager
def building(final_dir) -> Iterator[Path]:
    """Yield an empty temp folder beside `final_dir`; publish it under that name on success.

    An existing (incomplete or stale) `final_dir` is swapped out and deleted only after the new
    one is in place. On an exception the temp folder is removed and `final_dir` is untouched.
    """
    final_dir = Path(final_dir)
    final_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{final_dir.name}.building.{os.getpid()}.",
                                dir=final_dir.parent))
    try:
        yield tmp
        publish_dir(tmp, final_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def publish_dir(tmp_dir, final_dir) -> Path:
    """Move a finished folder to its final name (replacing what was there) atomically."""
    tmp_dir, final_dir = Path(tmp_dir), Path(final_dir)
    old = None
    if final_dir.exists():
        old = final_dir.parent / f".{final_dir.name}.old.{os.getpid()}.{time.time_ns()}"
        os.replace(final_dir, old)
    os.replace(tmp_dir, final_dir)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
    return final_dir


_PID = re.compile(r"\.(?:building|old)\.(\d+)\.")


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def clean_stale_temps(folder) -> None:
    """Remove temp folders left by killed runs (names start with '.' and hold '.building.' or
    '.old.'). Those of a process still running (another piece working in the same --out)
    are left alone."""
    folder = Path(folder)
    if not folder.is_dir():
        return
    for p in folder.iterdir():
        n = p.name
        m = _PID.search(n)
        if n.startswith(".") and m and not _alive(int(m.group(1))):
            if p.is_dir():
                shutil.rmtree(p, ignore_errors=True)
            else:
                with contextlib.suppress(FileNotFoundError):
                    p.unlink()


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
