"""Contract: data.dataset.z_value — the ordinal stage value z = 2(k-1)/(K_max-1) - 1."""

import inspect

import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from stagejax.data.dataset import z_value
from stagejax.data.stages import ANNOTATION_SETS, K_MAX, NUM_STAGES

k_maxes = st.integers(2, 12)


@settings(max_examples=50, deadline=None)
@given(k_maxes)
def test_endpoints(k_max):
    assert z_value(1, k_max) == -1.0
    assert z_value(k_max, k_max) == 1.0
    assert float(z_value(jnp.array(1), k_max)) == -1.0
    assert float(z_value(jnp.array(k_max), k_max)) == 1.0


@settings(max_examples=50, deadline=None)
@given(k_maxes)
def test_strictly_increasing_and_bounded(k_max):
    ks = np.arange(1, k_max + 1)
    z = np.array([z_value(int(k), k_max) for k in ks])
    assert np.all(np.diff(z) > 0)
    assert np.all((z >= -1) & (z <= 1))
    # the array path gives the same values, in float32
    za = np.asarray(z_value(jnp.asarray(ks), k_max))
    assert za.dtype == np.float32
    np.testing.assert_allclose(za, z, atol=1e-6)


@settings(max_examples=100, deadline=None)
@given(st.integers(-50, 50), k_maxes)
def test_always_within_unit_interval(k, k_max):
    z = z_value(k, k_max)
    assert -1.0 <= z <= 1.0
    assert -1.0 <= float(z_value(jnp.array(k), k_max)) <= 1.0


def test_paper_values_for_libero10():
    # K_max = 6 (the study): stage k maps to -1, -0.6, -0.2, 0.2, 0.6, 1. The experts' fine
    # split reaches 6 stages (task 9); every annotation set stays within it.
    assert K_MAX == 6 and max(NUM_STAGES) == 6
    assert all(max(s.stages_per_task) <= K_MAX for s in ANNOTATION_SETS.values())
    np.testing.assert_allclose([z_value(k, 6) for k in range(1, 7)],
                               [-1.0, -0.6, -0.2, 0.2, 0.6, 1.0], atol=1e-12)


def test_takes_no_k_tau():
    params = list(inspect.signature(z_value).parameters)
    assert params == ["k", "k_max"]


@settings(max_examples=30, deadline=None)
@given(st.integers(1, 3))
def test_independent_of_k_tau(k):
    # stage k of a 3-stage task (task 5) and of a 6-stage task (task 9) get one value,
    # and it is not the K_tau-relative value 2(k-1)/(K_tau-1) - 1
    assert NUM_STAGES[5] == 3 and NUM_STAGES[9] == 6
    z3, z6 = z_value(k, K_MAX), z_value(k, K_MAX)
    assert z3 == z6
    if k > 1:
        assert z3 != pytest.approx(2 * (k - 1) / (NUM_STAGES[5] - 1) - 1)


def test_same_value_for_k_tau_3_and_6_through_the_interface():
    """Stage 2 of task 5 (K=3) and of task 9 (K=6) reach the model's ninth slot as one value."""
    interfaces = pytest.importorskip("stagejax.model.interfaces")
    n, length = 10, 4
    prompts = interfaces.PromptTable(
        task_tokens=jnp.zeros((n, length), jnp.int32),
        task_stage_tokens=jnp.zeros((n, K_MAX, length), jnp.int32),
        num_stages=jnp.asarray(NUM_STAGES, jnp.int32))
    for k in (1, 2, 3):
        _, s64 = interfaces.policy_inputs(2, prompts, prompt_id=jnp.array([5, 9]),
                                          k=jnp.array([k, k]), state8=jnp.zeros((2, 8)),
                                          k_max=K_MAX)
        assert float(s64[0, 8]) == float(s64[1, 8]) == pytest.approx(z_value(k, K_MAX))
        assert float(s64[0, 8]) == pytest.approx(2 * (k - 1) / 5 - 1)


def test_subgoal_set_keeps_k_max_6_through_the_interface():
    """The subgoal annotation has at most 3 stages per task, yet z still divides by K_max - 1
    = 5 (the paper's constant for LIBERO-10), not by K_tau - 1: stage 2 of task 2 is -0.6,
    not 0, and stage 3 (the retract) is -0.2, not 1."""
    interfaces = pytest.importorskip("stagejax.model.interfaces")
    SUBGOAL = ANNOTATION_SETS["subgoal"]
    assert SUBGOAL.stages_per_task[2] == 3 and max(SUBGOAL.stages_per_task) == 3
    n, length = 10, 4
    prompts = interfaces.PromptTable(
        task_tokens=jnp.zeros((n, length), jnp.int32),
        task_stage_tokens=jnp.zeros((n, K_MAX, length), jnp.int32),
        num_stages=jnp.asarray(SUBGOAL.stages_per_task, jnp.int32))
    _, s64 = interfaces.policy_inputs(2, prompts, prompt_id=jnp.array([2, 2, 2]),
                                      k=jnp.array([1, 2, 3]), state8=jnp.zeros((3, 8)),
                                      k_max=K_MAX)
    np.testing.assert_allclose(np.asarray(s64[:, 8]), [-1.0, -0.6, -0.2], atol=1e-6)
