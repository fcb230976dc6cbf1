"""Host utilities every layer shares, each defined once: atomic file and folder writes,
duration text, library versions and provenance, the `--devices` check, LIBERO's init-state
count, the JSON reader of the input files (`read_json`).

Standard library only (JAX is imported inside the functions that ask it about devices), so
`config`, the CLI, the report and the CSV reader can import it; it sits below `sim`, and
everything from `sim` to `experiment` imports it rather than keeping its own copy.
The study's task count is not here: it is `task_registry.NUM_TASKS`, the records' count.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.metadata
import json
import os
import platform
import re
import shutil
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Iterator

import stagejax
from stagejax.errors import ConfigError

NUM_INIT_STATES = 50  # LIBERO's fixed evaluation init states per task


# ---------------------------------------------------------------------------------------
# atomic files and folders: written under a temp name beside the target, then `os.replace`,
# so a crash leaves the old file (or nothing), never half of one under the final name.


def umask_mode(directory: bool) -> int:
    """The mode `open()` / `mkdir()` would give under the current umask (mkstemp and mkdtemp
    make owner-only temps; a published result should be readable as any other file is)."""
    umask = os.umask(0)
    os.umask(umask)
    return (0o777 if directory else 0o666) & ~umask


@contextlib.contextmanager
def atomic_path(path, suffix: str = ".tmp") -> Iterator[Path]:
    """`with atomic_path(p, ".mp4") as tmp:` write `tmp` by name (for writers that open their
    own file: video encoders, savefig); it becomes `p` only if the block finishes."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, umask_mode(directory=False))
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


@contextlib.contextmanager
def atomic_writer(path, mode: str = "w") -> Iterator:
    """`with atomic_writer(p) as f: ...` — `p` appears (flushed to disk) only if the block
    finishes."""
    with atomic_path(path) as tmp:
        with open(tmp, mode) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())


def atomic_write_bytes(path, data: bytes) -> Path:
    """Write `data` to `path` via a temp file in the same folder and `os.replace`."""
    with atomic_writer(path, "wb") as f:
        f.write(data)
    return Path(path)


def atomic_write_text(path, text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path, obj) -> Path:
    """JSON with sorted keys, indent 2 and a final newline (markers, summaries, timings)."""
    return atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True) + "\n")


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
        os.chmod(tmp, umask_mode(directory=True))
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


def pid_alive(pid: int) -> bool:
    """Whether process `pid` is running (this one is; a zombie, ended but not yet reaped by
    its parent, is not)."""
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:  # Linux: the state letter after the command name
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[-1].split()[0] != "Z"
    except (OSError, IndexError):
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
        if n.startswith(".") and m and not pid_alive(int(m.group(1))):
            if p.is_dir():
                shutil.rmtree(p, ignore_errors=True)
            else:
                with contextlib.suppress(FileNotFoundError):
                    p.unlink()


# ---------------------------------------------------------------------------------------
# reading: one JSON reader for every input file (checkpoints, demos, LeRobot meta, bundles)


_REQUIRED = object()


def read_json(path, error_cls: type[Exception], what: str = "", *, default=_REQUIRED,
              kind: type | None = None):
    """The JSON value in `path`; every failure is `error_cls` naming the file:
    missing -> "<path>: missing (<what>)" unless `default` is given (then returned); not
    UTF-8 or not JSON -> "<path>: not valid JSON (...)"; a folder or an unreadable file ->
    "<path>: cannot be read (...)"; `kind` (dict, list) given and the value another type ->
    "<path>: expected a JSON object, got list". The caller names the fields."""
    path = Path(path)
    try:
        value = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        if default is not _REQUIRED:
            return default
        raise error_cls(f"{path}: missing" + (f" ({what})" if what else "")) from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise error_cls(f"{path}: not valid JSON ({e})") from None
    except OSError as e:  # a folder, an unreadable file
        raise error_cls(f"{path}: cannot be read ({e.strerror or e})") from None
    if kind is not None and not isinstance(value, kind):
        expected = {dict: "a JSON object", list: "a JSON array"}.get(kind, kind.__name__)
        raise error_cls(f"{path}: expected {expected}, got {type(value).__name__}")
    return value


# ---------------------------------------------------------------------------------------
# durations


class FolderBusy(ConfigError):
    """Another live process holds the run folder's lock."""


LOCK_FILE = ".lock"


@contextlib.contextmanager
def folder_lock(folder, command: str, wait: bool = False, log=print) -> Iterator[Path]:
    """Hold `folder/.lock` for the block: one run per run folder.

    An advisory `flock` on the file, not the file's existence, is the lock: the kernel takes
    it atomically and drops it when the holder's process is gone (killed, crashed, machine
    rebooted), so a lock left by a dead run is stale by construction and nothing has to
    judge pids. The file keeps the holder's pid, host, command and start time for the error
    a second run prints. It is never deleted: unlinking a locked file would let a third run
    lock a new inode while a second still waits on the old one. `wait`: block until free."""
    import fcntl  # noqa: PLC0415  (POSIX only; imported where the lock is taken)

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / LOCK_FILE
    f = open(path, "a+", encoding="utf-8")
    try:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            holder = f.read().strip() or "{}"
            try:
                who = json.loads(holder)
            except json.JSONDecodeError:
                who = {}
            desc = (f"pid {who.get('pid', '?')} on {who.get('host', '?')}, "
                    f"'{who.get('command', '?')}' since {who.get('since', '?')}")
            if not wait:
                raise FolderBusy(f"{path}: the run folder is in use by {desc}; wait for it to "
                                 "finish (or pass --wait), or use another --out") from None
            log(f"waiting for {path}: in use by {desc}")
            fcntl.flock(f, fcntl.LOCK_EX)
        f.seek(0)
        f.truncate()
        f.write(json.dumps({"pid": os.getpid(), "host": platform.node(), "command": command,
                            "since": time.strftime("%Y-%m-%d %H:%M:%S %z")}) + "\n")
        f.flush()
        yield path
    finally:
        f.close()  # closing the descriptor releases the flock


