"""Stand-in jobs for the step records (not a test file): `fake_job(monkeypatch, name, job)`
swaps one record's job for the test (undone with the monkeypatch), `skip_steps` makes the
named steps publish their folders without doing their work."""

import dataclasses

from stagejax.experiment import steps
from stagejax.experiment.arrangements import ARRANGEMENTS


def fake_job(monkeypatch, name, job):
    """Step `name` runs `job(run, call)` instead of its own (its folder, key and inputs
    stay the record's)."""
    monkeypatch.setitem(steps._RECORDS, name, dataclasses.replace(steps.get(name), job=job))


def skip_steps(monkeypatch, *names, calls=None):
    """The steps `names` publish empty folders (their work skipped); each call's step name is
    appended to `calls` when given."""
    for name in names:
        def job(run, call, _name=name):
            if calls is not None:
                calls.append(_name)
        fake_job(monkeypatch, name, job)


def step_key(cfg, step, *, arrangement=None, seed=None, interface=None, facts=None):
    """A key by the names of before the step records: a shared step's, an arrangement's cell
    (`step` the arrangement), or a cell's evaluation (`step` "eval" with `arrangement`)."""
    facts = facts or steps.Facts()
    if step == "eval":
        return steps.key(cfg, "eval", steps.At(arrangement, seed, interface), facts)
    if step in ARRANGEMENTS:
        return steps.key(cfg, "finetune", steps.At(step, seed, interface), facts)
    return steps.key(cfg, step, (), facts)
