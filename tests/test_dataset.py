"""Contract: data.dataset — NormStats, Dataset, sample_batch, load_dataset."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from stagejax.data import annotations as A
from stagejax.data import dataset as D
from stagejax.data.stages import STAGE_PHRASES
from stagejax.errors import AnnotationError, InputError

from test_annotations import LIBERO10


def _episode(rng, length, task_id, k_runs):
    seq = np.repeat(np.arange(1, len(k_runs) + 1), k_runs)
    assert len(seq) == length
    spans = A.spans_from_sequence(seq, [f"p{i}" for i in range(6)])
    k, c = A.frame_stages(spans, length)
    return D.Episode(
        images=rng.integers(0, 256, (length, 2, 4, 4, 3), dtype=np.uint8),
        state=rng.normal(size=(length, 8)).astype(np.float32),
        actions=rng.uniform(-1, 1, (length, 7)).astype(np.float32),
        stage=k, phrase_stage=c, progress=A.progress_targets(spans, length),
        task_id=task_id, prompt_id=task_id)


@pytest.fixture
def episodes():
    rng = np.random.default_rng(0)
    eps = [_episode(rng, 5, 5, [2, 2, 1]), _episode(rng, 20, 9, [3, 3, 3, 3, 4, 4]),
           _episode(rng, 3, 5, [1, 1, 1])]
    eps[1].state[:, 3] = 0.25  # a constant state dim in the training set
    for e in eps:
        e.state[:, 3] = 0.25
        e.actions[:, 6] = np.where(np.arange(len(e.actions)) % 2, 1.0, -1.0)  # gripper +-1
    return eps


def test_norm_stats_min_max_and_constant_dims(episodes, tmp_path):
    s = np.concatenate([e.state for e in episodes])
    a = np.concatenate([e.actions for e in episodes])
    ns = D.NormStats.compute(s, a)
    y = ns.normalize_state(s)
    assert y.dtype == np.float32 and y.min() >= -1 and y.max() <= 1
    # each non-constant dim reaches exactly -1 at its min and +1 at its max
    for d in (0, 1, 2, 4, 5, 6, 7):
        assert y[np.argmin(s[:, d]), d] == -1.0 and y[np.argmax(s[:, d]), d] == 1.0
    assert np.all(y[:, 3] == 0.0)  # min == max maps to 0
    # GR00T formula, independently in float64
    ref = 2 * (a.astype(np.float64) - a.min(0)) / (a.max(0) - a.min(0)) - 1
    np.testing.assert_allclose(ns.normalize_action(a), ref, atol=1e-6)
    np.testing.assert_array_equal(ns.normalize_action(a)[:, 6], a[:, 6])  # +-1 gripper unchanged
    # invertible (numpy and jax paths), the constant dim returns its value
    np.testing.assert_allclose(ns.denormalize_state(y), s, atol=1e-5)
    np.testing.assert_allclose(np.asarray(ns.denormalize_action(ns.normalize_action(jnp.asarray(a)))),
                               a, atol=1e-5)
    # out-of-range values clip to +-1 (N1.6)
    big = s.max(0) + 10.0
    assert np.all(np.abs(ns.normalize_state(big[None])) <= 1.0)
    # JSON round trip
    p = tmp_path / "norm_stats.json"
    ns.save(p)
    back = D.NormStats.load(p)
    for f in ("state_min", "state_max", "action_min", "action_max"):
        np.testing.assert_array_equal(np.asarray(getattr(back, f)), np.asarray(getattr(ns, f)))
    bad = json.loads(p.read_text())
    bad["state_min"] = bad["state_min"][:7]
    p.write_text(json.dumps(bad))
    with pytest.raises(InputError, match="state_min"):
        D.NormStats.load(p)


def _reference_chunk(episodes, flat_t, h):
    """Independent reference: locate the episode of flat frame t and cut a_{t:t+h}."""
    start = 0
    for e in episodes:
        n = len(e.actions)
        if flat_t < start + n:
            t = flat_t - start
            idx = np.arange(t, t + h)
            mask = idx < n
            return e.actions[np.minimum(idx, n - 1)], mask
        start += n
    raise AssertionError


def test_chunks_pad_and_mask_at_episode_ends(episodes):
    ns = D.NormStats.compute(np.concatenate([e.state for e in episodes]),
                             np.concatenate([e.actions for e in episodes]))
    ds = D.from_episodes(episodes, ns, horizon=16)
    n = ds.num_frames
    assert n == 28
    b = jax.jit(D.gather_batch)(ds, jnp.arange(n))
    assert b.actions.shape == (n, 16, 7) and b.action_mask.shape == (n, 16)
    for t in range(n):
        ref_a, ref_m = _reference_chunk(episodes, t, 16)
        np.testing.assert_array_equal(np.asarray(b.action_mask[t]), ref_m.astype(np.float32))
        np.testing.assert_allclose(np.asarray(ns.denormalize_action(b.actions[t])), ref_a, atol=1e-5)
    # the last frame of every episode has exactly one valid action
    assert float(b.action_mask[4].sum()) == 1 and float(b.action_mask[24].sum()) == 1
    assert float(b.action_mask[27].sum()) == 1 and float(b.action_mask[0].sum()) == 5
    # frame 9 of the 20-frame episode (flat 14) is full
    assert float(b.action_mask[14].sum()) == 11 and float(b.action_mask[5].sum()) == 16


def test_sample_batch_is_pure_and_batch_size_independent(episodes):
    ns = D.NormStats.compute(np.concatenate([e.state for e in episodes]),
                             np.concatenate([e.actions for e in episodes]))
    ds = D.from_episodes(episodes, ns)
    f = jax.jit(D.sample_batch, static_argnames="batch_size")
    key = jax.random.key(3)
    b8, b4 = f(ds, key, batch_size=8), f(ds, key, batch_size=4)
    for x8, x4 in zip(b8, b4):
        np.testing.assert_array_equal(np.asarray(x8[:4]), np.asarray(x4))
    assert b8.images.dtype == jnp.uint8 and b8.images.shape == (8, 2, 4, 4, 3)
    assert b8.state.dtype == jnp.float32 and b8.task_id.dtype == jnp.int32
    b8b = f(ds, jax.random.key(4), batch_size=8)
    assert not np.array_equal(np.asarray(b8.state), np.asarray(b8b.state))
    # a big batch covers every frame and every sample is a consistent row of the dataset
    big = f(ds, key, batch_size=2000)
    flat_state = np.asarray(ds.state)
    rows = [int(np.flatnonzero(np.all(flat_state == s, axis=1))[0]) for s in np.asarray(big.state)[:200]]
    assert set(np.unique([r for r in rows])) <= set(range(ds.num_frames))
    np.testing.assert_array_equal(np.asarray(big.stage)[:200], np.asarray(ds.stage)[rows])
    np.testing.assert_array_equal(np.asarray(big.progress)[:200], np.asarray(ds.progress)[rows])
    assert len(np.unique(np.asarray(big.state), axis=0)) == ds.num_frames


def _write_demo_dir(tmp_path, rng, task_lengths):
    """A DIR/demos folder in the contract's layout, with annotations for every demo."""
    ann_tasks = {}
    raw = {}
    for tid, demos in task_lengths.items():
        phrases = STAGE_PHRASES[tid]
        imgs, st, act, stage, seqs = [], [], [], [], []
        for runs, order in demos:
            seq = np.repeat(np.asarray(order), runs)
            n = len(seq)
            imgs.append(rng.integers(0, 256, (n, 2, 4, 4, 3), dtype=np.uint8))
            st.append(rng.normal(size=(n, 8)).astype(np.float32))
            act.append(rng.uniform(-1, 1, (n, 7)).astype(np.float32))
            stage.append(seq.astype(np.int32))
            seqs.append(seq)
        lens = np.array([len(s) for s in seqs])
        data = dict(images=np.concatenate(imgs), state=np.concatenate(st), action=np.concatenate(act),
                    stage=np.concatenate(stage), episode_start=np.concatenate([[0], np.cumsum(lens)[:-1]]),
                    episode_length=lens)
        np.savez(tmp_path / f"task{tid}.npz", **data)
        raw[tid] = data
        ann_tasks[tid] = (LIBERO10[tid], phrases, seqs)
    A.save(tmp_path / "annotations.json", A.build(ann_tasks, fps=20))
    return raw


