"""Seed units on a cluster through submitit (`pip install 'stagejax[cluster]'`): one unit per
job, one GPU each, every job's bundle written into one folder, then merged by the report.

    python -m stagejax.experiment.cluster --preset paper --seeds 30 --bundles units \\
        --executor slurm --param slurm_partition=gpu --timeout-min 60 --merge experiments/results
    python -m stagejax.run report --units units --out experiments/results   # the same merge

Each job runs `python -m stagejax.run unit --preset P --seed S --seeds ... --out RUNS/P-S
--bundle BUNDLES/P-S [--set ...]` (the ordinary unit command, `experiment.units`) through
`submitit.helpers.CommandFunction`; the seeds launched are the study's (`unit --plan`) that
have no bundle of the same config in --bundles yet, so a relaunch after a failure or a time
limit runs only what is missing. --bundles and --runs must be on a filesystem the jobs and
this command share (on Slurm, as the home or scratch folder usually is). `--executor local`
runs the jobs as processes of this machine (submitit's LocalExecutor; every job sees the
same GPUs), `debug` in this process, `auto` picks Slurm where it finds it. `--param KEY=VALUE`
goes to `executor.update_parameters` (e.g. slurm_partition=gpu, slurm_account=ACC, mem_gb=64).
Without --no-wait the command waits for every job, prints each one's end, merges the bundles
into --merge OUT if given, and exits 1 when a job failed.
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
from pathlib import Path

from stagejax.errors import ConfigError, StagejaxError
from stagejax.experiment import report, units, units_merge

EXECUTORS = ("auto", "slurm", "local", "debug")


def _value(text: str):
    low = text.lower()
    if low in ("true", "false"):
        return low == "true"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def parse(argv):
    p = argparse.ArgumentParser(prog="python -m stagejax.experiment.cluster",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--preset", default="paper")
    p.add_argument("--seeds", default=None, help="the study's seeds (unit --seeds: a list or a "
                                                 "count N < 101; default the preset's)")
    p.add_argument("--set", dest="overrides", action="append", default=[],
                   metavar="SECTION.FIELD=VALUE", help="config override for every unit")
    p.add_argument("--bundles", type=Path, required=True, help="where the jobs write bundles")
    p.add_argument("--runs", type=Path, default=Path("runs") / "cluster",
                   help="the jobs' run folders, RUNS/<preset>-<seed> (default %(default)s)")
    p.add_argument("--logs", type=Path, default=None,
                   help="submitit's folder (default RUNS/submitit)")
    p.add_argument("--shared-from", type=Path, default=None, metavar="RUN",
                   help="every unit copies its shared steps from this finished run folder")
    p.add_argument("--executor", choices=EXECUTORS, default="auto")
    p.add_argument("--timeout-min", type=int, default=60, help="each job's time limit")
    p.add_argument("--gpus-per-job", type=int, default=1)
    p.add_argument("--cpus-per-job", type=int, default=8)
    p.add_argument("--param", action="append", default=[], metavar="KEY=VALUE",
                   help="an executor parameter (update_parameters), e.g. slurm_partition=gpu")
    p.add_argument("--no-wait", action="store_true", help="submit and exit")
    p.add_argument("--merge", type=Path, default=None, metavar="OUT",
                   help="after the jobs, merge every bundle into OUT (report --units)")
    p.add_argument("--python", default=sys.executable, help="the jobs' interpreter")
    p.add_argument("--unit-cmd", default=None,
                   help="the command before `unit ...` instead of `PYTHON -m stagejax.run`")
    return p.parse_args(argv)


def unit_args(args) -> list[str]:
    return [*(shlex.split(args.unit_cmd) if args.unit_cmd
              else [args.python, "-m", "stagejax.run"]), "unit", "--preset", args.preset,
            *(["--seeds", args.seeds] if args.seeds else []),
            *[a for item in args.overrides for a in ("--set", item)]]


def plan(args) -> dict:
    proc = subprocess.run([*unit_args(args), "--plan"], capture_output=True, text=True)
    if proc.returncode != 0:
        raise ConfigError(f"`unit --plan` failed: {proc.stderr.strip()[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def executor(args):
    try:
        import submitit  # noqa: PLC0415  (optional extra: the cluster engine)
    except ImportError:
        raise ConfigError("the cluster launcher needs submitit: pip install 'stagejax[cluster]'"
                          ) from None
    folder = args.logs or args.runs / "submitit"
    ex = submitit.AutoExecutor(folder=str(folder),
                               cluster=None if args.executor == "auto" else args.executor)
    params = {"timeout_min": args.timeout_min, "gpus_per_node": args.gpus_per_job,
              "cpus_per_task": args.cpus_per_job, "tasks_per_node": 1, "nodes": 1,
              "name": f"stagejax-{args.preset}-unit"}
    for item in args.param:
        key, sep, value = item.partition("=")
        if not sep:
            raise ConfigError(f"--param {item!r}: expected KEY=VALUE")
        params[key.strip()] = _value(value.strip())
    ex.update_parameters(**params)
    return ex, submitit


def launch(args) -> int:
    info = plan(args)
    done = units.published_seeds([args.bundles], info["config_hash"])
    todo = [s for s in info["study_seeds"] if s not in done]
    print(f"[cluster] {info['preset']} config {info['config_hash']}: "
          f"{len(info['study_seeds'])} seeds, {len(done)} bundled, {len(todo)} to run", flush=True)
    failed = []
    if todo:
        ex, submitit = executor(args)
        jobs = []
        for seed in todo:
            name = units.bundle_name(info["preset"], seed)
            cmd = [*unit_args(args), "--seed", str(seed), "--out", str(args.runs / name),
                   "--bundle", str(args.bundles / name),
                   *(["--shared-from", str(args.shared_from)] if args.shared_from else [])]
            jobs.append((seed, ex.submit(submitit.helpers.CommandFunction(cmd, verbose=True))))
            print(f"[cluster] seed {seed}: job {jobs[-1][1].job_id}", flush=True)
        if args.no_wait:
            return 0
        for seed, job in jobs:
            try:
                job.result()
                print(f"[cluster] seed {seed}: done", flush=True)
            except Exception as e:  # noqa: BLE001  (a job's failure, reported, not raised)
                failed.append(seed)
                print(f"[cluster] seed {seed}: FAILED ({type(e).__name__}: "
                      f"{str(e).strip()[-1500:]})", flush=True)
    if args.merge is not None:
        units_merge.merge(args.bundles, args.merge)
        report.build_report(args.merge)
        print(f"[cluster] merged {args.bundles} into {args.merge}", flush=True)
    return 1 if failed else 0


def main(argv=None) -> int:
    try:
        return launch(parse(argv))
    except StagejaxError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
