"""Where a result came from: config hash, library versions, device, XLA flags, git commit."""

from __future__ import annotations

import os
import platform
import subprocess
import sys
import time
from pathlib import Path


def _version(module: str) -> str | None:
    try:
        from importlib.metadata import version

        return version(module)
    except Exception:  # not installed
        return None


def git_commit(repo: Path | None = None) -> str | None:
    """The checkout's HEAD commit (with '+dirty' when tracked files changed), if any."""
    repo = Path(repo or Path(__file__).resolve().parents[2])
    try:
        head = subprocess.run(["git", "-C", str(repo), "rev-parse", "HEAD"], capture_output=True,
                              text=True, timeout=5)
        if head.returncode != 0:
            return None
        dirty = subprocess.run(["git", "-C", str(repo), "status", "--porcelain",
                                "--untracked-files=no"], capture_output=True, text=True,
                               timeout=5).stdout.strip()
        return head.stdout.strip() + ("+dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return None


def device_info() -> dict:
    import jax

    devices = jax.devices()
    return {
        "platform": devices[0].platform,
        "device_kind": devices[0].device_kind,
        "device_count": len(devices),
        "devices": [str(d) for d in devices],
    }


def provenance(config_hash: str | None = None, **extra) -> dict:
    """A JSON-ready record of the software and hardware that produced a result."""
    import jax

    return {
        "config_hash": config_hash,
        "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "jax": jax.__version__,
        "jaxlib": _version("jaxlib"),
        "mujoco": _version("mujoco"),
        "mujoco_mjx": _version("mujoco-mjx"),
        "numpy": _version("numpy"),
        "stagejax": _version("stagejax"),
        "git_commit": git_commit(),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "jax_platforms": os.environ.get("JAX_PLATFORMS", ""),
        "jax_compilation_cache_dir": jax.config.jax_compilation_cache_dir,
        **device_info(),
        **extra,
    }
