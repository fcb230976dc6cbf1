"""Which cells an arrangement has and how they are batched into vmapped programs.

`ARRANGEMENT_SPECS` (name -> `Arrangement`: start, budget, interfaces), `cells(cfg, arrangement)`
(every (seed, interface) cell in a fixed order), `train_group` / `eval_group` (the members run
with a cell as one program: `train.group` / `rollout.eval_group`, capped by `train.group_size` /
`train.eval_group_size` through `split_group`) and `group_name` (a group's name in logs and
timings). All are functions of the config alone, never of which cells happen to be missing, so
a resumed run reruns exactly the same programs.
"""

from __future__ import annotations

from dataclasses import dataclass

from stagejax import interface_registry
from stagejax.config import StudyConfig
from stagejax.errors import ConfigError

Cell = tuple[int, str]  # (train seed, interface)


@dataclass(frozen=True)
class Arrangement:
    """What makes one arrangement's checkpoints: where each seed's fine-tune starts, how many
    steps it trains (the sum of the named TrainConfig budgets) and which interfaces it has
    (None: every interface the config selects)."""

    name: str
    init: str  # "source": the pretrained checkpoint; "direct_original": the seed's Original direct
    budget: tuple[str, ...]  # TrainConfig fields summed into the step count
    interfaces: tuple[str, ...] | None = None
    about: str = ""

    def steps(self, train_cfg) -> int:
        return sum(int(getattr(train_cfg, f)) for f in self.budget)

    def cell_interfaces(self, cfg: StudyConfig) -> list[str]:
        wanted = cfg.interfaces if self.interfaces is None else self.interfaces
        return [i for i in interface_registry.names() if i in cfg.interfaces and i in wanted]


ARRANGEMENT_SPECS = {a.name: a for a in (
    Arrangement("direct", "source", ("direct_steps",),
                about="every interface fine-tuned from the source checkpoint"),
    Arrangement("continuation", "direct_original", ("continuation_steps",),
                about="each seed's Original direct checkpoint continued with every interface"),
    # The matched budget: Original alone for direct + continuation steps from the source, so
    # that "more steps" and "stage information" separate. train.train draws step t's batch
    # with fold_in(seed, t), so its first direct_steps batches are direct Original's; its
    # cosine schedule spans the whole budget (a direct run of that length, not a restart).
    Arrangement("matched", "source", ("direct_steps", "continuation_steps"), ("original",),
                about="Original fine-tuned directly for direct + continuation steps"),
)}
ARRANGEMENTS = tuple(ARRANGEMENT_SPECS)


def cells(cfg: StudyConfig, arrangement: str) -> list[Cell]:
    """(seed, interface) of every cell of the arrangement: seeds in config order, each with
    the arrangement's interfaces in the study's order."""
    if arrangement not in ARRANGEMENT_SPECS:
        raise ConfigError(f"unknown arrangement {arrangement!r}; choose from "
                          f"{list(ARRANGEMENTS)}")
    interfaces = ARRANGEMENT_SPECS[arrangement].cell_interfaces(cfg)
    if not interfaces:
        raise ConfigError(f"{arrangement} trains only {list(ARRANGEMENT_SPECS[arrangement].interfaces)}"
                          f", which the selected interfaces {list(cfg.interfaces)} leave out")
    return [(s, i) for s in cfg.train.seeds for i in interfaces]


def group_members(cfg: StudyConfig, arrangement: str, mode: str, seed: int, interface: str,
                  what: str, cap: int) -> list[Cell]:
    """The members of (seed, interface)'s group under `mode`: its cell, its seed's cells or
    all the arrangement's cells, then, with a cap (0: none), the part of that list
    `split_group` puts (seed, interface) in. `what` names the group in errors."""
    everything = cells(cfg, arrangement)
    if mode == "cell":
        members = [(seed, interface)]
    elif mode == "seed":
        members = [(seed, i) for i in ARRANGEMENT_SPECS[arrangement].cell_interfaces(cfg)]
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
