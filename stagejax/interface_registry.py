"""The study's interfaces, one record each; every other place derives from these records.

An interface is (name, label, colour, aliases) plus the two things it changes in the policy's
inputs: `prompt` ("task": the task text; "task+phrase": the task text, then the active stage
phrase) and `state` ("none": the ninth state value is 0; "z": it holds the ordinal stage value
z). Registration order is the interface code (a traced int, so interfaces can be vmapped) and
the order of tables, CSVs and figures. Adding an interface is one `register(Interface(...))`
below; `model/interfaces.py` turns `prompt`/`state` into traced inputs, and a new *kind* of
prompt or state (a value outside PROMPTS/STATES) is the only thing that needs code there.

JAX-free on purpose: `config.py`, the CLI and the report import it without loading JAX
(`stagejax.model` imports its whole package, JAX included).
"""

from __future__ import annotations

import dataclasses
import re
from types import MappingProxyType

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


_RECORDS: dict[str, Interface] = {}
_LABELS: dict[str, str] = {}
LABELS = MappingProxyType(_LABELS)  # live read-only {name: label} (config.INTERFACE_LABELS)


def register(record: Interface) -> Interface:
    """Add an interface at the end of the order (its code is the next integer)."""
    taken = {n: n for n in _RECORDS} | {a: r.name for r in _RECORDS.values() for a in r.aliases}
    for word in (record.name, *record.aliases):
        if word in taken:
            raise ConfigError(f"interface {record.name!r}: {word!r} already names interface "
                              f"{taken[word]!r}")
    _RECORDS[record.name] = record
    _LABELS[record.name] = record.label
    return record


def unregister(name: str) -> None:
    """Remove the last-registered interface (tests add one and take it away again; removing
    any other would renumber the codes after it)."""
    if not _RECORDS or next(reversed(_RECORDS)) != name:
        raise ConfigError(f"unregister({name!r}): only the last-registered interface "
                          f"({next(reversed(_RECORDS), None)!r}) can be removed")
    del _RECORDS[name], _LABELS[name]


def records() -> tuple[Interface, ...]:
    return tuple(_RECORDS.values())


def names() -> tuple[str, ...]:
    """Registered names in code order (the study's order)."""
    return tuple(_RECORDS)


def get(name: str) -> Interface:
    if name not in _RECORDS:
        raise ConfigError(f"unknown interface {name!r}; choose from {list(_RECORDS)}")
    return _RECORDS[name]


def canonical(word: str) -> str | None:
    """The interface a name or alias (any case) denotes, None if none."""
    w = word.lower()
    if w in _RECORDS:
        return w
    return next((r.name for r in _RECORDS.values() if w in r.aliases), None)


def colors() -> dict[str, str]:
    return {r.name: r.color for r in _RECORDS.values()}


def pairs() -> tuple[tuple[str, str], ...]:
    """(A, B) pairs whose difference A - B the report shows: each interface against every
    earlier one. For the study's three this is its discussion order: TaskCtx - Original,
    Stage-State - Original, Stage-State - TaskCtx."""
    order = names()
    return tuple((a, b) for j, a in enumerate(order) for b in order[:j])


register(Interface("original", "Original", "#4c72b0", prompt="task", state="none"))
register(Interface("taskctx", "TaskCtx", "#dd8452", prompt="task+phrase", state="none",
                   aliases=("task_ctx", "task-ctx")))
register(Interface("stage_state", "Ordinal Stage-State", "#55a868", prompt="task", state="z",
                   aliases=("stage-state", "stagestate", "ordinal")))
