"""A long training run's snapshot: its state on disk every `Snapshot.every_s` seconds, so
that a killed run resumes mid-way (`model.train`). The file: an 8-byte header length, a JSON
header (tag, steps done, the log so far, the leaves' shapes and dtypes, their sha256), then the
leaves' bytes in C order."""

from __future__ import annotations

import hashlib
import json
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from stagejax._host import atomic_writer


class Snapshot(NamedTuple):
    """Where a long training run keeps its state so that a killed run resumes mid-way.

    path: a file; tag: what the state belongs to (e.g. the artifact's hash): a file with
    another tag, step count or tree is ignored, never loaded. Saved every `every_s` seconds
    of wall time; the RNG is `fold_in(key, step)`, so a resumed run equals an unbroken one.
    """

    path: str
    tag: str
    every_s: float = 60.0


def save_snapshot(snap: Snapshot, state, done: int, steps: int, log: dict) -> None:
    leaves = [np.asarray(x) for x in jax.tree_util.tree_leaves(state)]
    blobs = [x.tobytes() for x in leaves]  # C order, 0-d arrays included
    digest = hashlib.sha256()
    for b in blobs:
        digest.update(b)
    # The digest of the tensors: a snapshot altered on disk is ignored, never trained on.
    meta = {"tag": snap.tag, "done": done, "steps": steps, "log": log,
            "leaves": [[list(x.shape), str(x.dtype)] for x in leaves],
            "sha256": digest.hexdigest()}
    with atomic_writer(snap.path, "wb") as f:
        blob = json.dumps(meta).encode()
        f.write(len(blob).to_bytes(8, "little") + blob)
        for b in blobs:
            f.write(b)


def load_snapshot(snap: Snapshot, state, steps: int, out):
    """(state, done, log) from `snap.path` when it belongs to this run, else None."""
    try:
        with open(snap.path, "rb") as f:
            n = int.from_bytes(f.read(8), "little")
            meta = json.loads(f.read(n))
            raw = f.read()
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as e:
        print(f"[train] ignoring unreadable snapshot {snap.path}: {e}", file=out, flush=True)
        return None
    if not isinstance(meta, dict):
        print(f"[train] ignoring unreadable snapshot {snap.path}", file=out, flush=True)
        return None
    if "sha256" in meta and hashlib.sha256(raw).hexdigest() != meta["sha256"]:
        print(f"[train] ignoring snapshot {snap.path}: its tensors changed since it was written "
              "(sha256); training from the start", file=out, flush=True)
        return None
    leaves, tree = jax.tree_util.tree_flatten(state)
    want = [[list(np.shape(x)), str(jnp.asarray(x).dtype)] for x in leaves]
    if meta.get("tag") != snap.tag or meta.get("steps") != steps or meta.get("leaves") != want:
        print(f"[train] ignoring snapshot {snap.path}: made by another run", file=out, flush=True)
        return None
    new, off = [], 0
    for old, (shape, dtype) in zip(leaves, want):
        dt = jnp.dtype(dtype)
        size = int(np.prod(shape, dtype=np.int64)) * dt.itemsize
        arr = np.frombuffer(raw, dt, count=size // dt.itemsize, offset=off).reshape(shape)
        off += size
        new.append(jax.device_put(arr, old.sharding) if isinstance(old, jax.Array) else arr)
    if off != len(raw):
        print(f"[train] ignoring snapshot {snap.path}: truncated", file=out, flush=True)
        return None
    print(f"[train] resuming from {snap.path} at step {meta['done']}/{steps}", file=out, flush=True)
    return jax.tree_util.tree_unflatten(tree, new), int(meta["done"]), meta["log"]
