"""The interface mapping (paper, Table 2): which text and which state the action module sees."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from model_fixtures import prompt_table, tiny_cfg
from stagejax.data.stages import K_MAX, NUM_STAGES, STAGE_PHRASES
from stagejax.errors import InputError
from stagejax.model import interfaces, tokenizer

CFG = tiny_cfg()
TOK, PROMPTS = prompt_table(CFG)
LANG = tokenizer.task_languages()


def _paper_z(k):  # z_t = 2 (k_t - 1) / (K_max - 1) - 1, K_max = 6, clipped
    return float(np.clip(2.0 * (k - 1) / (6 - 1) - 1.0, -1.0, 1.0))


@st.composite
def cases(draw):
    b = draw(st.integers(1, 5))
    tasks = draw(st.lists(st.integers(0, 9), min_size=b, max_size=b))
    ks = [draw(st.integers(1, NUM_STAGES[t])) for t in tasks]
    state = draw(st.lists(st.lists(st.floats(-1, 1, width=32), min_size=8, max_size=8),
                          min_size=b, max_size=b))
    return np.array(tasks, np.int32), np.array(ks, np.int32), np.array(state, np.float32)


@settings(max_examples=40, deadline=None)
@given(cases(), st.sampled_from([0, 1, 2]))
def test_state_slots(case, code):
    tasks, ks, state = case
    tokens, s64 = interfaces.policy_inputs(code, PROMPTS, prompt_id=tasks, k=ks, state8=state,
                                           k_max=K_MAX, max_state_dim=64)
    s64 = np.asarray(s64)
    assert s64.shape == (len(tasks), 64) and tokens.shape == (len(tasks), CFG.model.max_prompt_len)
    np.testing.assert_array_equal(s64[:, :8], state)
    assert np.all(s64[:, 9:] == 0.0)
    if code in (0, 1):  # Original and TaskCtx never use the ninth slot
        assert np.all(s64[:, 8] == 0.0)
    else:  # Stage-State always does, with the paper's z (never K_tau-normalised)
        want = np.array([_paper_z(k) for k in ks], np.float32)
        np.testing.assert_allclose(s64[:, 8], want, atol=1e-6)
        assert np.all(s64[:, 8] != 0.0)  # 2(k-1)/5 - 1 is never 0 for integer k


@settings(max_examples=30, deadline=None)
@given(cases(), st.sampled_from([0, 1, 2]))
def test_prompt_text(case, code):
    tasks, ks, state = case
    tokens, _ = interfaces.policy_inputs(code, PROMPTS, prompt_id=tasks, k=ks, state8=state,
                                           k_max=K_MAX, max_state_dim=64)
    for row, t, k in zip(np.asarray(tokens), tasks, ks):
        text = TOK.decode(row)
        task_words = " ".join(tokenizer.split_words(LANG[t]))
        if code == 1:
            phrase = " ".join(tokenizer.split_words(STAGE_PHRASES[t][k - 1]))
            assert text == f"{task_words} {phrase}"  # formalised: no "." token between them
        else:
            assert text == task_words


def test_progress_inputs_use_phrase_and_eight_values():
    tasks = np.array([9, 2]); ks = np.array([6, 4]); state = np.ones((2, 8), np.float32)
    tokens, s64 = interfaces.progress_inputs(PROMPTS, tasks, ks, state, 64)
    assert TOK.decode(tokens[0]).endswith("retract arms")
    assert TOK.decode(tokens[1]).endswith("retract arms")
    assert np.all(np.asarray(s64)[:, 8:] == 0.0)


def test_interfaces_vmap_together():
    tasks = jnp.array([0, 3]); ks = jnp.array([2, 4]); state = jnp.zeros((2, 8))
    f = jax.vmap(lambda c: interfaces.policy_inputs(c, PROMPTS, prompt_id=tasks, k=ks,
                                                    state8=state, k_max=K_MAX, max_state_dim=64))
    tokens, s64 = jax.jit(f)(jnp.arange(3))
    assert tokens.shape == (3, 2, CFG.model.max_prompt_len) and s64.shape == (3, 2, 64)
    np.testing.assert_array_equal(tokens[0], tokens[2])
    assert not np.array_equal(tokens[0], tokens[1])
    assert np.all(s64[:2, :, 8] == 0) and np.all(s64[2, :, 8] != 0)


def test_tokenizer_is_deterministic_and_corpus_keeps_base_ids():
    a, b = tokenizer.Tokenizer.build(), tokenizer.Tokenizer.build(["open the microwave!"])
    assert a.words == tokenizer.Tokenizer.build().words
    assert b.words[: a.vocab_size] == a.words  # extra corpus words only append
    assert a.encode("Open the microwave", 8)[0] == tokenizer.UNK_ID  # "open" is not base vocab
    assert b.encode("open the microwave", 8)[0] != tokenizer.UNK_ID
    # read as GR00T N1.6 reads it: lowercased, punctuation removed ("." is no token)
    ids = a.encode("Put both moka pots on the stove.", 10)
    assert ids[-3] == tokenizer.PAD_ID and ids[-4] != tokenizer.PAD_ID
    assert a.decode(ids) == "put both moka pots on the stove" and "." not in a.words
    with pytest.raises(InputError, match="max_prompt_len"):
        a.encode(LANG[4] + ". " + STAGE_PHRASES[4][3], 24)


def test_bad_interface_names():
    assert interfaces.interface_code("stage_state") == 2
    with pytest.raises(InputError, match="unknown interface"):
        interfaces.interface_code("stage")
