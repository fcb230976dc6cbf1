"""Named records in registration order: the one shape the study's registries share
(`interface_registry`, `experiment.arrangements`, `corpus_registry`).

A `Registry` holds records that have a `name` (and, where the registry says so, other
spellings: `aliases`). It refuses a name or alias that another record already uses, keeps
the registration order (the order of codes, commands, tables and task ids), and says what
there is to choose from, with the closest name, when asked for one it does not know. What a
registry checks beyond that (which record may be removed, what a record's fields must be)
stays in its own module.

Standard library and `errors` only, so the JAX-free registries above it can use it.
"""

from __future__ import annotations

import difflib
from types import MappingProxyType
from typing import Callable, Generic, Iterable, TypeVar

from stagejax.errors import ConfigError

R = TypeVar("R")


def _no_aliases(record) -> tuple[str, ...]:
    return ()


class Registry(Generic[R]):
    """`Registry("interface", aliases=lambda r: r.aliases)`; `kind` names the records in
    errors ("unknown interface 'x'; choose from [...]")."""

    def __init__(self, kind: str, records: Iterable[R] = (), *,
                 aliases: Callable[[R], Iterable[str]] = _no_aliases):
        self.kind = kind
        self._aliases = aliases
        self._records: dict[str, R] = {}
        self.mapping = MappingProxyType(self._records)  # live read-only {name: record}, in order
        for record in records:
            self.register(record)

    def _owners(self) -> dict[str, str]:
        """Every taken word (name or alias) -> the name of the record it denotes."""
        owners = {name: name for name in self._records}
        for name, record in self._records.items():
            owners.update(dict.fromkeys(self._aliases(record), name))
        return owners

    def register(self, record: R) -> R:
        """Add `record` at the end of the order; a name or alias already taken is refused."""
        owners = self._owners()
        for word in (record.name, *self._aliases(record)):
            if word == record.name and owners.get(word) == word:
                raise ConfigError(f"{self.kind} {record.name!r} is already registered")
            if word in owners:
                raise ConfigError(f"{self.kind} {record.name!r}: {word!r} already names "
                                  f"{self.kind} {owners[word]!r}")
        self._records[record.name] = record
        return record

    def unregister(self, name: str) -> R:
        """Remove a record (the later ones keep their order, one place earlier)."""
        self.get(name)
        return self._records.pop(name)

    def names(self) -> tuple[str, ...]:
        return tuple(self._records)

    def records(self) -> tuple[R, ...]:
        return tuple(self._records.values())

    def last(self) -> str | None:
        """The name registered last (None when empty)."""
        return next(reversed(self._records), None)

    def __contains__(self, name) -> bool:
        return name in self._records

    def __len__(self) -> int:
        return len(self._records)

    def unknown(self, name: str) -> ConfigError:
        """The error for a name this registry does not know: the choices, and the closest."""
        close = difflib.get_close_matches(str(name).lower(), self._owners(), n=1)
        hint = f" Did you mean {self._owners()[close[0]]!r}?" if close else ""
        return ConfigError(f"unknown {self.kind} {name!r}; choose from "
                           f"{list(self._records)}.{hint}")

    def get(self, name: str) -> R:
        if name not in self._records:
            raise self.unknown(name)
        return self._records[name]

    def canonical(self, word: str) -> str | None:
        """The record a name or alias (any case; names and aliases are lower case) denotes,
        None if none."""
        return self._owners().get(word.lower())

    def resolve(self, word: str) -> str:
        """`canonical(word)`, or the unknown-name error."""
        name = self.canonical(word)
        if name is None:
            raise self.unknown(word)
        return name

    def select(self, wanted: Iterable[str]) -> tuple[R, ...]:
        """The records named in `wanted` (all of them for an empty selection), in registry
        order; the unknown names and the choices in the error."""
        wanted = set(wanted)
        if not wanted:
            return self.records()
        unknown = sorted(wanted - set(self._records))
        if len(unknown) == 1:
            raise self.unknown(unknown[0])
        if unknown:
            raise ConfigError(f"unknown {self.kind}(s) {unknown}; choose from "
                              f"{list(self._records)}")
        return tuple(r for n, r in self._records.items() if n in wanted)
