"""The study's seed units on a GPU machine held in short commands (a lease), or on a GPU of
one's own, each finished unit's bundle copied out as soon as it exists.

    python3 benchmarks/lease.py start "$OUT" --wheels .whl   # a lease's first command
    python3 benchmarks/lease.py wait "$OUT" --wheels .whl    # each later command
    python3 benchmarks/lease.py loop ~/units                 # a GPU of one's own: until done
    python3 benchmarks/lease.py status                       # where the units stand

A unit (`python -m stagejax.run unit`, `stagejax/experiment/units.py`) runs in the background
in its own process session (`setsid`), so it keeps running between the lease's commands, while
each command only starts, waits, reports and copies. `start` and `wait` do the same steps,
returning before `--deadline` seconds (default 570, inside a 10-minute command):

1. install `--wheels DIR/*.whl` into ROOT/site (no index, no dependencies) when
   `import mujoco, mujoco.mjx, optax, gymnasium` fails (`gpu_slot.ensure_packages`);
2. ask the unit command for its plan (`unit --plan`: config hash, the study's seeds);
3. a unit that has ended: its bundle is in ROOT/bundles/<preset>-<seed>; a unit that failed
   is started again once (the runner resumes its finished steps), then the driver stops (3);
4. the seeds left: the study's seeds without a bundle of the same config hash in
   `--units-dir` (default experiments/results/units: the committed bundles), ROOT/bundles
   (finished on this machine) or DEST; the next one is started at once, with JAX's
   compilation cache in ROOT/jaxcache and its output in ROOT/unit-<seed>.log;
5. one bundle not yet copied out is copied into DEST/<preset>-<seed>/ (at most 6 files, one
   folder down: what a lease's $OUT brings back), with DEST/lease_status.txt, and the call
   returns (one bundle per call);
6. otherwise it waits until the deadline, printing a status line every `--status-every`
   seconds: the unit's seed, its current step, the time since it started and an ETA from the
   step estimates (the newest bundle of the same config's timings, else, for `paper`, the
   H100 estimate in benchmarks/RESULTS.md).

`--job curve` drives `benchmarks/learning_curve.py` the same way instead of the units (issue 32
item 5.2: the lease after a first unit whose Original direct mean is below 30%): one background
job (default arguments `CURVE_ARGS`: today's recipe against NVIDIA's LIBERO-10 recipe at 0, 1k,
2.5k and 5k steps; arguments after `--` replace them), restarted once if it fails (it resumes
its finished checkpoints and evaluations); every call copies the curve's JSON as it stands
(rewritten after every phase) and the log's last 200 lines into DEST, so a lease cut short
still brings back the points it finished.

Exit status: 0 when every seed of the study is published (bundled and copied out), 75 while
work remains ("call me again"), 3 when a unit failed twice, 2 on bad arguments. `loop` does
the same in one foreground command without a deadline, copying every bundle into DEST.
Other arguments (`--set SECTION.FIELD=VALUE`, `--seeds 30`, `--devices N`) go to the unit
command. The driver imports only the standard library, gpu_slot.py beside it and
stagejax/_host.py (standard library only).
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT / "benchmarks"), str(ROOT)]
from gpu_slot import ensure_packages  # noqa: E402  (the wheels' install, shared)
from stagejax._host import pid_alive  # noqa: E402  (standard library only, like this script)

DEADLINE = 570.0  # 9.5 minutes: a 10-minute command keeps half a minute for the copies
EXIT_NOT_DONE = 75
EXIT_FAILED = 3
STATE = "lease.json"
CURVE_STATE = "curve.json"
CURVE_RESULT = "learning_curve.json"  # the curve's JSON, as it stands, in ROOT and DEST
CURVE_LOG = "curve.log"
# issue 32 item 5.2: today's recipe (the preset's) against NVIDIA's LIBERO-10 recipe, Original,
# seed 101; the step-0 check is the unit's already (source_quality.json of its bundle)
CURVE_ARGS = ("--recipe", "today", "--recipe", "libero10", "--at", "0,1000,2500,5000",
              "--no-source-check")
STATUS_FILE = "lease_status.txt"
UNIT_FILE = "unit.json"
# The steps of a unit in the order they run, as the runner names them in its log lines
# ("[demos] building ...", "[direct/101:original+.../train] training ...").
KINDS = ("demos", "corpus", "pretrain", "source check", "progress", "direct train",
         "direct eval", "continuation train", "continuation eval")
# One `paper` unit on one H100, seconds, compile included: the upper figures of the estimate
# in benchmarks/RESULTS.md ("Estimate: one `paper` unit on one H100"; not measured). Only an ETA
# until a bundle of the same config brings measured timings.
PAPER_H100 = {"demos": 160, "corpus": 35, "pretrain": 196, "source check": 86,
              "progress": 172, "direct train": 264, "direct eval": 245,
              "continuation train": 59, "continuation eval": 168}


def log(msg: str) -> None:
    print(f"[lease] {msg}", flush=True)


def _fmt(seconds: float | None) -> str:
    if seconds is None:
        return "?"
    s = int(round(max(0.0, seconds)))
    return f"{s // 60}m{s % 60:02d}s"


def _write_json(path: Path, obj) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    with os.fdopen(fd, "w") as f:
        json.dump(obj, f, indent=1, sort_keys=True)
    os.replace(tmp, path)


def _read_json(path: Path):
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None


# ----------------------------------------------------------------------------- bundles


def bundle_seeds(roots, config_hash: str) -> dict[int, Path]:
    """{seed: bundle folder} of the bundles (folders with a unit.json) in each root or its
    subfolders that were made with `config_hash`."""
    out: dict[int, Path] = {}
    for root in roots:
        root = Path(root)
        if not root.is_dir():
            continue
        for folder in [root, *sorted(p for p in root.iterdir() if p.is_dir())]:
            info = _read_json(folder / UNIT_FILE)
            if isinstance(info, dict) and info.get("config_hash") == config_hash:
                out.setdefault(int(info["seed"]), folder)
    return out


def copy_bundle(bundle: Path, dest: Path) -> Path:
    """Copy a bundle's files into dest/<bundle name>/, each under a temp name first."""
    target = dest / bundle.name
    target.mkdir(parents=True, exist_ok=True)
    for src in sorted(p for p in bundle.iterdir() if p.is_file()):
        fd, tmp = tempfile.mkstemp(prefix=f".{src.name}.", dir=target)
        os.close(fd)
        shutil.copyfile(src, tmp)
        os.chmod(tmp, 0o644)
        os.replace(tmp, target / src.name)
    return target


