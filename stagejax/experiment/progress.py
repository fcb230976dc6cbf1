"""Progress lines for long commands (step, ETA, running success counts) and step timing.

`Timer` measures a step's wall time, the XLA compile time spent inside it (through JAX's
monitoring events) and the device's peak memory where the backend reports it.
"""

from __future__ import annotations

import sys
import threading
import time
from dataclasses import dataclass, field

from stagejax._host import fmt_seconds

_COMPILE_EVENT_PREFIX = "/jax/core/compile/"  # trace + lowering + backend compile
_lock = threading.Lock()
_compile_seconds = [0.0]
_listener_installed = [False]


def _on_duration(event: str, duration: float, **_kw) -> None:
    if event.startswith(_COMPILE_EVENT_PREFIX):
        with _lock:
            _compile_seconds[0] += float(duration)


def install_compile_listener() -> None:
    """Start summing JAX's compile-duration events (idempotent)."""
    if _listener_installed[0]:
        return
    import jax.monitoring

    jax.monitoring.register_event_duration_secs_listener(_on_duration)
    _listener_installed[0] = True


def compile_seconds() -> float:
    with _lock:
        return _compile_seconds[0]


def peak_device_bytes() -> int | None:
    """The largest `peak_bytes_in_use` over local devices, or None if not reported (CPU)."""
    import jax

    peaks = []
    for d in jax.local_devices():
        try:
            stats = d.memory_stats()
        except Exception:  # backend without memory stats
            stats = None
        if stats and "peak_bytes_in_use" in stats:
            peaks.append(int(stats["peak_bytes_in_use"]))
    return max(peaks) if peaks else None


@dataclass
class Timer:
    """`with Timer() as t: ...` then `t.record()` -> wall_s, compile_s, peak_device_bytes."""

    wall_s: float = 0.0
    compile_s: float = 0.0
    _t0: float = 0.0
    _c0: float = 0.0

    def __enter__(self):
        install_compile_listener()
        self._t0, self._c0 = time.perf_counter(), compile_seconds()
        return self

    def __exit__(self, *exc):
        self.wall_s = time.perf_counter() - self._t0
        self.compile_s = compile_seconds() - self._c0
        return False

    def record(self) -> dict:
        return {"wall_s": round(self.wall_s, 3), "compile_s": round(self.compile_s, 3),
                "peak_device_bytes": peak_device_bytes()}


@dataclass
class Progress:
    """Counts units of work (fine-tunes, evaluations) and prints one line per event.

    The ETA extrapolates from the units actually computed in this process (reused cached
    units cost nothing and do not count toward the rate).
    """

    command: str
    total: int
    stream: object = None
    done: int = 0
    computed: int = 0
    computed_seconds: float = 0.0
    successes: dict = field(default_factory=dict)  # label -> (k, n)
    _t0: float = field(default_factory=time.perf_counter)

    def eta(self) -> float | None:
        remaining = self.total - self.done
        if remaining <= 0:
            return 0.0
        if self.computed == 0:
            return None
        return self.computed_seconds / self.computed * remaining

    def finish_unit(self, seconds: float | None) -> None:
        """One unit done; `seconds` is its cost, or None when it was reused from the cache."""
        self.done += 1
        if seconds is not None:
            self.computed += 1
            self.computed_seconds += seconds

    def add_success(self, label: str, k: int, n: int) -> None:
        k0, n0 = self.successes.get(label, (0, 0))
        self.successes[label] = (k0 + int(k), n0 + int(n))

    def line(self, message: str) -> str:
        counts = ", ".join(f"{lab} {k}/{n}" for lab, (k, n) in self.successes.items())
        text = (f"[{self.command} {self.done}/{self.total} | "
                f"{fmt_seconds(time.perf_counter() - self._t0)} elapsed, "
                f"ETA {fmt_seconds(self.eta())}] {message}")
        if counts:
            text += f" | success so far: {counts}"
        print(text, file=self.stream or sys.stdout, flush=True)
        return text
