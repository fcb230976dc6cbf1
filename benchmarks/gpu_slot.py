"""Run the paper protocol on a shared GPU in pieces of at most 9 minutes, copying its results
out after every piece.

    python benchmarks/gpu_slot.py DEST                       # loop until done (one machine)
    python benchmarks/gpu_slot.py DEST --budget 1700         # a 30-minute slot: stop in time
    python benchmarks/gpu_slot.py DEST --once                # one piece per call (see below)
    python benchmarks/gpu_slot.py DEST --wheels WHEELS/ --set rollout.n_envs=250

Each piece is `python benchmarks/protocol.py --preset paper --out RUN_DIR --resume ...`
stopped by SIGTERM after `--piece` seconds (protocol.py keeps the piece's wall in
RUN_DIR/protocol_calls.json, and the runner resumes every step where it stopped), and the next
piece starts at once. After every piece the driver copies, each atomically (a temp name, then a
rename), `direct/episodes.csv`, `continuation/episodes.csv`, `run.json`, `timings.json`,
`protocol_calls.json` and the logs (`logs/*.log`, the pieces' own output `gpu_slot.log`) into
DEST, keeping the run folder's layout, and prints one status line: the steps done (their
DONE markers), the run's wall so far (the ledger's sum) and the pieces.

Done means: protocol.py exited 0 and wrote RUN_DIR/protocol_done.json for the same
arguments. `--once` runs one piece (none if the run is already done) and exits 0 when done,
75 (EX_TEMPFAIL: "call me again") when not; the loop exits 0 when done, 75 when `--budget` ran
out first. A failing protocol (any other exit status) stops the driver with that status, and
three pieces in a row that neither finished a step nor wrote a training snapshot (a step
whose compile and work outlast a piece: it would be redone forever) stop it with 4.

`--wheels DIR`: if `import mujoco, mujoco.mjx, optax, gymnasium` fails, install DIR/*.whl with
`pip install --no-index --no-deps --target SITE` (SITE: `--site`, default RUN_DIR + "-site")
and run the pieces with SITE on PYTHONPATH. The driver itself imports nothing but the
standard library, so it runs before they are installed. Unless STAGEJAX_JAX_CACHE is set, the
pieces share JAX's compilation cache in RUN_DIR + "-jaxcache".
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import shlex
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MAX_PIECE = 540  # 9 minutes: a 10-minute job limit keeps a minute for the stop and the copies
KILL_AFTER = 30  # SIGKILL this long after SIGTERM: a step inside one XLA call answers late
EXIT_NOT_DONE = 75  # EX_TEMPFAIL
DONE_MARKER = "protocol_done.json"  # written last by protocol.py when a call completes
LEDGER = "protocol_calls.json"
SLOT_LOG = "gpu_slot.log"
STATE = "gpu_slot.json"  # pieces in a row without progress, for --once calls
MAX_STALLED = 3  # then stop: the next piece would redo the same unfinished work
EXIT_STALLED = 4
COPIED = ("direct/episodes.csv", "continuation/episodes.csv", "matched/episodes.csv",
          "run.json", "timings.json", LEDGER, DONE_MARKER, SLOT_LOG)
IMPORT_CHECK = "import mujoco, mujoco.mjx, optax, gymnasium"
SHARED_STEPS = (("demos", "demos"), ("corpus", "pretrain/corpus"),
                ("pretrain", "pretrain/ckpt"), ("progress", "progress/ckpt"))


def log(msg: str) -> None:
    print(f"[gpu_slot] {msg}", flush=True)


def _fmt(seconds: float) -> str:
    s = int(round(seconds))
    return f"{s // 60}m{s % 60:02d}s"


# ----------------------------------------------------------------------------- packages


def ensure_packages(python: str, wheels: Path | None, site: Path, env: dict) -> dict:
    """The environment the pieces run in: as given if the packages import, else with `site`
    (already filled by an earlier call, or filled now from `wheels`) on PYTHONPATH."""

    def imports(e) -> bool:
        return subprocess.run([python, "-c", IMPORT_CHECK], env=e, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL).returncode == 0

    if imports(env):
        return env
    with_site = {**env, "PYTHONPATH": os.pathsep.join(
        p for p in (str(site), env.get("PYTHONPATH", "")) if p)}
    if site.is_dir() and imports(with_site):  # an earlier call on this machine installed them
        return with_site
    if wheels is None:
        raise SystemExit(f"[gpu_slot] error: `{IMPORT_CHECK}` fails and no --wheels DIR given")
    files = sorted(glob.glob(str(wheels / "*.whl")))
    if not files:
        raise SystemExit(f"[gpu_slot] error: no *.whl in {wheels}")
    log(f"installing {len(files)} wheels from {wheels} into {site}")
    t0 = time.perf_counter()
    subprocess.run([python, "-m", "pip", "install", "--quiet", "--no-index", "--no-deps",
                    "--target", str(site), *files], check=True)
    if not imports(with_site):
        raise SystemExit(f"[gpu_slot] error: `{IMPORT_CHECK}` still fails with {site}")
    log(f"installed in {time.perf_counter() - t0:.0f} s")
    return with_site


# ----------------------------------------------------------------------------- run state


def _done_markers(out: Path, pattern: str) -> int:
    return len(glob.glob(str(out / pattern / "DONE.json")))


def status(out: Path) -> str:
    """Which steps are complete (their DONE markers) and which CSVs are assembled."""
    parts = [name for name, d in SHARED_STEPS if (out / d / "DONE.json").is_file()]
    for arr in ("direct", "continuation", "matched"):
        if not (out / arr).is_dir():
            continue
        train, ev = _done_markers(out, f"{arr}/*/*/ckpt"), _done_markers(out, f"{arr}/*/*/eval")
        csv = " +csv" if (out / arr / "episodes.csv").is_file() else ""
        parts.append(f"{arr} train {train} eval {ev}{csv}")
    return ", ".join(parts) or "nothing yet"


def progress_mark(out: Path) -> tuple[int, float]:
    """(complete step folders and demo task files, newest training snapshot's mtime): what
    a piece that got somewhere changes (a training step keeps a snapshot about once a minute;
    a piece that only compiled, or ran an evaluation it could not finish, changes neither)."""
    done = len(glob.glob(str(out / "**" / "DONE.json"), recursive=True))
    done += len(glob.glob(str(out / "demos" / "task*.npz")))
    snaps = glob.glob(str(out / "**" / ".*.snapshot"), recursive=True)
    return done, max((os.path.getmtime(p) for p in snaps), default=0.0)


def ledger_wall(out: Path) -> tuple[float, int]:
    """(sum of every call's wall, number of calls) from protocol.py's ledger."""
    try:
        calls = json.loads((out / LEDGER).read_text())["calls"]
    except (OSError, ValueError, KeyError):
        return 0.0, 0
    return sum(c.get("total_wall_s", 0.0) for c in calls), len(calls)


def is_done(out: Path, protocol_args: list[str]) -> bool:
    try:
        marker = json.loads((out / DONE_MARKER).read_text())
    except (OSError, ValueError):
        return False
    return marker.get("argv") == protocol_args


def copy_out(out: Path, dest: Path) -> int:
    """Copy the results into `dest` (same relative paths), each via a temp name and a rename,
    so a reader (or a machine lost mid-copy) never sees half a file. Returns files copied."""
    n = 0
    names = list(COPIED) + sorted(str(p.relative_to(out)) for p in out.glob("logs/*.log"))
    for rel in names:
        src = out / rel
        if not src.is_file():
            continue
        target = dest / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", dir=target.parent)
        try:
            with os.fdopen(fd, "wb") as f, open(src, "rb") as s:
                while chunk := s.read(1 << 20):
                    f.write(chunk)
            os.chmod(tmp, 0o644)
            os.replace(tmp, target)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        n += 1
    return n


# ----------------------------------------------------------------------------- one piece


def run_piece(cmd: list[str], env: dict, piece: float, out: Path, dest: Path) -> tuple[int, float]:
    """Run `cmd` for at most `piece` seconds (then SIGTERM, then SIGKILL), its output on our
    stdout and appended to OUT/gpu_slot.log. Returns (exit status, seconds)."""
    started = time.strftime("%Y-%m-%d %H:%M:%S")
    chunks = []
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            start_new_session=True)
    os.set_blocking(proc.stdout.fileno(), False)
    deadline, killed_at = t0 + piece, None
    while True:
        finished = proc.poll() is not None
        chunk = proc.stdout.read()
        if chunk:
            sys.stdout.write(chunk.decode(errors="replace"))
            sys.stdout.flush()
            chunks.append(chunk)
        if finished:
            break
        now = time.perf_counter()
        if killed_at is None and now >= deadline:
            proc.send_signal(signal.SIGTERM)  # protocol.py records the piece, exits 124
            killed_at = now
        elif killed_at is not None and now >= killed_at + KILL_AFTER:
            proc.kill()
        time.sleep(0.1)
    rc = proc.returncode
    if killed_at is not None and rc != 0:
        rc = 124  # as `timeout` reports it, also when SIGKILL was needed
    wall = time.perf_counter() - t0
    # protocol.py refuses a non-empty --out without its ledger: before there is one (a piece
    # that failed at once) the output goes to DEST only.
    log_path = (out if (out / LEDGER).is_file() else dest) / SLOT_LOG
    with open(log_path, "ab") as f:
        f.write(f"# piece started {started}: {wall:.0f} s, exit {rc}\n".encode())
        f.write(b"".join(chunks))
    return rc, wall


# ----------------------------------------------------------------------------- main


def parse(argv):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False,
                                epilog="Other arguments (e.g. --set SECTION.FIELD=VALUE, "
                                       "--devices N) go to benchmarks/protocol.py.")
    p.add_argument("dest", type=Path, help="folder the results are copied to after every piece")
    p.add_argument("--out", type=Path, default=Path(tempfile.gettempdir()) / "stagejax-paper",
                   help="the run folder (default: %(default)s)")
    p.add_argument("--preset", default="paper")
    p.add_argument("--piece", type=float, default=MAX_PIECE,
                   help=f"seconds per piece, at most {MAX_PIECE} (default)")
    p.add_argument("--budget", type=float, default=None,
                   help="seconds this call may take; no piece starts with less than --piece left")
    p.add_argument("--once", action="store_true",
                   help="run one piece and exit: 0 done, 75 not done (a job runner calls again)")
    p.add_argument("--wheels", type=Path, default=None,
                   help="install these *.whl (no index, no deps) if the packages are missing")
    p.add_argument("--site", type=Path, default=None,
                   help="where --wheels installs (default: RUN_DIR + '-site')")
    p.add_argument("--python", default=sys.executable, help="the interpreter of the pieces")
    p.add_argument("--protocol-cmd", default=None,
                   help="the command a piece runs instead of `PYTHON benchmarks/protocol.py` "
                        "(tests; the protocol arguments are appended)")
    args, extra = p.parse_known_args(argv)
    if not 0 < args.piece <= MAX_PIECE:
        p.error(f"--piece must be in (0, {MAX_PIECE}]")
    return args, extra


def main(argv=None) -> int:
    args, extra = parse(argv)
    t_start = time.perf_counter()
    out, dest = args.out.resolve(), args.dest.resolve()
    if dest == out or out in dest.parents:
        raise SystemExit("[gpu_slot] error: DEST must lie outside --out (protocol.py needs an "
                         "empty or its own run folder)")
    dest.mkdir(parents=True, exist_ok=True)
    protocol_args = ["--preset", args.preset, "--out", str(out), "--resume", *extra]
    base = (shlex.split(args.protocol_cmd) if args.protocol_cmd
            else [args.python, str(ROOT / "benchmarks" / "protocol.py")])
    site = args.site or out.with_name(out.name + "-site")
    env = dict(os.environ)
    # Beside the run folder, not in ~/.cache: where a machine keeps only /tmp between calls,
    # a piece cut inside a step then loads that step's programs instead of compiling them.
    env.setdefault("STAGEJAX_JAX_CACHE", str(out.with_name(out.name + "-jaxcache")))
    if not args.protocol_cmd:
        env = ensure_packages(args.python, args.wheels, site, env)
    log(f"run folder {out}, compilation cache {env['STAGEJAX_JAX_CACHE']}, pieces of "
        f"{_fmt(args.piece)}{'' if args.budget is None else f', budget {_fmt(args.budget)}'}")

    pieces, stalled = 0, 0
    while True:
        if is_done(out, protocol_args):  # e.g. a call after the one that finished
            report(out, dest, "already complete", 0, t_start)
            return 0
        left = None if args.budget is None else args.budget - (time.perf_counter() - t_start)
        if not args.once and left is not None and left < args.piece:
            log(f"budget: {_fmt(left)} left, less than a piece ({_fmt(args.piece)}); stopping")
            return EXIT_NOT_DONE
        pieces += 1
        before = progress_mark(out)
        rc, wall = run_piece(base + protocol_args, env, args.piece, out, dest)
        if rc == 0 and not is_done(out, protocol_args):
            rc = 1  # exit 0 without the marker: not the protocol.py this driver knows
        stalled = stalled_pieces(out, before, stalled if not args.once else None) if rc == 124 else 0
        head = f"piece {pieces} exit {rc} after {_fmt(wall)}"
        report(out, dest, head + (f" (no step finished or snapshot written: {stalled} piece(s) "
                                  "in a row)" if stalled else ""), rc, t_start)
        if rc == 0:
            return 0
        if rc != 124:
            return rc
        if stalled >= MAX_STALLED:
            log(f"error: {stalled} pieces in a row ended without progress: the step in progress "
                "(its compile and work) outlasts a piece. Use longer pieces, or cut the step: "
                "e.g. --set train.eval_group_size=3 for the grouped evaluations")
            return EXIT_STALLED
        if args.once:
            return EXIT_NOT_DONE


def stalled_pieces(out: Path, before, count: int | None) -> int:
    """Pieces in a row without progress (`progress_mark`), this one included; with `--once`
    (count None) the count lives in RUN_DIR/gpu_slot.json between calls."""
    state_path = out / STATE
    if count is None:
        try:
            count = int(json.loads(state_path.read_text())["stalled"])
        except (OSError, ValueError, KeyError):
            count = 0
    count = 0 if progress_mark(out) != before else count + 1
    if (out / LEDGER).is_file():  # (protocol.py's own folder from then on)
        state_path.write_text(json.dumps({"stalled": count}))
    return count


def report(out: Path, dest: Path, head: str, rc: int, t_start: float) -> None:
    """Copy the results out, then print (and leave in DEST) one status line."""
    n = copy_out(out, dest) if out.is_dir() else 0
    total, calls = ledger_wall(out)
    state = "DONE" if rc == 0 else ("not done" if rc == 124 else f"FAILED (exit {rc})")
    line = (f"{head} | {state} | steps: {status(out)} | run wall {_fmt(total)} over "
            f"{calls} call(s); this call {_fmt(time.perf_counter() - t_start)} | "
            f"{n} files -> {dest}")
    log(line)
    (dest / "gpu_slot_status.txt").write_text(line + "\n")

if __name__ == "__main__":
    sys.exit(main())