# ----------------------------------------------------------------------------- the job


def job_main(argv) -> int:
    """`lease.py _job RC_FILE LOG -- CMD...`: run CMD with its output, each line headed by the
    epoch second, appended to LOG; then write RC_FILE (its exit status), whatever happened."""
    rc_file, log_path, cmd = Path(argv[0]), Path(argv[1]), argv[3:]
    rc = 1
    try:
        with open(log_path, "a", buffering=1) as out:
            proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                    stdin=subprocess.DEVNULL, text=True, errors="replace")
            for line in proc.stdout:
                out.write(f"{time.time():.0f} {line}")
            rc = proc.wait()
    finally:
        _write_json(rc_file, {"rc": rc, "ended": time.time()})
    return rc


def job_result(job: dict) -> int | None:
    """The exit status of an ended job, None while it runs; a job gone without its rc file
    (killed hard) counts as failed (-9)."""
    rc = _read_json(Path(job["rc_file"]))
    if isinstance(rc, dict):
        return int(rc["rc"])
    return None if pid_alive(int(job["pid"])) else -9


def step_status(log_path: Path, estimates: dict, now: float) -> tuple[str, float | None]:
    """(the step running, seconds left by `estimates`) from a job's timestamped log."""
    first: dict[str, float] = {}
    try:
        lines = Path(log_path).read_text(errors="replace").splitlines()
    except OSError:
        lines = []
    for line in lines:
        stamp, _, text = line.partition(" ")
        if not text.startswith("[") or "] " not in text:
            continue
        name, rest = text[1:].split("] ", 1)
        if not rest.startswith(("building", "training", "evaluating", "reusing", "done in")):
            continue
        parts = name.split("/")
        kind = name if len(parts) == 1 else f"{parts[0]} {parts[-1]}"
        if kind in KINDS and kind not in first:
            try:
                first[kind] = float(stamp)
            except ValueError:
                continue
    current = max(first, key=KINDS.index) if first else None
    if not estimates or any(k not in estimates for k in KINDS):
        return current or "starting", None
    if current is None:
        return "starting", float(sum(estimates.values()))
    later = KINDS[KINDS.index(current) + 1:]
    left = max(0.0, estimates[current] - (now - first[current])) + sum(estimates[k] for k in later)
    return f"{current} ({_fmt(now - first[current])} in)", left


