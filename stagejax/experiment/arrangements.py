"""The study's arrangements, one record each; the CLI, the artifact keys, the runner and the
report derive from these records.

An arrangement is what makes a set of checkpoints and their evaluations: where each seed's
fine-tune starts (`init`: the source checkpoint, or another arrangement's cell of the same
seed), how many steps it trains (`budget`: the TrainConfig fields summed), which interfaces it
has, its command's help and its section in the report (`title`, `report_section`).
Registration order is the order of commands, schedules and report sections. Adding one is one
`register(Arrangement(...))` below (tests add one and take it away again with `unregister`).

JAX-free on purpose: the CLI builds its commands and help from it.
"""

from __future__ import annotations

import dataclasses
import re

from stagejax import interface_registry
from stagejax._registry import Registry
from stagejax.config import StudyConfig, TrainConfig
from stagejax.errors import ConfigError

SOURCE = None  # `Arrangement.init` of a fine-tune from the source (pretrained) checkpoint
# How the report shows an arrangement: "study" (its table, paired differences, the study's
# published table and orderings when there is one), "matched" (beside continuation: its one
# interface against each continuation interface), "table" (its table alone).
REPORT_SECTIONS = ("study", "matched", "table")


@dataclasses.dataclass(frozen=True)
class Arrangement:
    name: str  # lower-case identifier: the CLI command, OUT/<name>/, the CSV's arrangement
    help: str  # the command's help and description
    budget: tuple[str, ...]  # TrainConfig fields summed into the fine-tune's step count
    init: tuple[str, str] | None = SOURCE  # (arrangement, interface) of the same seed
    interfaces: tuple[str, ...] | None = None  # None: every interface the config selects
    title: str = ""  # the report's heading of its section
    report_section: str = "table"  # one of REPORT_SECTIONS

    def __post_init__(self):
        if not re.fullmatch(r"[a-z][a-z0-9_]*", self.name):
            raise ConfigError(f"arrangement name {self.name!r} must be a lower-case identifier")
        known = {f.name for f in dataclasses.fields(TrainConfig) if f.type in ("int", int)}
        if not self.budget or set(self.budget) - known:
            raise ConfigError(f"arrangement {self.name!r}: budget {list(self.budget)} must name "
                              "TrainConfig fields of step counts (at least one), e.g. direct_steps")
        if self.report_section not in REPORT_SECTIONS:
            raise ConfigError(f"arrangement {self.name!r}: report_section "
                              f"{self.report_section!r} is not one of {list(REPORT_SECTIONS)}")
        if self.init is not None and (len(self.init) != 2 or self.init[0] not in _REGISTRY):
            raise ConfigError(f"arrangement {self.name!r}: init {self.init!r} must be SOURCE "
                              f"or (a registered arrangement, an interface)")

    def steps(self, train_cfg) -> int:
        return sum(int(getattr(train_cfg, f)) for f in self.budget)

    def cell_interfaces(self, cfg: StudyConfig) -> list[str]:
        wanted = cfg.interfaces if self.interfaces is None else self.interfaces
        return [i for i in interface_registry.names() if i in cfg.interfaces and i in wanted]


_REGISTRY: Registry[Arrangement] = Registry("arrangement")
ARRANGEMENTS = _REGISTRY.mapping  # live read-only {name: record}, in order
register = _REGISTRY.register  # add an arrangement at the end of the order
names = _REGISTRY.names
get = _REGISTRY.get


def unregister(name: str) -> None:
    """Remove an arrangement that no other one starts from."""
    users = [a.name for a in _REGISTRY.records() if a.init and a.init[0] == name]
    if users:
        raise ConfigError(f"unregister({name!r}): {users} start from it")
    _REGISTRY.unregister(name)


# The study's baseline interface (interface_registry.baseline(): Original), which
# continuation starts from and the matched budget trains alone.
_BASELINE = interface_registry.baseline()
_BASELINE_LABEL = interface_registry.get(_BASELINE).label

register(Arrangement(
    "direct", "Direct arrangement: fine-tune every (seed, interface) from the source "
              "checkpoint, then evaluate.",
    ("direct_steps",), title="Direct fine-tuning", report_section="study"))
register(Arrangement(
    "continuation", f"Continuation arrangement: continue each seed's {_BASELINE_LABEL} direct "
                    "checkpoint with every interface, then evaluate.",
    ("continuation_steps",), init=("direct", _BASELINE), title="Baseline-first continuation",
    report_section="study"))
# The matched budget: Original alone for direct + continuation steps from the source, so that
# "more steps" and "stage information" separate. train.train draws step t's batch with
# fold_in(seed, t), so its first direct_steps batches are direct Original's; its cosine
# schedule spans the whole budget (a direct run of that length, not a restart).
register(Arrangement(
    "matched", f"Matched-budget arrangement: fine-tune {_BASELINE_LABEL} alone from the source "
               "checkpoint for direct + continuation steps (the continuation cells' budget; "
               "same seeds and data stream as direct), then evaluate.",
    ("direct_steps", "continuation_steps"), interfaces=(_BASELINE,),
    title="Matched budget beside continuation", report_section="matched"))
