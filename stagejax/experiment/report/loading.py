"""What the report reads from a run folder: the episodes CSVs (`load_rows`, indexed as
`Results`) and the JSON files beside them (the resolved config's preset, the stage annotation
the run used, the unit bundles a merged folder came from: `units_note`), and which
arrangements have sections of their own (`section_names`, from `experiment.arrangements`)."""

from __future__ import annotations

import math
from pathlib import Path

from stagejax import interface_registry as registry
from stagejax._host import read_json
from stagejax.config import POINTERS, PRESET_ABOUT
from stagejax.errors import InputError
from stagejax.experiment import arrangements
from stagejax.experiment.files import ANNOTATION_INFO, UNITS_INFO
from stagejax.rollout.csv import read_rows  # the CSV module imports no JAX



def section_names(*sections: str) -> tuple[str, ...]:
    """The registered arrangements whose `report_section` is one of `sections` (all of them
    when none is given), in registration order; read at call time, so an arrangement
    registered after import reaches the report."""
    return tuple(a.name for a in arrangements.ARRANGEMENTS.values()
                 if not sections or a.report_section in sections)


def study_names() -> tuple[str, ...]:
    """The arrangements with the study's tables (today direct and continuation)."""
    return section_names("study")


def load_rows(csv_path, *, all_pointers: bool = False) -> list[dict]:
    """Rows of an evaluation CSV. A CSV may hold both pointer sources (the runner assembles
    the oracle's cells beside the learned ones): the study's tables then use the learned
    pointer's rows (the oracle's alone if there are no others); `all_pointers` keeps all."""
    rows = read_rows(csv_path)
    if not rows:
        raise InputError(f"{csv_path}: no episode rows")
    known = registry.names()
    bad = sorted({r["interface"] for r in rows} - set(known))
    if bad:
        raise InputError(f"{csv_path}: unknown interface(s) {bad}; expected {list(known)}")
    if not all_pointers:
        present = [p for p in POINTERS if any((r.get("pointer") or "learned") == p
                                              for r in rows)]
        rows = [r for r in rows if (r.get("pointer") or "learned") == present[0]]
    return rows


class Results:
    """Success indicators of one arrangement, indexed by (interface, train_seed, task, episode)."""

    def __init__(self, rows: list[dict], source: str = "<rows>", order=None):
        self.source = source
        arr = sorted({r["arrangement"] for r in rows})
        self.arrangement = arr[0] if len(arr) == 1 else "+".join(arr)
        # `order`: the interfaces kept, in table order (a comparison across arrangements
        # names its own, e.g. MATCHED_ORIGINAL); default: the registry's
        order = registry.names() if order is None else order
        self.interfaces = [i for i in order if any(r["interface"] == i for r in rows)]
        self.seeds = sorted({r["train_seed"] for r in rows})
        self.tasks = sorted({r["task_id"] for r in rows})
        self.task_names = {r["task_id"]: r["task"] for r in rows}
        self.cells: dict = {}  # (interface, seed) -> {(task, episode): success}
        for r in rows:
            cell = self.cells.setdefault((r["interface"], r["train_seed"]), {})
            key = (r["task_id"], r["episode"])
            if key in cell:
                raise InputError(f"{source}: duplicate row for interface {r['interface']}, train "
                                 f"seed {r['train_seed']}, task {key[0]}, episode {key[1]}")
            cell[key] = int(r["success"])

    def counts(self, interface, seed, task=None) -> tuple[int, int]:
        cell = self.cells.get((interface, seed), {})
        vals = [s for (t, _), s in cell.items() if task is None or t == task]
        return int(sum(vals)), len(vals)

    def rate(self, interface, seed, task=None) -> float:
        k, n = self.counts(interface, seed, task)
        return 100.0 * k / n if n else math.nan

    def run_rates(self, interface) -> list[float]:
        return [self.rate(interface, s) for s in self.seeds]

    def paired_keys(self, a, b) -> list:
        """(task, episode) pairs present for both interfaces in every run, sorted."""
        sets = [set(self.cells.get((i, s), {})) for s in self.seeds for i in (a, b)]
        return sorted(set.intersection(*sets)) if sets else []


def optional_json(path: Path):
    """The JSON in `path`, None if there is no such file; bad JSON names the file."""
    return read_json(path, InputError, default=None)


def preset_name(arrangement_dir) -> str | None:
    info = optional_json(Path(arrangement_dir) / "config.json")
    return info.get("name") if isinstance(info, dict) else None


