"""The study's interfaces, one record each; every other place derives from these records.

An interface is (name, label, colour, aliases) plus the two things it changes in the policy's
inputs: `prompt` ("task": the task text; "task+phrase": the task text, then the active stage
phrase) and `state` ("none": the ninth state value is 0; "z": it holds the ordinal stage value
z). Registration order is the interface code (a traced int, so interfaces can be vmapped) and
the order of tables, CSVs and figures. One record is the `baseline` (Original: the inputs
unchanged), the interface the others are measured against and the one the pretraining,
continuation's start and the matched budget use; code reads its name from `baseline()`,
never the literal. Adding an interface is one `register(Interface(...))`
below; `model/interfaces.py` turns `prompt`/`state` into traced inputs, and a new *kind* of
prompt or state (a value outside PROMPTS/STATES) is the only thing that needs code there.

JAX-free on purpose: `config.py`, the CLI and the report import it without loading JAX
(`stagejax.model` imports its whole package, JAX included).
"""

from __future__ import annotations

import dataclasses
import re
from types import MappingProxyType

from stagejax._registry import Registry
from stagejax.errors import ConfigError

PROMPTS = ("task", "task+phrase")  # what the policy reads
STATES = ("none", "z")  # what the ninth state value holds


@dataclasses.dataclass(frozen=True)
class Interface:
    name: str  # lower-case identifier: CSV `interface` column, folder names, --interfaces
    label: str  # the study's name for it (tables, legends)
    color: str  # matplotlib colour of its bars and lines
    prompt: str  # one of PROMPTS
    state: str  # one of STATES
    aliases: tuple[str, ...] = ()  # other spellings --interface(s) accepts (lower case)
    baseline: bool = False  # the study's baseline (one record): `baseline()`

    def __post_init__(self):
        if not re.fullmatch(r"[a-z][a-z0-9_]*", self.name):
            raise ConfigError(f"interface name {self.name!r} must be a lower-case identifier")
        if self.prompt not in PROMPTS:
            raise ConfigError(f"interface {self.name!r}: prompt {self.prompt!r} is not one of "
                              f"{list(PROMPTS)}")
        if self.state not in STATES:
            raise ConfigError(f"interface {self.name!r}: state {self.state!r} is not one of "
                              f"{list(STATES)}")
        object.__setattr__(self, "aliases", tuple(a.lower() for a in self.aliases))


_REGISTRY: Registry[Interface] = Registry("interface", aliases=lambda r: r.aliases)
_LABELS: dict[str, str] = {}
LABELS = MappingProxyType(_LABELS)  # live read-only {name: label} (config.INTERFACE_LABELS)


def register(record: Interface) -> Interface:
    """Add an interface at the end of the order (its code is the next integer)."""
    if record.baseline and any(r.baseline for r in _REGISTRY.records()):
        raise ConfigError(f"interface {record.name!r}: the baseline is already "
                          f"{baseline()!r} (one interface is the baseline)")
    _REGISTRY.register(record)
    _LABELS[record.name] = record.label
    return record


def unregister(name: str) -> None:
    """Remove the last-registered interface (tests add one and take it away again; removing
    any other would renumber the codes after it)."""
    if _REGISTRY.last() != name:
        raise ConfigError(f"unregister({name!r}): only the last-registered interface "
                          f"({_REGISTRY.last()!r}) can be removed")
    _REGISTRY.unregister(name)
    del _LABELS[name]


records = _REGISTRY.records
names = _REGISTRY.names  # registered names in code order (the study's order)
get = _REGISTRY.get
canonical = _REGISTRY.canonical  # the interface a name or alias (any case) denotes, or None
resolve = _REGISTRY.resolve  # canonical(), or an error naming the choices and the closest


def baseline() -> str:
    """The baseline interface: the policy's inputs unchanged (Original), the one every other
    is compared against, that the source checkpoint is pretrained with, that continuation
    starts from and that the matched budget trains."""
    found = [r.name for r in _REGISTRY.records() if r.baseline]
    if not found:
        raise ConfigError("no interface is registered as the baseline (Interface(baseline=True))")
    return found[0]


def colors() -> dict[str, str]:
    return {r.name: r.color for r in _REGISTRY.records()}


def pairs() -> tuple[tuple[str, str], ...]:
    """(A, B) pairs whose difference A - B the report shows: each interface against every
    earlier one. For the study's three this is its discussion order: TaskCtx - Original,
    Stage-State - Original, Stage-State - TaskCtx."""
    order = names()
    return tuple((a, b) for j, a in enumerate(order) for b in order[:j])


register(Interface("original", "Original", "#4c72b0", prompt="task", state="none", baseline=True))
register(Interface("taskctx", "TaskCtx", "#dd8452", prompt="task+phrase", state="none",
                   aliases=("task_ctx", "task-ctx")))
register(Interface("stage_state", "Ordinal Stage-State", "#55a868", prompt="task", state="z",
                   aliases=("stage-state", "stagestate", "ordinal")))