def estimates_from(bundles, preset: str) -> tuple[dict, str]:
    """Seconds per step kind: the newest of `bundles` (its timings, steps it built), else the
    H100 estimate for `paper`, else {}."""
    newest = None
    for folder in bundles:
        info = _read_json(Path(folder) / UNIT_FILE) or {}
        if newest is None or str(info.get("packed", "")) > str(newest.get("packed", "")):
            newest = info
    if newest and newest.get("steps"):
        est = dict.fromkeys(KINDS, 0.0)
        for name, rec in newest["steps"].items():
            parts = name.split("/")
            kind = name if len(parts) == 1 else f"{parts[0]} {parts[-1]}"
            if kind in est and not rec.get("reused"):
                est[kind] += float(rec.get("wall_s") or 0)
        return est, f"seed {newest.get('seed')}'s bundle"
    if preset == "paper":
        return dict(PAPER_H100), "the H100 estimate"
    return {}, "none"


# ----------------------------------------------------------------------------- the driver


def job_env(args, root: Path) -> dict:
    """The background job's environment: this checkout first on PYTHONPATH, the compilation
    cache in ROOT, and the wheels installed into ROOT/site unless a stand-in command runs."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH")) if p)
    env.setdefault("STAGEJAX_JAX_CACHE", str(root / "jaxcache"))
    env["PYTHONUNBUFFERED"] = "1"
    return env if args.unit_cmd else ensure_packages(args.python, args.wheels, root / "site", env)


def spawn(cmd: list[str], rc_file: Path, log_path: Path, env: dict) -> subprocess.Popen:
    """`cmd` in the background, in its own process session (it outlives this call), through
    `_job`, which logs it to `log_path` and writes its exit status to `rc_file`."""
    rc_file.unlink(missing_ok=True)
    return subprocess.Popen([sys.executable, str(Path(__file__).resolve()), "_job",
                             str(rc_file), str(log_path), "--", *cmd], env=env, cwd=ROOT,
                            start_new_session=True, stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


class Lease:
    def __init__(self, args, extra):
        self.args, self.extra = args, extra
        self.root = args.root.resolve()
        self.run, self.bundles = self.root / "run", self.root / "bundles"
        self.state_path = self.root / STATE
        self.bundles.mkdir(parents=True, exist_ok=True)
        self.state = _read_json(self.state_path) or {"job": None, "failures": {},
                                                      "delivered": [], "history": []}
        self.base = (shlex.split(args.unit_cmd) if args.unit_cmd
                     else [args.python, "-m", "stagejax.run"])
        self.env = job_env(args, self.root)
        self.plan = self._plan()

    def save(self) -> None:
        _write_json(self.state_path, self.state)

    def _unit(self, *more) -> list[str]:
        return [*self.base, "unit", "--preset", self.args.preset, *self.extra, *more]

    def _plan(self) -> dict:
        proc = subprocess.run(self._unit("--plan"), env=self.env, cwd=ROOT, text=True,
                              capture_output=True)
        if proc.returncode != 0:
            raise SystemExit(f"[lease] error: `unit --plan` failed ({proc.returncode}): "
                             f"{proc.stderr.strip()[-2000:]}")
        return json.loads(proc.stdout.strip().splitlines()[-1])

    def published(self, dest: Path | None) -> dict[int, Path]:
        roots = [*self.args.units_dir, self.bundles, *([dest] if dest else [])]
        return bundle_seeds(roots, self.plan["config_hash"])

    def name(self, seed: int) -> str:
        return f"{self.plan['preset']}-{seed}"

    def start(self, seed: int) -> None:
        log_path = self.root / f"unit-{seed}.log"
        rc_file = self.root / f"unit-{seed}.rc.json"
        cmd = self._unit("--seed", str(seed), "--out", str(self.run),
                         "--bundle", str(self.bundles / self.name(seed)))
        proc = spawn(cmd, rc_file, log_path, self.env)
        self.state["job"] = {"seed": seed, "pid": proc.pid, "started": time.time(),
                             "log": str(log_path), "rc_file": str(rc_file), "cmd": cmd}
        self.save()
        log(f"started the unit of seed {seed} (pid {proc.pid}, log {log_path})")

    def reap(self) -> int | None:
        """Handle a job that has ended; returns EXIT_FAILED when it failed once too often."""
        job = self.state.get("job")
        if not job:
            return None
        rc = job_result(job)
        if rc is None:
            return None
        seed, wall = int(job["seed"]), time.time() - float(job["started"])
        self.state["job"] = None
        self.state["history"].append({"seed": seed, "rc": rc, "wall_s": round(wall, 1)})
        if rc == 0 and (self.bundles / self.name(seed) / UNIT_FILE).is_file():
            log(f"the unit of seed {seed} finished in {_fmt(wall)}")
        else:
            fails = self.state["failures"].get(str(seed), 0) + 1
            self.state["failures"][str(seed)] = fails
            tail = Path(job["log"]).read_text(errors="replace")[-3000:] if Path(
                job["log"]).is_file() else ""
            log(f"the unit of seed {seed} failed (exit {rc}, {_fmt(wall)}, failure {fails}); "
                f"its log ends:\n{tail}")
            if fails > self.args.retries:
                self.save()
                return EXIT_FAILED
        self.save()
        return None

    def status(self, dest: Path | None, t0: float) -> str:
        done = sorted(self.published(dest))
        left = [s for s in self.plan["study_seeds"] if s not in done]
        parts = [f"{self.plan['preset']} {self.plan['config_hash']}: "
                 f"{len(done)} of {len(self.plan['study_seeds'])} seeds published "
                 f"({', '.join(map(str, done)) or 'none'})"]
        job = self.state.get("job")
        if job:
            est, source = estimates_from(self.published(dest).values(), self.plan["preset"])
            now = time.time()
            step, eta = step_status(Path(job["log"]), est, now)
            parts.append(f"seed {job['seed']}: {step}, {_fmt(now - job['started'])} elapsed, "
                         f"ETA {_fmt(eta)} ({source})")
        elif left:
            parts.append(f"next seed {left[0]}")
        parts.append(f"this call {_fmt(time.monotonic() - t0)}")
        return " | ".join(parts)

    def deliver(self, dest: Path | None, limit: int | None) -> list[str]:
        """Copy up to `limit` bundles finished here and not yet copied into `dest`."""
        if dest is None:
            return []
        done = []
        job = self.state.get("job")
        running = self.name(int(job["seed"])) if job else None  # its bundle: once it has ended
        for folder in sorted(p for p in self.bundles.iterdir() if (p / UNIT_FILE).is_file()):
            if folder.name in (*self.state["delivered"], running) or (
                    limit is not None and len(done) >= limit):
                continue
            copy_bundle(folder, dest)
            self.state["delivered"].append(folder.name)
            done.append(folder.name)
            log(f"bundle {folder.name} -> {dest / folder.name}")
        self.save()
        return done

    def cycle(self, dest: Path | None, deadline: float | None, per_call: int | None,
              t0: float) -> int:
        """start / wait / loop (module doc); `per_call`: bundles copied out per call; `t0`:
        when the command started (the deadline counts from there)."""
        if dest is not None:
            dest.mkdir(parents=True, exist_ok=True)
        last_status, copied = t0, 0
        while True:
            failed = self.reap()
            if failed:
                self._report(dest, t0)
                return failed
            left = [s for s in self.plan["study_seeds"] if s not in self.published(dest)]
            if not self.state.get("job") and left:
                if self.state["failures"].get(str(left[0]), 0) > self.args.retries:
                    self._report(dest, t0, f"the unit of seed {left[0]} failed "
                                           f"{self.args.retries + 1} times; stopped")
                    return EXIT_FAILED
                self.start(left[0])
            if per_call is None or copied < per_call:
                copied += len(self.deliver(dest, None if per_call is None else per_call - copied))
            pending = [p for p in self.bundles.iterdir() if (p / UNIT_FILE).is_file()
                       and p.name not in self.state["delivered"]]
            if not left and not self.state.get("job"):
                if not pending:
                    self._report(dest, t0, "every seed published")
                    return 0
                if dest is None:
                    self._report(dest, t0, f"{len(pending)} bundle(s) to copy out: call "
                                           "`wait DEST`")
                    return EXIT_NOT_DONE
            if per_call is not None and copied >= per_call:
                self._report(dest, t0)
                return EXIT_NOT_DONE
            now = time.monotonic()
            if deadline is not None and now - t0 + self.args.poll >= deadline:
                self._report(dest, t0)
                return EXIT_NOT_DONE
            if now - last_status >= self.args.status_every:
                log(self.status(dest, t0))
                last_status = now
            time.sleep(self.args.poll)

    def _report(self, dest: Path | None, t0: float, head: str = "") -> None:
        line = (head + " | " if head else "") + self.status(dest, t0)
        log(line)
        if dest is not None:
            (dest / STATUS_FILE).write_text(line + "\n")


class CurveLease:
    """`--job curve`: one background `learning_curve.py` run across a lease's calls."""

    def __init__(self, args, extra):
        self.args = args
        self.root = args.root.resolve()
        self.root.mkdir(parents=True, exist_ok=True)
        self.state_path = self.root / CURVE_STATE
        self.state = _read_json(self.state_path) or {"job": None, "failures": 0, "done": False}
        curve_args = [a for a in extra if a != "--"] or list(CURVE_ARGS)
        base = (shlex.split(args.unit_cmd) if args.unit_cmd
                else [args.python, str(ROOT / "benchmarks" / "learning_curve.py")])
        self.cmd = [*base, "--preset", args.preset, "--out", str(self.root / "curve"),
                    "--json", str(self.root / CURVE_RESULT), *curve_args]
        self.env = job_env(args, self.root)

    def save(self) -> None:
        _write_json(self.state_path, self.state)

    def start(self) -> None:
        rc_file = self.root / "curve.rc.json"
        proc = spawn(self.cmd, rc_file, self.root / CURVE_LOG, self.env)
        self.state["job"] = {"pid": proc.pid, "started": time.time(), "rc_file": str(rc_file),
                             "cmd": self.cmd}
        self.save()
        log(f"started the learning curve (pid {proc.pid}, log {self.root / CURVE_LOG})")

    def last_line(self) -> str:
        try:
            lines = (self.root / CURVE_LOG).read_text(errors="replace").splitlines()
        except OSError:
            return "starting"
        return lines[-1].partition(" ")[2].strip()[:160] if lines else "starting"

    def copy_out(self, dest: Path | None) -> None:
        if dest is None:
            return
        for name, text in ((CURVE_RESULT, None), (CURVE_LOG, 200)):
            src = self.root / name
            if not src.is_file():
                continue
            data = src.read_text(errors="replace")
            if text:  # only the tail: the DEST folder holds at most 16 MiB a file
                data = "\n".join(data.splitlines()[-text:]) + "\n"
            fd, tmp = tempfile.mkstemp(prefix=f".{name}.", dir=dest)
            with os.fdopen(fd, "w") as f:
                f.write(data)
            os.chmod(tmp, 0o644)
            os.replace(tmp, dest / name)

    def cycle(self, dest: Path | None, deadline: float | None, t0: float) -> int:
        if dest is not None:
            dest.mkdir(parents=True, exist_ok=True)
        last_status = t0
        while True:
            job = self.state.get("job")
            if job:
                rc = job_result(job)
                if rc is not None:
                    wall = time.time() - float(job["started"])
                    self.state["job"] = None
                    if rc == 0:
                        self.state["done"] = True
                        log(f"the learning curve finished ({_fmt(wall)})")
                    else:
                        self.state["failures"] += 1
                        log(f"the learning curve failed (exit {rc}, {_fmt(wall)}, failure "
                            f"{self.state['failures']}); its log ends: {self.last_line()}")
                    self.save()
            if self.state["done"]:
                self.copy_out(dest)
                return self._report(dest, t0, "the learning curve is done", 0)
            if not self.state.get("job"):
                if self.state["failures"] > self.args.retries:
                    self.copy_out(dest)
                    return self._report(dest, t0, f"the learning curve failed "
                                                  f"{self.state['failures']} times; stopped",
                                        EXIT_FAILED)
                self.start()
            now = time.monotonic()
            if deadline is not None and now - t0 + self.args.poll >= deadline:
                self.copy_out(dest)
                return self._report(dest, t0, "", EXIT_NOT_DONE)
            if now - last_status >= self.args.status_every:
                log(self.status(t0))
                last_status = now
            time.sleep(self.args.poll)

    def status(self, t0: float) -> str:
        job = self.state.get("job")
        since = f", {_fmt(time.time() - float(job['started']))} elapsed" if job else ""
        return (f"learning curve{since}: {self.last_line()} | "
                f"this call {_fmt(time.monotonic() - t0)}")

    def _report(self, dest: Path | None, t0: float, head: str, rc: int) -> int:
        line = (head + " | " if head else "") + self.status(t0)
        log(line)
        if dest is not None:
            (dest / STATUS_FILE).write_text(line + "\n")
        return rc


