"""Contract: the shapes every registry and every JSON input share — `stagejax._registry.
Registry` (interface_registry, experiment.arrangements, corpus_registry) and
`stagejax._host.read_json` (checkpoints, demos manifests, LeRobot meta, unit bundles, ...)."""

import dataclasses
import json

import pytest
from hypothesis import given
from hypothesis import strategies as st

from conftest import registered
from stagejax import corpus_registry, interface_registry, task_registry
from stagejax._host import read_json
from stagejax._registry import Registry
from stagejax.errors import AnnotationError, CheckpointError, ConfigError, InputError
from stagejax.experiment import arrangements


@dataclasses.dataclass(frozen=True)
class Thing:
    name: str
    aliases: tuple[str, ...] = ()


def things(*names, **aliases) -> Registry:
    return Registry("thing", [Thing(n, aliases.get(n, ())) for n in names],
                    aliases=lambda r: r.aliases)


# ----------------------------------------------------------------------------- Registry


def test_a_taken_name_or_alias_is_refused_and_the_registry_is_unchanged():
    reg = things("alpha", "beta", beta=("b",))
    with pytest.raises(ConfigError, match="thing 'alpha' is already registered"):
        reg.register(Thing("alpha"))
    with pytest.raises(ConfigError, match="'b' already names thing 'beta'"):
        reg.register(Thing("b"))  # a new name that is an old alias
    with pytest.raises(ConfigError, match="'alpha' already names thing 'alpha'"):
        reg.register(Thing("gamma", ("alpha",)))  # a new alias that is an old name
    assert reg.names() == ("alpha", "beta")
    # the corpus's records go through the same check: a repeated sub-task name is refused
    first = corpus_registry.CORPUS_TASKS[0]
    with pytest.raises(ConfigError, match=f"corpus sub-task {first.name!r} is already"):
        Registry("corpus sub-task", (*corpus_registry.CORPUS_TASKS, first))


@given(st.lists(st.text("abcdefgh", min_size=1, max_size=4), unique=True, max_size=8),
       st.data())
def test_the_order_is_the_registration_order(names, data):
    reg = things(*names)
    assert reg.names() == tuple(names) and [r.name for r in reg.records()] == names
    assert list(reg.mapping) == names
    if names:  # removing one keeps the others' order; registering it again puts it last
        gone = data.draw(st.sampled_from(names))
        reg.unregister(gone)
        rest = [n for n in names if n != gone]
        assert reg.names() == tuple(rest) and gone not in reg
        reg.register(Thing(gone))
        assert reg.names() == (*rest, gone) and reg.last() == gone
        # a selection comes back in registry order, whatever order it was asked in
        wanted = data.draw(st.lists(st.sampled_from(names), min_size=1, unique=True))
        assert [r.name for r in reg.select(reversed(wanted))] == [
            n for n in reg.names() if n in wanted]
    assert reg.select(()) == reg.records()


def test_an_unknown_name_names_the_choices_and_the_closest():
    reg = things("taskctx", "stage_state", stage_state=("ordinal",))
    with pytest.raises(ConfigError, match=r"unknown thing 'taskcxt'; choose from \['taskctx', "
                                          r"'stage_state'\]\. Did you mean 'taskctx'\?"):
        reg.get("taskcxt")
    # an alias counts as a spelling: the closest is named by its record's name
    with pytest.raises(ConfigError, match="Did you mean 'stage_state'"):
        reg.resolve("ordinl")
    with pytest.raises(ConfigError, match=r"choose from .*\.$"):  # nothing close: no guess
        reg.get("zzzzzzzz")
    with pytest.raises(ConfigError, match=r"unknown thing\(s\) \['x', 'y'\]"):
        reg.select(["taskctx", "y", "x"])
    with pytest.raises(ConfigError, match="unknown thing 'nope'"):
        reg.unregister("nope")
    assert reg.canonical("ORDINAL") == reg.resolve("Ordinal") == "stage_state"
    assert reg.canonical("nope") is None


