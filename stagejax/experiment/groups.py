"""Which cells an arrangement has and how they are batched into vmapped programs.

`cells(cfg, arrangement)` (every `Cell(seed, interface)` of an `arrangements` record, in a
fixed order), `train_group` / `eval_group` (the members run
with a cell as one program: `train.group` / `rollout.eval_group`, capped by `train.group_size` /
`train.eval_group_size` through `split_group`) and `group_name` (a group's name in logs and
timings). All are functions of the config alone, never of which cells happen to be missing, so
a resumed run reruns exactly the same programs.
"""

from __future__ import annotations

from typing import NamedTuple

from stagejax.config import StudyConfig
from stagejax.errors import ConfigError
from stagejax.experiment.arrangements import ARRANGEMENTS, get


class Cell(NamedTuple):
    """One checkpoint of an arrangement: its train seed and interface."""

    seed: int
    interface: str


def cells(cfg: StudyConfig, arrangement: str) -> list[Cell]:
    """(seed, interface) of every cell of the arrangement: seeds in config order, each with
    the arrangement's interfaces in the study's order."""
    record = get(arrangement)
    interfaces = record.cell_interfaces(cfg)
    if not interfaces:
        raise ConfigError(f"{arrangement} trains only {list(record.interfaces)}, which the "
                          f"selected interfaces {list(cfg.interfaces)} leave out")
    return [Cell(s, i) for s in cfg.train.seeds for i in interfaces]


def group_members(cfg: StudyConfig, arrangement: str, mode: str, seed: int, interface: str,
                  what: str, cap: int) -> list[Cell]:
    """The members of (seed, interface)'s group under `mode`: its cell, its seed's cells or
    all the arrangement's cells, then, with a cap (0: none), the part of that list
    `split_group` puts (seed, interface) in. `what` names the group in errors."""
    everything = cells(cfg, arrangement)
    if mode == "cell":
        members = [Cell(seed, interface)]
    elif mode == "seed":
        members = [Cell(seed, i) for i in ARRANGEMENTS[arrangement].cell_interfaces(cfg)]
    elif mode == "all":
        members = everything
    else:
        raise ConfigError(f"unknown {what} {mode!r}; choose cell, seed or all")
    if cap < 0:
        raise ConfigError(f"{what} size {cap}: must be 0 (no cap) or a positive count")
    if (seed, interface) not in members:  # a cell outside the selection (a continuation's
        return members  # source when --interfaces leaves Original out): as before caps
    return next(part for part in split_group(members, cap) if (seed, interface) in part)


def train_group(cfg: StudyConfig, arrangement: str, seed: int, interface: str) -> list[Cell]:
    """The cells trained together with (seed, interface) as one vmapped program
    (`train.group`, capped by `train.group_size`)."""
    return group_members(cfg, arrangement, cfg.train.group, seed, interface, "train group",
                         cfg.train.group_size)


def eval_group(cfg: StudyConfig, arrangement: str, seed: int, interface: str) -> list[Cell]:
    """The cells evaluated together with (seed, interface) as one vmapped program
    (`rollout.eval_group`, capped by `train.eval_group_size`)."""
    return group_members(cfg, arrangement, cfg.rollout.eval_group, seed, interface,
                         "eval group", cfg.train.eval_group_size)


def split_group(members: list, cap: int) -> list[list]:
    """`members` cut into consecutive parts of at most `cap` (0: one part), as even as can be:
    ceil(n / cap) parts, the first n mod parts one longer. Even parts mostly share one
    compiled shape (90 members, cap 40: 30 + 30 + 30, one program compiled once, where
    40 + 40 + 10 would compile two)."""
    members = list(members)
    if cap <= 0 or len(members) <= cap:
        return [members]
    parts = -(-len(members) // cap)
    size, extra = divmod(len(members), parts)
    out, start = [], 0
    for j in range(parts):
        end = start + size + (1 if j < extra else 0)
        out.append(members[start:end])
        start = end
    return out


def group_name(arrangement: str, members, what: str) -> str:
    """A group's name in logs and timings.json: its members, or with many (30 seeds) its
    first and last member and the count (the parts of a split are consecutive)."""
    if len(members) <= 9:
        return f"{arrangement}/" + "+".join(f"{s}:{i}" for s, i in members) + f"/{what}"
    (s0, i0), (s1, i1) = members[0], members[-1]
    return f"{arrangement}/{s0}:{i0}..{s1}:{i1}(x{len(members)})/{what}"