def parse(argv):
    p = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()),
                                allow_abbrev=False,
                                epilog="Other arguments (--set SECTION.FIELD=VALUE, --seeds, "
                                       "--devices N) go to the unit command.")
    p.add_argument("verb", choices=("start", "wait", "loop", "status"))
    p.add_argument("dest", type=Path, nargs="?", default=None,
                   help="where finished bundles are copied (a lease's $OUT; `wait`, `loop`)")
    p.add_argument("--preset", default="paper")
    p.add_argument("--job", choices=("unit", "curve"), default="unit",
                   help="what to run: the study's seed units (default) or the learning curve "
                        "(benchmarks/learning_curve.py; arguments after -- replace CURVE_ARGS)")
    p.add_argument("--root", type=Path, default=Path(tempfile.gettempdir()) / "stagejax-lease",
                   help="the run folder, bundles, logs and compilation cache (default %(default)s)")
    p.add_argument("--units-dir", type=Path, action="append", default=None,
                   help="published bundles (default experiments/results/units; repeatable)")
    p.add_argument("--deadline", type=float, default=DEADLINE,
                   help="seconds before `start` / `wait` return (default %(default)s)")
    p.add_argument("--wheels", type=Path, default=None,
                   help="*.whl installed (no index, no deps) if the packages are missing")
    p.add_argument("--python", default=sys.executable, help="the units' interpreter")
    p.add_argument("--retries", type=int, default=1, help="restarts of a failed unit (1)")
    p.add_argument("--poll", type=float, default=5.0, help="seconds between checks")
    p.add_argument("--status-every", type=float, default=60.0, help="seconds between status lines")
    p.add_argument("--unit-cmd", default=None,
                   help="the command instead of `PYTHON -m stagejax.run` before `unit ...` "
                        "(--job curve: of `PYTHON benchmarks/learning_curve.py`) (tests)")
    args, extra = p.parse_known_args(argv)
    if args.units_dir is None:
        args.units_dir = [ROOT / "experiments" / "results" / "units"]
    if args.verb in ("wait", "loop") and args.dest is None:
        p.error(f"{args.verb} needs DEST, the folder bundles are copied to")
    return args, extra


def main(argv=None) -> int:
    started = time.monotonic()  # the deadline counts from here, the wheels' install included
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["_job"]:
        return job_main(argv[1:])
    args, extra = parse(argv)
    dest = args.dest.resolve() if args.dest else None
    if args.job == "curve":
        curve = CurveLease(args, extra)
        if args.verb == "status":
            log(curve.status(started))
            return 0
        return curve.cycle(dest, None if args.verb == "loop" else args.deadline, started)
    lease = Lease(args, extra)
    if args.verb == "status":
        log(lease.status(dest, started))
        return 0
    if args.verb == "loop":
        return lease.cycle(dest, None, None, started)
    return lease.cycle(dest, args.deadline, 1, started)


if __name__ == "__main__":
    sys.exit(main())