def test_the_three_registries_share_the_shape():
    # the CLI's spelling errors, the corpus's names and the arrangements' all read alike
    for get, kind in ((interface_registry.get, "interface"), (arrangements.get, "arrangement"),
                      (corpus_registry.task_id, "corpus sub-task")):
        with pytest.raises(ConfigError, match=f"unknown {kind} 'no_such'; choose from"):
            get("no_such")
    # the corpus's task ids follow the study's, in registration order
    assert [corpus_registry.task_id(n) for n in corpus_registry.names()] == list(
        range(task_registry.NUM_TASKS, task_registry.NUM_TASKS + len(corpus_registry.names())))
    assert corpus_registry.by_name([]) == corpus_registry.CORPUS_TASKS


def test_the_baseline_is_original_and_one_record():
    # The paper compares TaskCtx and Ordinal Stage-State against Original (Table 2), the
    # policy's unchanged inputs: the task text, no stage value.
    assert interface_registry.baseline() == "original"
    base = interface_registry.get(interface_registry.baseline())
    assert (base.label, base.prompt, base.state) == ("Original", "task", "none")
    assert arrangements.get("continuation").init == ("direct", "original")
    assert arrangements.get("matched").interfaces == ("original",)
    second = interface_registry.Interface("base2", "Base 2", "#000000", prompt="task",
                                          state="none", baseline=True)
    with pytest.raises(ConfigError, match="the baseline is already 'original'"):
        interface_registry.register(second)
    assert "base2" not in interface_registry.names()
    plain = dataclasses.replace(second, baseline=False)
    with registered(interface_registry, plain):
        assert interface_registry.baseline() == "original"
    assert interface_registry.names() == ("original", "taskctx", "stage_state")


# ----------------------------------------------------------------------------- read_json


@given(st.recursive(st.none() | st.booleans() | st.integers() | st.text(),
                    lambda c: st.lists(c, max_size=3) | st.dictionaries(st.text(), c, max_size=3),
                    max_leaves=10))
def test_read_json_returns_what_the_file_holds(tmp_path_factory, value):
    path = tmp_path_factory.mktemp("j") / "v.json"
    path.write_text(json.dumps(value), encoding="utf-8")
    assert read_json(path, InputError) == value


@pytest.mark.parametrize("error_cls", [InputError, CheckpointError, AnnotationError])
def test_read_json_errors_name_the_file_and_raise_the_callers_class(tmp_path, error_cls):
    missing = tmp_path / "absent.json"
    with pytest.raises(error_cls, match=r"absent\.json: missing \(the tokenizer\)$"):
        read_json(missing, error_cls, "the tokenizer")
    assert read_json(missing, error_cls, default=None) is None
    assert read_json(missing, error_cls, default={}) == {}
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": 1,')
    with pytest.raises(error_cls, match=r"bad\.json: not valid JSON \(.*line 1"):
        read_json(bad, error_cls, default=None)  # a default covers a missing file only
    latin = tmp_path / "latin.json"
    latin.write_bytes(b'{"name": "caf\xe9"}')
    with pytest.raises(error_cls, match=r"latin\.json: not valid JSON"):
        read_json(latin, error_cls)
    with pytest.raises(error_cls, match=f"{tmp_path}: cannot be read"):
        read_json(tmp_path, error_cls)  # a folder
    listed = tmp_path / "list.json"
    listed.write_text("[1, 2]")
    with pytest.raises(error_cls, match=r"list\.json: expected a JSON object, got list"):
        read_json(listed, error_cls, kind=dict)
    assert read_json(listed, error_cls, kind=list) == [1, 2]


def test_the_readers_that_use_it_name_their_file(tmp_path):
    # one reader per kind of input file, each through read_json with its own error class
    from stagejax.data import annotations
    from stagejax.data.dataset import NormStats
    from stagejax.experiment.report.loading import optional_json
    from stagejax.model import checkpoint

    (tmp_path / "ckpt").mkdir()
    with pytest.raises(CheckpointError, match=r"tokenizer\.json: missing \(the tokenizer of "
                                              r"the checkpoint in .*ckpt\)"):
        checkpoint.load_tokenizer(tmp_path / "ckpt")
    (tmp_path / "norm.json").write_text("{")
    with pytest.raises(InputError, match=r"norm\.json: not valid JSON"):
        NormStats.load(tmp_path / "norm.json")
    with pytest.raises(AnnotationError, match=r"ann\.json: missing \(the annotation file\)"):
        annotations.load(tmp_path / "ann.json")
    assert optional_json(tmp_path / "none.json") is None