def test_load_dataset_round_trip(tmp_path):
    rng = np.random.default_rng(1)
    raw = _write_demo_dir(tmp_path, rng, {
        5: [([4, 6, 2], [1, 2, 3]), ([3, 3, 3], [1, 2, 3]), ([1, 1, 1], [1, 2, 3])],
        0: [([2, 3, 2, 3, 2], [3, 4, 1, 2, 5]), ([5, 5, 5, 5, 5], [1, 2, 3, 4, 5])],
    })
    ds, ns = D.load_dataset(tmp_path, demos_per_task=2)
    # first two demos of task 0 (12 + 25 frames), then of task 5 (12 + 9 frames)
    assert ds.num_frames == 12 + 25 + 12 + 9
    np.testing.assert_array_equal(np.asarray(ds.task_id), [0] * 37 + [5] * 21)
    np.testing.assert_array_equal(np.asarray(ds.prompt_id), np.asarray(ds.task_id))
    sel0 = slice(0, 37)
    np.testing.assert_array_equal(np.asarray(ds.images[sel0]), raw[0]["images"][:37])
    np.testing.assert_allclose(np.asarray(ns.denormalize_state(ds.state[sel0])), raw[0]["state"][:37], atol=1e-5)
    np.testing.assert_allclose(np.asarray(ns.denormalize_action(ds.actions[37:])), raw[5]["action"][:21], atol=1e-5)
    # the reordered demo: ordinal stage 1..5, canonical phrase 3,4,1,2,5
    np.testing.assert_array_equal(np.asarray(ds.stage[:12]), np.repeat([1, 2, 3, 4, 5], [2, 3, 2, 3, 2]))
    np.testing.assert_array_equal(np.asarray(ds.phrase_stage[:12]), raw[0]["stage"][:12])
    np.testing.assert_allclose(np.asarray(ds.progress[:5]), [0, 0.5, 0, 1 / 3, 2 / 3], atol=1e-6)
    np.testing.assert_array_equal(np.asarray(ds.episode_end), np.repeat([12, 37, 49, 58], [12, 25, 12, 9]))
    # stats computed over the selected (training) demos only: demo 2 of task 5 excluded
    sel = np.concatenate([raw[0]["state"][:37], raw[5]["state"][:21]])
    np.testing.assert_allclose(np.asarray(ns.state_min), sel.min(0))
    # a norm_stats.json next to the demos is used as is
    D.NormStats.compute(sel * 2, np.concatenate([raw[0]["action"][:37], raw[5]["action"][:21]])).save(
        tmp_path / "norm_stats.json")
    _, ns2 = D.load_dataset(tmp_path, demos_per_task=2, tasks=[5])
    np.testing.assert_allclose(np.asarray(ns2.state_max), (sel * 2).max(0))


def test_load_dataset_errors_name_the_fault(tmp_path):
    rng = np.random.default_rng(2)
    _write_demo_dir(tmp_path, rng, {5: [([4, 6, 2], [1, 2, 3])]})
    with pytest.raises(InputError, match="1 demos, 2 requested"):
        D.load_dataset(tmp_path, demos_per_task=2)
    # a user's annotation whose length disagrees with the demo file
    d = json.loads((tmp_path / "annotations.json").read_text())
    st = d["tasks"][0]["demos"][0]
    st["length"] = 13
    st["stages"][-1]["frames"][1] = 13
    st["stages"][-1]["seconds"][1] = 13 / 20
    (tmp_path / "user.json").write_text(json.dumps(d))
    with pytest.raises(AnnotationError, match=r"task 5, demo 0: field 'length'"):
        D.load_dataset(tmp_path, tmp_path / "user.json", demos_per_task=1)
