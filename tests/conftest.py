"""Hypothesis profiles: `ci` draws the same examples on every run, so a red CI is
reproducible from its log; local runs keep exploring new examples (the default profile).
`registered(registry, record)`: a record added to a registry for the block
(`from conftest import registered`)."""

import contextlib
import os

from hypothesis import settings


@contextlib.contextmanager
def registered(registry, record):
    """`with registered(interface_registry, record):` (or `arrangements`, any module with
    `register` / `unregister`): the record is registered inside the block only."""
    registry.register(record)
    try:
        yield record
    finally:
        registry.unregister(record.name)


settings.register_profile("ci", derandomize=True, print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))