def annotation_note(arrangement_dir) -> str:
    """One sentence naming the stage annotation the run used, from
    `<dir>/annotation_set.json` ('' when the folder does not record it)."""
    path = Path(arrangement_dir) / ANNOTATION_INFO
    info = optional_json(path)
    if info is None:
        return ""
    if not isinstance(info, dict) or not (info.get("set") or info.get("file")):
        raise InputError(f"{path}: field 'set' or 'file' must name the annotation used")
    per_task = info.get("stages_per_task") or {}
    counts = " ".join(f"{t}:{per_task[t]}" for t in sorted(per_task, key=int))  # task:K_tau
    detail = f"K_tau per task {counts}; K_max {info.get('k_max', '?')}" if counts else ""
    if info.get("file"):
        made = f", built as set `{info['file_set']}`" if info.get("file_set") else ""
        what = (f"Stage annotations: file `{info['file']}` (sha256 "
                f"`{str(info.get('sha256', ''))[:12]}`{made}")
        return what + (f"; {detail})." if detail else ").")
    return f"Stage annotations: set `{info['set']}`" + (f" ({detail})." if detail else ".")


def horizon_note(arrangement_dir) -> str:
    """One sentence when the run was evaluated over another horizon than the task suite's own
    (`<dir>/config.json`'s rollout.max_steps against sim.max_episode_steps, e.g. NVIDIA's 720
    for LIBERO-10's 520; such a run's CSV sits in OUT/<arrangement>/eval-<N>/); '' otherwise."""
    info = optional_json(Path(arrangement_dir) / "config.json")
    try:
        steps, suite = info["rollout"]["max_steps"], info["sim"]["max_episode_steps"]
    except (TypeError, KeyError):
        return ""
    if steps == suite:
        return ""
    return (f"Evaluated over {steps} control steps per episode (`rollout.max_steps`), not the "
            f"suite's own {suite}: not comparable with the tables at {suite}.")


def preset_note(arrangement_dir) -> str:
    """One sentence on what the run's preset is (from `<dir>/config.json`, the resolved config
    the runner writes beside episodes.csv); '' for `paper` or when not recorded."""
    name = preset_name(arrangement_dir)
    if not name or name == "paper":
        return ""
    about = PRESET_ABOUT.get(name, "a preset of its own, not the study's protocol")
    return f"Preset `{name}`: {about}."


_UNITS_FIELDS = ("preset", "config_hash", "study_seeds", "seeds", "missing", "units",
                 "digests_differ")


def units_info(out_dir) -> dict | None:
    """OUT/units.json of a folder merged from unit bundles (`experiment.units_merge`), or
    None for a run's own folder."""
    path = Path(out_dir) / UNITS_INFO
    info = optional_json(path)
    if info is None:
        return None
    missing = ([k for k in _UNITS_FIELDS if k not in info] if isinstance(info, dict)
               else ["(object)"])
    if missing:
        raise InputError(f"{path}: missing field(s) {', '.join(missing)}")
    return info


def _commit(commit) -> str:
    if not commit:
        return "commit unknown"
    head, _, dirty = str(commit).partition("+")
    return f"commit `{head[:7]}{'+' + dirty if dirty else ''}`"


def units_note(out_dir, digests: bool = False) -> str:
    """One sentence on the units a merged folder holds ('' for a run's own folder): how many
    of the study's seeds, which card and commit made each, and whether their shared steps
    differ (with `digests`, the differing digests, 12 hex each)."""
    info = units_info(out_dir)
    if info is None:
        return ""
    per = ", ".join(f"{u['seed']} ({u.get('card') or 'card unknown'}, {_commit(u.get('commit'))})"
                    for u in info["units"])
    text = (f"Units: {len(info['seeds'])} of {len(info['study_seeds'])} seeds: {per}"
            + (f"; not yet {', '.join(str(s) for s in info['missing'])}" if info["missing"]
               else "") + f" (preset `{info['preset']}`, config `{info['config_hash']}`).")
    differ = info["digests_differ"]
    if differ and digests:
        text += " Shared steps differ between units: " + "; ".join(
            f"{step} " + ", ".join(f"`{d[:12]}` ({', '.join(str(s) for s in seeds)})"
                                   for d, seeds in groups.items())
            for step, groups in differ.items()) + "."
    elif differ:
        text += f" Shared steps differ between units ({', '.join(differ)}): see `{UNITS_INFO}`."
    unknown = info.get("digests_unknown") or {}
    if unknown and digests:  # (a bundle packed from a run folder without those files)
        text += " Digests not recorded: " + "; ".join(
            f"{step} ({', '.join(str(s) for s in seeds)})" for step, seeds in unknown.items()) + "."
    return text


def units_table(out_dir) -> list[list[str]]:
    """Rows (seed, card, commit, one column per shared-step digest, 12 hex) of a merged
    folder's units; [] for a run's own folder."""
    info = units_info(out_dir)
    if info is None:
        return []
    steps = list((info["units"][0].get("digests") or {}) if info["units"] else [])
    rows = [["Seed", "Card", "Commit", *steps]]
    for u in info["units"]:
        d = u.get("digests") or {}
        rows.append([str(u["seed"]), str(u.get("card") or "?"), f"`{u.get('commit') or '?'}`",
                     *[f"`{d[k][:12]}`" if d.get(k) else "?" for k in steps]])
    return rows
