"""Contract: rollout.loop / rollout.evaluate (closed loop, masking, records, batch independence).

The loop logic is pinned on a toy 1-D env whose answers are known in closed form; the real
MJX env with a tiny random-init model is exercised by the slow tests at the bottom.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from stagejax import config as C
from stagejax.errors import ConfigError
from stagejax.rollout import loop

# Toy env: x moves by 0.1 * action[0] per control step; task i succeeds when x >= GOALS[i].
GOALS = jnp.array([0.55, 100.0, 1.2], jnp.float32)  # 6 steps, never, 12 steps at full speed


def _toy_env():
    def reset(task_id, init):
        return {"x": jnp.float32(init), "task": task_id, "n": jnp.int32(0),
                "grip": jnp.float32(0.0), "moved_in_wait": jnp.float32(0.0)}

    def step(s, a):
        return {"x": s["x"] + 0.1 * a[0], "task": s["task"], "n": s["n"] + 1,
                "grip": a[6], "moved_in_wait": s["moved_in_wait"]}

    def observe(s):
        return {"x": s["x"], "n": s["n"], "grip": s["grip"]}

    def success(s):
        return s["x"] >= GOALS[s["task"]] - 1e-6

    return loop.EnvFns(reset, step, observe, success)


def _toy_agent(p_fn):
    def act(obs, task_id, k, key):
        noise = jax.random.uniform(key, (8, 7), minval=-1, maxval=1)
        return noise.at[:, 0].set(1.0)

    def progress(obs, task_id, k):
        return p_fn(obs, k)

    return loop.AgentFns(act, progress)


def _run(spec, task_ids, inits, keys, p_fn=lambda obs, k: jnp.float32(0.0), num_stages=(3, 5, 2)):
    fn = jax.jit(lambda t, i, k: loop.run_batch(_toy_env(), _toy_agent(p_fn), spec,
                                                jnp.array(num_stages), t, i, k))
    return jax.tree_util.tree_map(np.asarray, fn(jnp.asarray(task_ids, jnp.int32),
                                                 jnp.asarray(inits, jnp.float32), keys))


def _keys(n, seed=7001):
    return jax.vmap(lambda i: jax.random.fold_in(jax.random.key(seed), i))(jnp.arange(n))


def test_success_ends_episode_at_first_goal_step_and_masks_the_rest():
    spec = loop.LoopSpec(max_steps=40, wait_steps=3, k_max=6, record_frames=True)
    r = _run(spec, [0, 1, 2], [0.0, 0.0, 0.0], _keys(3))
    assert r.success.tolist() == [True, False, True]
    assert r.steps.tolist() == [6, 40, 12]  # ceil(goal / 0.1) control steps; timeout = max
    # Frames: state frozen after success; the env counter includes the 3 wait steps.
    n = r.frames["n"].reshape(3, -1)  # (env, control step)
    assert n.shape[1] == spec.num_requests * 8 == 40
    assert n[0, 5] == 3 + 6 and (n[0, 6:] == 3 + 6).all()
    assert n[1, -1] == 3 + 40
    x = r.frames["x"].reshape(3, -1)
    np.testing.assert_allclose(x[0, 6:], x[0, 5])


def _run_with_terms(env, task_ids, max_steps):
    """The toy agent at full speed on `env` (one with goal terms) from x = 0, 3 wait steps."""
    agent = _toy_agent(lambda obs, k: jnp.float32(0.0))
    spec = loop.LoopSpec(max_steps=max_steps, wait_steps=3, k_max=6)
    fn = jax.jit(lambda t, i, k: loop.run_batch(env, agent, spec, jnp.array([3, 3]), t, i, k))
    n = len(task_ids)
    return jax.tree_util.tree_map(
        np.asarray, fn(jnp.array(task_ids, jnp.int32), jnp.zeros(n, jnp.float32), _keys(n)))


def test_goal_terms_are_those_of_the_success_step_or_of_the_last_step():
    """Two terms, x >= LOW[task] and x <= 0.65, at full speed (x = 0.1 t). Task 0 reaches
    both at t = 6 (x = 0.6) and would leave the window at t = 7, so only a loop that keeps
    the success step's terms reports (1, 1). Task 1 never succeeds: at the end of 5 steps
    (x = 0.5) the window term holds, after 40 (x = 4.0) it no longer does."""
    low = jnp.array([0.55, 100.0], jnp.float32)
    base = _toy_env()

    def terms(s):
        return jnp.stack([s["x"] >= low[s["task"]] - 1e-6, s["x"] <= 0.65 + 1e-6])

    env = base._replace(success=lambda s: jnp.bool_(False), goal_terms=terms)  # success unused
    got = {m: _run_with_terms(env, [0, 1], m) for m in (5, 40)}
    r = got[40]
    assert r.success.tolist() == [True, False] and r.steps.tolist() == [6, 40]
    assert r.goal_terms.tolist() == [[True, True], [False, False]]
    assert got[5].goal_terms.tolist() == [[False, True], [False, True]]
    assert got[5].success.tolist() == [False, False]
    # Without goal_terms the one recorded term is success itself.
    plain = _run(loop.LoopSpec(max_steps=40, wait_steps=3, k_max=6), [0, 1], [0.0, 0.0], _keys(2))
    assert plain.goal_terms.tolist() == [[True], [False]]


def test_goal_terms_ever_count_executed_steps_only():
    """Task 1 at full speed (x = 0.1 t, never successful), four terms: x >= 100 (never),
    x <= 0.65 (held until t = 6, not at the end of 40 steps), x <= 0.05 (only before the
    first executed step: at reset and in the wait steps) and x >= 0.7 (from t = 7, which a
    5-step episode reaches only if the steps past max_steps of its last chunk counted)."""
    env = _toy_env()._replace(goal_terms=lambda s: jnp.stack(
        [s["x"] >= 100.0, s["x"] <= 0.65 + 1e-6, s["x"] <= 0.05, s["x"] >= 0.7 - 1e-6]))
    got = {m: _run_with_terms(env, [1], m) for m in (5, 40)}
    assert got[5].goal_terms_ever.tolist() == [[False, True, False, False]]
    assert got[40].goal_terms_ever.tolist() == [[False, True, False, True]]
    assert got[40].goal_terms.tolist() == [[False, False, False, True]]  # the end only


def test_wait_steps_hold_still_with_gripper_open_and_do_not_count():
    spec = loop.LoopSpec(max_steps=16, wait_steps=10, k_max=6, record_frames=True)
    # The progress model here reports the gripper command seen in its first observation,
    # i.e. the last wait step's: it must be -1 (open).
    r = _run(spec, [1], [0.25], _keys(1), p_fn=lambda obs, k: obs["grip"])
    assert r.progress[0, 0] == -1.0
    assert int(r.steps[0]) == 16 and not bool(r.success[0])  # 16 counted steps, not 26
    n = r.frames["n"].reshape(-1)
    assert n[0] == 11 and n[-1] == 26  # the env did take 10 wait steps + 16 control steps
    # The first control step moves from x = 0.25 exactly: the waits did not move the arm.
    np.testing.assert_allclose(r.frames["x"].reshape(-1)[0], 0.35, atol=1e-6)


def test_max_steps_not_a_multiple_of_the_stride():
    spec = loop.LoopSpec(max_steps=20, wait_steps=0, k_max=6, record_frames=True)
    r = _run(spec, [1], [0.0], _keys(1))
    assert spec.num_requests == 3
    assert int(r.steps[0]) == 20 and int(r.frames["n"].reshape(-1)[-1]) == 20


def test_pointer_with_high_progress_advances_every_16_steps_and_conditions_next_request():
    spec = loop.LoopSpec(max_steps=80, wait_steps=2, k_max=6)
    r = _run(spec, [1, 2], [-100.0, -100.0], _keys(2), p_fn=lambda obs, k: jnp.float32(0.95))
    # task 1 has K = 5: advances at 16, 32, 48, 64; task 2 has K = 2: one advance at 16.
    assert r.advance_steps[0].tolist() == [16, 32, 48, 64, -1]
    assert r.advance_steps[1].tolist() == [16, -1, -1, -1, -1]
    assert r.final_stage.tolist() == [5, 2]
    assert r.num_stages.tolist() == [5, 2]
    # The request at t=16 still used k=1 (its progress advanced the pointer); t=24 used k=2.
    assert r.stage[0].tolist() == [1, 1, 1, 2, 2, 3, 3, 4, 4, 5]


def test_low_progress_never_advances_and_threshold_is_strict():
    spec = loop.LoopSpec(max_steps=64, wait_steps=0, k_max=6)
    r = _run(spec, [1], [-100.0], _keys(1), p_fn=lambda obs, k: jnp.float32(0.8))
    assert r.final_stage.tolist() == [1] and (r.advance_steps == -1).all()


def test_progress_depends_on_the_active_stage():
    # Progress reads the pointer: it reports completion only for stage 1 -> one advance.
    spec = loop.LoopSpec(max_steps=80, wait_steps=0, k_max=6)
    r = _run(spec, [1], [-100.0], _keys(1),
             p_fn=lambda obs, k: jnp.where(k == 1, 0.9, 0.1).astype(jnp.float32))
    assert r.advance_steps[0].tolist() == [16, -1, -1, -1, -1]
    assert np.isfinite(r.progress[0]).all()


def test_no_advance_after_the_episode_ended():
    # Task 0 succeeds at step 6, before any advance is allowed (16 steps).
    spec = loop.LoopSpec(max_steps=64, wait_steps=0, k_max=6)
    r = _run(spec, [0], [0.0], _keys(1), p_fn=lambda obs, k: jnp.float32(1.0))
    assert r.final_stage.tolist() == [1] and (r.advance_steps == -1).all()
    assert np.isnan(r.progress[0, 1:]).all()  # later requests are masked


def test_progress_stride_multiple_of_action_stride():
    spec = loop.LoopSpec(max_steps=96, wait_steps=0, progress_stride=16, k_max=6)
    r = _run(spec, [1], [-100.0], _keys(1), p_fn=lambda obs, k: jnp.float32(0.95))
    # queries at t = 0, 16, 32, ... see frame counts 0, 16 | 16 | 16 -> advances every 16.
    assert r.advance_steps[0].tolist()[:3] == [16, 32, 48]
    assert np.isnan(r.progress[0, 1::2]).all() and np.isfinite(r.progress[0, 0::2]).all()
    with pytest.raises(ConfigError, match="progress_stride"):
        loop.LoopSpec(progress_stride=12)


def test_results_do_not_depend_on_batch_composition():
    spec = loop.LoopSpec(max_steps=48, wait_steps=1, k_max=6)

    def p_fn(obs, k):  # depends on the observation -> random actions matter
        return jnp.clip(obs["x"], 0, 1).astype(jnp.float32)

    def noisy_env():
        env = _toy_env()

        def step(s, a):
            s2 = env.step(s, a)
            return {**s2, "x": s["x"] + 0.05 * a[0] + 0.05 * a[1]}
        return loop.EnvFns(env.reset, step, env.observe, env.success)

    tasks = np.array([0, 1, 2, 0, 2, 1, 0], np.int32)
    inits = np.linspace(-0.5, 0.3, 7).astype(np.float32)
    keys = _keys(7)

    def go(idx):
        fn = jax.jit(lambda t, i, k: loop.run_batch(noisy_env(), _toy_agent(p_fn), spec,
                                                    jnp.array([3, 5, 2]), t, i, k))
        return jax.tree_util.tree_map(np.asarray, fn(tasks[idx], inits[idx], keys[idx]))

    full = go(np.arange(7))
    a, b = go(np.array([0, 1])), go(np.array([2, 3, 4, 5, 6]))
    for name in ("success", "steps", "final_stage", "advance_steps"):
        joined = np.concatenate([getattr(a, name), getattr(b, name)])
        np.testing.assert_array_equal(joined, getattr(full, name))
    assert len(set(full.steps.tolist())) > 1  # the runs actually differ from each other


def _toy_batch_fn(spec):
    def p_fn(obs, k):
        return jnp.clip(obs["x"], 0, 1).astype(jnp.float32)

    env = _toy_env()

    def step(s, a):
        return {**env.step(s, a), "x": s["x"] + 0.05 * a[0] + 0.05 * a[1]}

    noisy = loop.EnvFns(env.reset, step, env.observe, env.success)
    return jax.jit(lambda num, t, i, k: loop.run_batch(noisy, _toy_agent(p_fn), spec, num, t, i, k))


def test_driver_results_identical_for_any_n_envs():
    from stagejax.rollout import evaluation

    spec = loop.LoopSpec(max_steps=40, wait_steps=1, k_max=6)
    fn = _toy_batch_fn(spec)
    tasks, eps = evaluation.episode_plan([2, 0, 1], 4)
    assert tasks.tolist() == [0] * 4 + [1] * 4 + [2] * 4 and eps.tolist() == [0, 1, 2, 3] * 3
    inits = (eps.astype(np.float32) - 2) / 4
    keys = evaluation.episode_keys(7001, tasks, eps)
    lines = []
    outs = [evaluation.drive(fn, (jnp.array([3, 5, 2]),), tasks, inits, keys, n_envs=n,
                             log=lines.append)[0] for n in (2, 5, 12)]
    fn1 = _toy_batch_fn(loop.LoopSpec(max_steps=40, wait_steps=1, k_max=6, lanes=2))
    outs += [evaluation.drive(fn1, (jnp.array([3, 5, 2]),), tasks, inits, keys, n_envs=n,
                              lanes=2)[0] for n in (3, 8)]  # 3 -> 4 envs per batch
    for o in outs[1:]:
        for name in ("success", "steps", "final_stage", "advance_steps", "stage"):
            np.testing.assert_array_equal(getattr(o, name), getattr(outs[0], name))
        assert len(o.success) == 12
    assert lines[-1].startswith("[eval] 12/12 episodes") and "success" in lines[-1]
    # Keys depend on (task, episode) only: the same episode in another plan gets the same key.
    k1 = evaluation.episode_keys(7001, [2], [3])
    np.testing.assert_array_equal(jax.random.key_data(k1[0]), jax.random.key_data(keys[11]))


def test_sharded_over_8_devices_matches_one_device():
    """issue 8: the env batch sharded over 8 (virtual CPU) devices gives identical records."""
    from model_fixtures import run_on_cpu_devices

    code = r'''
import jax, jax.numpy as jnp, numpy as np
assert len(jax.devices()) == 8, jax.devices()
import test_rollout as T
from stagejax.rollout import evaluation, loop
spec = loop.LoopSpec(max_steps=40, wait_steps=1, k_max=6, lanes=1)
fn = T._toy_batch_fn(spec)
tasks, eps = evaluation.episode_plan([0, 1, 2], 5)
inits = (eps.astype(np.float32) - 2) / 4
keys = evaluation.episode_keys(7001, tasks, eps)
one = evaluation.drive(fn, (jnp.array([3, 5, 2]),), tasks, inits, keys, n_envs=5, lanes=1)[0]
mesh = evaluation._mesh(8)
fn8 = jax.jit(evaluation.shard_batch(T._toy_batch_fn(spec), mesh, n_consts=1))
eight = evaluation.drive(fn8, (jnp.array([3, 5, 2]),), tasks, inits, keys, n_envs=5, lanes=1,
                         mesh=mesh)[0]
for name in ("success", "steps", "final_stage", "advance_steps", "stage", "progress"):
    np.testing.assert_array_equal(getattr(one, name), getattr(eight, name))
print("ok", len(one.success))
'''
    # the last line: importing MJX may print its own notes first (e.g. no warp)
    assert run_on_cpu_devices(code, 8).strip().splitlines()[-1] == "ok 15"


def test_video_names_frames_and_stage_lines():
    from stagejax.rollout import video

    assert video.video_name("taskctx", 3, 7, 57, False) == "taskctx_task3_init07_ep057_failure.mp4"
    # (R=2 requests, stride 8, C=2 cameras, 16x16) -> the first 11 control steps' frames.
    obs = np.zeros((2, 8, 2, 16, 16, 3), np.uint8)
    obs[1, :, 1] = 200  # second request, second camera
    frames = video.episode_frames(obs, steps=11)
    assert frames.shape == (11, 2, 16, 16, 3)
    assert (frames[8:, 1] == 200).all() and (frames[:8] == 0).all() and (frames[8:, 0] == 0).all()
    lines = video.stage_lines([1, 2], [0.25, np.nan], stride=8, steps=11, phrases=("A", "B"))
    assert lines == ["1/2 A   progress 0.25"] * 8 + ["2/2 B"] * 3
    with pytest.raises(ConfigError, match="--video"):
        video.select_episodes(None, "some")


def test_save_videos_films_the_chosen_episodes_and_warns_on_a_differing_rerun(tmp_path, monkeypatch):
    """save_videos' glue on a stub closed loop (the real-env pass is the slow test below):
    it re-runs exactly the chosen episodes, names files by the evaluation's records, and says
    when the re-run disagrees with them."""
    import types

    from media import read_mp4_frames

    from stagejax.rollout import evaluation, video
    from stagejax.sim.env import Observation

    n, r = 3, 2
    rec = evaluation.EpisodeRecords(
        task_id=np.array([2, 2, 5], np.int32), episode=np.array([0, 51, 4], np.int32),
        init_state=np.array([0, 1, 4], np.int32), success=np.array([True, False, False]),
        steps=np.array([9, 16, 12], np.int32), final_stage=np.ones(n, np.int32),
        num_stages=np.full(n, 4, np.int32), advance_steps=np.full((n, 5), -1, np.int32),
        progress=np.zeros((n, r), np.float32), stage=np.ones((n, r), np.int32),
        interface=1, rollout_seed=7001)
    calls = []

    def fake_run_episodes(scene, agent, cfg, task_id, episode, **kw):
        calls.append((agent.interface, task_id.tolist(), episode.tolist(), kw["record_frames"]))
        steps = np.array([16, 13], np.int32)  # episode 4 re-runs one step longer
        frames = np.zeros((2, r, 8, 2, 16, 16, 3), np.uint8)
        return [types.SimpleNamespace(success=np.zeros(2, bool), steps=steps,
                                     stage=np.ones((2, r), np.int32),
                                     progress=np.full((2, r), 0.5, np.float32),
                                     frames=Observation(images=frames,
                                                        state=np.zeros((2, r, 8, 8))))], None

    monkeypatch.setattr(evaluation, "run_episodes", fake_run_episodes)
    cfg = C.get_preset("smoke")
    lines = []
    agent = evaluation.Agent(policy_params=None, progress_params=None, interface=["taskctx"],
                             prompts=None, norm_stats=None)
    paths = video.save_videos(None, agent, cfg, rec, tmp_path, which="failures",
                              log=lines.append)
    assert calls == [(["taskctx"], [2, 5], [51, 4], True)]
    assert [p.name for p in paths] == ["taskctx_task2_init01_ep051_failure.mp4",
                                       "taskctx_task5_init04_ep004_failure.mp4"]
    for path, steps in zip(paths, (16, 13)):  # every control step, both cameras, a text band
        shapes = [f.shape for f in read_mp4_frames(path)]
        assert len(shapes) == steps and set(shapes) == {(256 + 72, 2 * 256, 3)}  # 2 panels, 3 text lines
    assert len(lines) == 1 and "1 re-run episode(s) differ" in lines[0] and "episode 4" in lines[0]
    assert video.save_videos(None, agent, cfg, rec.select([0]), tmp_path,
                             which="failures") == []


def test_lanes_group_the_batch_without_changing_results():
    spec0 = loop.LoopSpec(max_steps=24, wait_steps=0, k_max=6)
    spec2 = loop.LoopSpec(max_steps=24, wait_steps=0, k_max=6, lanes=2)
    tasks, inits, keys = np.array([0, 1, 2, 1], np.int32), np.zeros(4, np.float32), _keys(4)
    a = _run(spec0, tasks, inits, keys)
    b = _run(spec2, tasks, inits, keys)
    for name in ("success", "steps", "final_stage", "advance_steps", "stage"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    with pytest.raises(ConfigError, match="multiple of rollout.lanes=3"):
        _run(loop.LoopSpec(max_steps=8, wait_steps=0, k_max=6, lanes=3), tasks, inits, keys)


# ----------------------------------------------------------------------------- real env


@pytest.fixture(scope="module")
def real_setup():
    from model_fixtures import real_env_setup

    cfg, scene, pols, prog, prompts, ns = real_env_setup(1)
    return cfg, scene, pols[0], prog, prompts, ns


@pytest.mark.slow
def test_real_env_csv_identical_for_n_envs_2_and_5(real_setup, tmp_path):
    from stagejax.rollout import csv as ecsv
    from stagejax.rollout import evaluation

    cfg, scene, pol, prog, prompts, ns = real_setup
    agent = evaluation.Agent(policy_params=evaluation.stack_params([pol]), progress_params=prog,
                             interface=["stage_state"], prompts=prompts, norm_stats=ns)
    texts, recs = [], []
    for n in (2, 5):
        (rec,) = evaluation.evaluate(scene, agent, cfg, tasks=(0, 2), episodes=3, n_envs=n,
                                     log=print)
        rows = ecsv.records_to_rows(rec, arrangement="direct", run=1, train_seed=101)
        texts.append(ecsv.write_rows(tmp_path / f"n{n}.csv", rows).read_text())
        recs.append(rec)
    assert texts[0] == texts[1]
    rec = recs[0]
    # Goal terms in LIBERO's names, consistent with success (read_rows checks that too).
    back = ecsv.read_rows(tmp_path / "n2.csv")
    assert [list(r["goal_terms"]) for r in back[:3]] == [[
        "In(alphabet_soup_1,basket_1_contain_region)",
        "In(tomato_sauce_1,basket_1_contain_region)"]] * 3
    assert list(back[3]["goal_terms"]) == ["Turnon(flat_stove_1)",
                                           "On(moka_pot_1,flat_stove_1_cook_region)"]
    assert all(bool(r["failed_terms"]) == (r["success"] == 0) for r in back)
    assert len(rec) == 6 and rec.task_id.tolist() == [0, 0, 0, 2, 2, 2]
    assert rec.init_state.tolist() == [0, 1, 2, 0, 1, 2]
    assert (rec.steps >= 1).all() and (rec.steps <= cfg.rollout.max_steps).all()
    assert (rec.final_stage >= 1).all() and (rec.final_stage <= rec.num_stages).all()
    assert rec.num_stages.tolist() == [5, 5, 5, 4, 4, 4]
    for i in range(len(rec)):
        adv = rec.advances(i)
        assert len(adv) == rec.final_stage[i] - 1
        assert adv == sorted(adv) and len(set(adv)) == len(adv)
        assert all(a % cfg.rollout.progress_stride == 0 and 16 <= a < rec.steps[i] for a in adv)
        if len(adv) > 1:
            assert min(np.diff(adv)) >= 16  # 15 frames, counted in strides of 8
    assert rec.advance_steps.max() >= 16, "the pointer should move at threshold 0.4"
    p = rec.progress[np.isfinite(rec.progress)]
    assert ((p > 0) & (p < 1)).all()


@pytest.mark.slow
def test_real_env_video_pass_retraces_the_evaluation(real_setup, tmp_path):
    from stagejax.rollout import evaluation, video

    cfg, scene, pol, prog, prompts, ns = real_setup
    agent = evaluation.Agent(policy_params=evaluation.stack_params([pol]), progress_params=prog,
                             interface=["taskctx"], prompts=prompts, norm_stats=ns)
    (rec,) = evaluation.evaluate(scene, agent, cfg, tasks=(2,), episodes=[1, 51], n_envs=2)
    lines = []
    paths = video.save_videos(scene, agent, cfg, rec, tmp_path, which="all", n_envs=2,
                              log=lines.append)
    assert not any("differ" in x for x in lines)
    names = sorted(p.name for p in paths)
    outcome = ["success" if s else "failure" for s in rec.success]
    assert names == [f"taskctx_task2_init01_ep001_{outcome[0]}.mp4",
                     f"taskctx_task2_init01_ep051_{outcome[1]}.mp4"]


@pytest.mark.slow
def test_real_env_records_the_goal_term_that_held(tmp_path):
    """Task 0 with the alphabet soup set by hand into the basket (at LIBERO's
    basket_1_contain_region site, init state 0) and the tomato sauce left on the table: the
    episode fails, and its row says exactly which term held."""
    import dataclasses

    from stagejax import sim
    from stagejax.rollout import csv as ecsv
    from stagejax.rollout import evaluation

    cfg = C.get_preset("smoke")
    scene = sim.build_scene(cfg.sim)
    init = jax.tree_util.tree_map(lambda x: np.asarray(x[:1]), sim.libero_init_states(scene, 0))
    pos = init.slot_pos.copy()
    pos[0, sim.TASKS[0].slot_of("alphabet_soup_1")] = [-0.0021, 0.269, 0.54]  # the site's xy
    init = dataclasses.replace(init, slot_pos=pos)
    # the real goal terms; no cameras (the stub agent holds still, gripper open)
    env = evaluation.make_env(scene, cfg)._replace(observe=lambda s: {})
    agent = loop.AgentFns(lambda o, t, k, key: jnp.zeros((1, 7)).at[:, 6].set(-1.0),
                          lambda o, t, k: jnp.float32(0))
    spec = loop.LoopSpec(action_stride=1, progress_stride=1, max_steps=2, wait_steps=0, k_max=6)
    fn = jax.jit(lambda t, i, k: loop.run_batch(env, agent, spec, jnp.full(10, 5), t, i, k))
    res = jax.tree_util.tree_map(np.asarray, fn(jnp.zeros(1, jnp.int32), init,
                                                jax.random.split(jax.random.key(0), 1)))
    assert res.success.tolist() == [False] and res.steps.tolist() == [2]
    assert res.goal_terms.tolist() == [[True, False, True]]  # soup in, sauce out, pad
    rec = evaluation._records(np.zeros(1, np.int32), np.zeros(1, np.int32), res, 0, cfg)
    (row,) = ecsv.records_to_rows(rec, arrangement="direct", run=1, train_seed=101)
    assert row["goal_terms"] == ("In(alphabet_soup_1,basket_1_contain_region)=1;"
                                 "In(tomato_sauce_1,basket_1_contain_region)=0")
    assert row["failed_terms"] == "In(tomato_sauce_1,basket_1_contain_region)"