def fmt_seconds(s: float | None) -> str:
    """'42s', '3m07s', '2h05m' ('?' for None): progress lines, ETAs, step timings."""
    if s is None:
        return "?"
    s = int(round(max(0.0, float(s))))
    if s >= 3600:
        return f"{s // 3600}h{s % 3600 // 60:02d}m"
    if s >= 60:
        return f"{s // 60}m{s % 60:02d}s"
    return f"{s}s"


# ---------------------------------------------------------------------------------------
# versions and provenance


def _dist_version(dist: str) -> str | None:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:  # not installed
        return None


def library_versions() -> dict:
    """Python and the libraries a result depends on (None when one is not installed), read
    from the installed distributions, so nothing heavy is imported."""
    out = {"python": platform.python_version()}
    for dist in ("jax", "jaxlib", "mujoco", "mujoco-mjx", "numpy"):
        out[dist.replace("-", "_")] = _dist_version(dist)
    out["stagejax"] = stagejax.__version__
    return out


def git_commit(repo: Path | None = None) -> str | None:
    """The checkout's HEAD commit (with '+dirty' when tracked files changed), if any."""
    repo = Path(repo or Path(__file__).resolve().parents[1])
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
    import jax  # noqa: PLC0415

    devices = jax.devices()
    return {
        "platform": devices[0].platform,
        "device_kind": devices[0].device_kind,
        "device_count": len(devices),
        "devices": [str(d) for d in devices],
    }


# The CPU features XLA's CPU code generator picks instructions by: two hosts that differ in
# any of them (or in the core count, which sets how XLA splits work across threads) can round
# differently, and over hundreds of closed-loop steps a last-bit difference can flip an episode.
XLA_CPU_FEATURES = ("sse4_2", "avx", "avx2", "fma", "f16c", "avx512f", "avx512dq", "avx512bw",
                    "avx512vl", "avx512_bf16", "avx512_fp16", "avx_vnni", "avx512_vnni",
                    "amx_tile", "amx_bf16", "amx_int8", "asimd", "sve")


def cpu_info(cpuinfo: str | None = None) -> dict:
    """The host CPU as a rerun must match it: model, the XLA-relevant feature flags it has,
    a digest of its whole flag list, and the cores this process may use."""
    if cpuinfo is None:
        try:
            cpuinfo = Path("/proc/cpuinfo").read_text()
        except OSError:  # not Linux: the platform module's answer is all there is
            cpuinfo = ""
    fields: dict[str, str] = {}
    for line in cpuinfo.splitlines():
        key, sep, value = line.partition(":")
        if sep and key.strip() not in fields:
            fields[key.strip()] = value.strip()
    flags = sorted(set((fields.get("flags") or fields.get("Features") or "").split()))
    try:
        usable = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        usable = os.cpu_count()
    return {
        "cpu_model": fields.get("model name") or platform.processor() or platform.machine(),
        "cpu_family_model": "/".join(fields[k] for k in ("cpu family", "model", "stepping")
                                     if k in fields) or None,
        "cpu_features_xla": [f for f in XLA_CPU_FEATURES if f in flags],
        "cpu_flags_sha256": hashlib.sha256(" ".join(flags).encode()).hexdigest()[:16],
        "cpu_count": os.cpu_count(),
        "cpu_count_usable": usable,
    }


def jax_settings() -> dict:
    """The JAX settings that change compiled numerics (precision, x64, the PRNG kind) and the
    backend's own version (the CUDA/driver pair on a GPU)."""
    import jax  # noqa: PLC0415  # keeps this module JAX-free until a result is recorded

    names = ("jax_default_matmul_precision", "jax_enable_x64", "jax_default_prng_impl",
             "jax_threefry_partitionable")
    out = {n: getattr(jax.config, n, None) for n in names}
    try:
        out["backend_version"] = jax.devices()[0].client.platform_version
    except Exception:  # noqa: BLE001  # an optional detail; some backends do not expose it
        out["backend_version"] = None
    return out


def provenance(config_hash: str | None = None, **extra) -> dict:
    """A JSON-ready record of the software and hardware that produced a result: what a rerun
    must match to give the same bytes (versions, CPU model and features, core count, XLA
    flags and JAX settings, the device)."""
    import jax  # noqa: PLC0415

    return {
        "config_hash": config_hash,
        "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        **library_versions(),
        "os": platform.platform(),  # ("platform" is the JAX backend, from device_info)
        "git_commit": git_commit(),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "jax_platforms": os.environ.get("JAX_PLATFORMS", ""),
        "jax_compilation_cache_dir": jax.config.jax_compilation_cache_dir,
        **cpu_info(),
        **jax_settings(),
        **device_info(),
        **extra,
    }


# ---------------------------------------------------------------------------------------
# devices


def select_devices(n: int | None = None) -> list:
    """The first `n` visible JAX devices (all of them for None); `--devices n` outside
    1..count raises ConfigError naming the count and the platform."""
    import jax  # noqa: PLC0415

    devices = jax.devices()
    if n is None:
        return list(devices)
    if not 1 <= n <= len(devices):
        raise ConfigError(f"--devices {n}: this machine has {len(devices)} visible "
                          f"{devices[0].platform} device(s); choose 1..{len(devices)}")
    return list(devices[:n])
