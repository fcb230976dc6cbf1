"""Contract: data.demos — recorded demos, discards, files, annotations, resume.

The pipeline is tested against a tiny pure-JAX stand-in for the sim and the experts (a point
that visits one waypoint per stage), whose facts are known exactly: init states with x > 0.03
are stuck (the expert never finishes), every stage takes a known path. The real-sim `smoke`
run is the slow test at the end.
"""

import dataclasses
import json
import os
import types
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from stagejax.config import get_preset, override
from stagejax.data import annotations as A
from stagejax.data import dataset as D
from stagejax.data import demos
from stagejax.data.stages import NUM_STAGES, STAGE_PHRASES
from stagejax.sim import Observation

from test_annotations import LIBERO10

STUCK_X = 0.03


# ----------------------------------------------------------------------------- stand-ins
class FakeInit(NamedTuple):
    p0: jax.Array  # f32[2]


@jax.tree_util.register_dataclass
@dataclasses.dataclass
class FakeEnv:
    p: jax.Array
    t: jax.Array
    task_id: jax.Array
    reached: jax.Array
    stuck: jax.Array


def _waypoints(task_id):
    k = jnp.arange(1, 7, dtype=jnp.float32)
    return jnp.stack([0.04 * k, 0.01 * task_id + 0.0 * k], -1)  # (6, 2)


def _make_fake_sim():
    sim = types.SimpleNamespace()
    sim.TASKS = tuple(types.SimpleNamespace(language=s) for s in LIBERO10)

    def reset(scene, task_id, init):
        return FakeEnv(p=init.p0, t=jnp.int32(0), task_id=jnp.asarray(task_id, jnp.int32),
                       reached=jnp.bool_(False), stuck=init.p0[0] > STUCK_X)

    def step(scene, st, action):
        p = st.p + jnp.where(st.stuck, 0.0, 0.05 * action[:2])
        goal = _waypoints(st.task_id)[jnp.asarray(NUM_STAGES)[st.task_id] - 2]
        return FakeEnv(p=p, t=st.t + 1, task_id=st.task_id,
                       reached=st.reached | (jnp.linalg.norm(p - goal) < 0.01), stuck=st.stuck)

    sim.reset, sim.step = reset, step
    sim.robot_state = lambda scene, st: jnp.concatenate([st.p, jnp.zeros(4), jnp.full(2, 0.04)])
    sim.privileged = lambda scene, st: st.p
    sim.success = lambda scene, st: {"success": st.reached}

    def observe(scene, st, cam_cfg):
        r = cam_cfg.resolution
        v = jnp.clip(st.p[0] * 1000, 0, 255).astype(jnp.uint8)
        img = jnp.broadcast_to(v, (len(cam_cfg.cameras), r, r, 3))
        return Observation(images=img, state=sim.robot_state(scene, st))

    sim.observe = observe
    sim.sample_init_states = lambda scene, key, task_id, n: FakeInit(jnp.stack([  # row i: fold_in(key, i)
        jax.random.uniform(jax.random.fold_in(key, i), (2,), minval=-0.05, maxval=0.05)
        for i in range(n)]))
    lib = np.stack([np.linspace(-0.02, 0.04, 50), np.zeros(50)], -1).astype(np.float32)
    sim.libero_init_states = lambda scene, task_id: FakeInit(jnp.asarray(lib))
    return sim


class FakeExpert(NamedTuple):
    k: jax.Array
    speed: jax.Array
    done: jax.Array


def _make_fake_experts():
    ex = types.SimpleNamespace()
    ex.init = lambda plans, task_id, key, priv, params=None: FakeExpert(
        jnp.int32(1), jax.random.uniform(key, (), minval=0.2, maxval=0.4), jnp.bool_(False))

    def act(plans, task_id, st, priv, rs):
        target = _waypoints(task_id)[st.k - 1]
        err = target - priv
        a2 = jnp.clip(err / 0.05, -st.speed, st.speed)
        action = jnp.concatenate([a2, jnp.zeros(4), jnp.ones(1)]).astype(jnp.float32)
        nxt = jnp.where(jnp.linalg.norm(err) < 0.006, st.k + 1, st.k)
        done = st.done | (nxt > jnp.asarray(NUM_STAGES)[task_id])
        return action, FakeExpert(jnp.minimum(nxt, jnp.asarray(NUM_STAGES)[task_id]), st.speed, done), st.k, done

    ex.act = act
    return ex


def _cfg(demos_generated=3, eval_episodes=4):
    cfg = get_preset("smoke")
    return dataclasses.replace(cfg, data=dataclasses.replace(
        cfg.data, demos_generated=demos_generated, demos_per_task=2,
        expert_eval_episodes=eval_episodes, max_demo_steps=120))


def _recorder(cfg):
    return demos.Recorder(cfg, scene=object(), plans={}, sim=_make_fake_sim(),
                          experts=_make_fake_experts())


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    cfg = _cfg()
    out = tmp_path_factory.mktemp("demos")
    logs = []
    summary = demos.generate_demos(cfg, out, tasks=[5, 9], recorder=_recorder(cfg), log=logs.append)
    return cfg, out, summary, logs


def _stuck(p0):
    return p0[0] > STUCK_X


def test_files_follow_the_contract(generated):
    cfg, out, summary, logs = generated
    for name in ("task5.npz", "task9.npz", "manifest.json", "summary.json", "annotations.json",
                 "norm_stats.json", "videos/task5.mp4", "videos/task9.mp4"):
        assert (out / name).exists(), name
    with np.load(out / "task9.npz") as f:
        assert f["images"].dtype == np.uint8 and f["images"].shape[1:] == (2, 16, 16, 3)
        assert f["state"].shape[1] == 8 and f["action"].shape[1] == 7
        n = f["episode_length"]
        assert len(n) == 3 and f["state"].shape[0] == n.sum() == f["stage"].shape[0]
        np.testing.assert_array_equal(f["episode_start"], np.concatenate([[0], np.cumsum(n)[:-1]]))
        assert np.all(n <= cfg.data.max_demo_steps)
        # each demo ends at the expert's retract (stage K) and visits stages 1..K in order
        for s, m in zip(f["episode_start"], n):
            seq = f["stage"][s:s + m]
            runs = seq[np.concatenate([[0], np.flatnonzero(np.diff(seq)) + 1])]
            np.testing.assert_array_equal(runs, np.arange(1, NUM_STAGES[9] + 1))
            assert not _stuck(f["state"][s, :2])
    man = json.loads((out / "manifest.json").read_text())
    assert man["config_hash"] == demos.demo_config_hash(cfg)
    assert {"jax", "mujoco"} <= set(man["versions"])
    assert man["tasks"]["9"]["lengths"] == n.tolist()
    assert [r["task_id"] for r in summary] == [5, 9]
    assert set(summary[0]) == {"task_id", "task", "expert_success_sampled",
                               "expert_success_libero_init", "mean_length", "discarded"}
    assert summary[0]["task"] == LIBERO10[5]
    assert any("ETA" in line for line in logs) and any("env-steps/s" in line for line in logs)
    import cv2

    cap, frames = cv2.VideoCapture(str(out / "videos" / "task9.mp4")), 0
    while cap.read()[0]:
        frames += 1
    assert frames == n[0]  # the first demo, every frame


def test_a_damaged_manifest_is_started_over(generated, tmp_path):
    """An unfinished build whose manifest.json is damaged makes its tasks again (the demos
    are deterministic: the same bytes), saying so, rather than stopping."""
    import shutil

    cfg, out, _, _ = generated
    again = tmp_path / "again"
    shutil.copytree(out, again)
    (again / "manifest.json").write_text('{"config_hash": ')
    (again / "task5.npz").unlink()
    logs = []
    demos.generate_demos(cfg, again, tasks=[5], recorder=_recorder(cfg), log=logs.append,
                         videos=False)
    assert any("manifest.json: not valid JSON" in line and "starting the manifest over" in line
               for line in logs), logs
    assert (again / "task5.npz").read_bytes() == (out / "task5.npz").read_bytes()
    assert json.loads((again / "manifest.json").read_text())["config_hash"] == \
        demos.demo_config_hash(cfg)


def test_failures_are_discarded_and_counted(generated):
    cfg, out, summary, _ = generated
    task_key = jax.random.fold_in(demos.demo_key(cfg), 9)
    man = json.loads((out / "manifest.json").read_text())["tasks"]["9"]
    # recompute which sampled init states are stuck, from the same per-episode keys
    p0 = np.asarray(demos.sampled_inits(_make_fake_sim(), None, task_key, 9, 0,
                                        man["attempted"] + 8).p0)
    stuck = [bool(_stuck(x)) for x in p0]
    good = np.flatnonzero(~np.asarray(stuck))[:3]
    with np.load(out / "task9.npz") as f:
        np.testing.assert_array_equal(f["init_index"], good)
        np.testing.assert_allclose(f["state"][f["episode_start"], :2], p0[good], atol=1e-6)
    assert man["discarded"] == int(good[-1] + 1 - 3) == sum(stuck[:good[-1] + 1])
    # LIBERO stand-in states: x = linspace(-0.02, 0.04, 50); the first 4 are all below 0.03
    assert summary[1]["expert_success_libero_init"] == 1.0
    n_ev = cfg.data.expert_eval_episodes
    assert summary[1]["expert_success_sampled"] == pytest.approx(1 - np.mean(stuck[:n_ev]))


# The study set's stage of each fine stage (1..6) of task 9, by hand: its six expert phases
# are six stages (pick, place, withdraw, move behind the door, push it, retract).
STUDY_OF_FINE_9 = {1: 1, 2: 2, 3: 3, 4: 4, 5: 5, 6: 6}


def test_annotations_and_dataset_from_generated_demos(generated):
    cfg, out, _, _ = generated
    assert cfg.data.annotations == "study"
    ann = A.load(out / "annotations.json")
    assert ann.fps == cfg.sim.control_hz and ann.task_ids == (5, 9) and ann.set_name == "study"
    t9 = ann.task(9)
    assert t9.phrases == ("Pick up the yellow and white mug", "Place the mug in the microwave",
                          "Withdraw the gripper from the microwave",
                          "Move behind the microwave door", "Push the microwave door closed",
                          "Retract arms") and t9.task == LIBERO10[9]
    with np.load(out / "task9.npz") as f:
        for d in t9.demos:
            s, n = f["episode_start"][d.demo], f["episode_length"][d.demo]
            k, c = A.frame_stages(d.stages, int(n))
            # the file keeps the expert's fine stage; the annotation groups it
            np.testing.assert_array_equal(c, [STUDY_OF_FINE_9[int(x)] for x in f["stage"][s:s + n]])
            np.testing.assert_array_equal(k, c)
            fine = f["stage"][s:s + n]
            # the push-the-door stage spans fine stage 5
            assert (d.stages[4].begin, d.stages[4].end) == (int(np.argmax(fine == 5)),
                                                            int(np.argmax(fine == 6)))
    ds, ns = D.load_dataset(out, demos_per_task=cfg.data.demos_per_task)
    assert ds.num_frames == sum(sum(t.demo(i).length for i in range(2)) for t in ann.tasks)
    # norm stats are over the first demos_per_task demos only
    with np.load(out / "task5.npz") as f5, np.load(out / "task9.npz") as f9:
        end5 = f5["episode_start"][1] + f5["episode_length"][1]
        end9 = f9["episode_start"][1] + f9["episode_length"][1]
        st = np.concatenate([f5["state"][:end5], f9["state"][:end9]])
    np.testing.assert_allclose(np.asarray(ns.state_min), st.min(0))


def test_the_fine_set_annotates_the_same_demo_files(generated, tmp_path):
    """`data.annotations = "fine"`: annotations.json from the same recorded fine stages."""
    import shutil

    cfg, out, _, _ = generated
    fine_cfg = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, annotations="fine"))
    for name in ("task5.npz", "task9.npz"):
        shutil.copy(out / name, tmp_path / name)
    manifest = json.loads((out / "manifest.json").read_text())
    demos.finalize(fine_cfg, tmp_path, [5, 9], manifest, log=lambda s: None, videos=False,
                   sim=_make_fake_sim())
    fine, study = A.load(tmp_path / "annotations.json"), A.load(out / "annotations.json")
    assert fine.set_name == "fine" and fine.task(9).phrases == STAGE_PHRASES[9]
    assert json.loads((tmp_path / "manifest.json").read_text())["annotations"] == "fine"
    with np.load(out / "task9.npz") as f:
        s, n = int(f["episode_start"][0]), int(f["episode_length"][0])
        _, c = A.frame_stages(fine.task(9).demo(0).stages, n)
        np.testing.assert_array_equal(c, f["stage"][s:s + n])
    with np.load(out / "task5.npz") as f:
        s, n = int(f["episode_start"][0]), int(f["episode_length"][0])
        fine_stage = f["stage"][s:s + n]
    # progress targets: the fine set restarts at every fine boundary, the study set only at
    # its own (task 5: the first frame of fine stage 2, the book's place, is mid-way through
    # the study's stage 1, pick + place; task 9 is split alike in both sets)
    ds_f, _ = D.load_dataset(tmp_path, demos_per_task=cfg.data.demos_per_task, tasks=[5])
    ds_s, _ = D.load_dataset(out, demos_per_task=cfg.data.demos_per_task, tasks=[5])
    t = int(np.argmax(fine_stage == 2))
    b, e = 0, int(np.argmax(fine_stage == 3))
    assert float(ds_f.progress[t]) == 0.0
    assert float(ds_s.progress[t]) == pytest.approx((t - b) / (e - b))
    assert int(ds_f.stage[t]) == 2 and int(ds_s.stage[t]) == 1


def test_resume_skips_complete_tasks(generated):
    cfg, out, summary, _ = generated
    before = os.stat(out / "task5.npz").st_mtime_ns
    logs = []
    again = demos.generate_demos(cfg, out, tasks=[5, 9], recorder=_recorder(cfg), log=logs.append)
    assert os.stat(out / "task5.npz").st_mtime_ns == before
    assert sum("skipped" in line for line in logs) == 2
    assert again == summary
    other = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, demo_seed=5))
    with pytest.raises(Exception, match="another config"):
        demos.generate_demos(other, out, tasks=[5], recorder=_recorder(other), log=logs.append)
    # the experts' pace is part of the demos' config: another pace rebuilds them
    paced = override(cfg, ["data.expert_speed_range=0.3,0.4"])
    assert paced.data.expert_speed_range == (0.3, 0.4)
    with pytest.raises(Exception, match="another config"):
        demos.generate_demos(paced, out, tasks=[5], recorder=_recorder(paced), log=logs.append)


def test_demos_do_not_depend_on_the_batch_size(generated, tmp_path):
    cfg, out, _, _ = generated
    cfg2 = _cfg(eval_episodes=6)  # another batch size (9 envs instead of 7)
    assert demos.batch_size(cfg2) != demos.batch_size(cfg)
    demos.generate_demos(cfg2, tmp_path, tasks=[5], recorder=_recorder(cfg2), log=lambda s: None,
                         videos=False)
    with np.load(out / "task5.npz") as a, np.load(tmp_path / "task5.npz") as b:
        for k in ("state", "action", "stage", "episode_length", "init_index"):
            np.testing.assert_array_equal(a[k], b[k])


def test_episode_outcomes_reference():
    done = np.array([[0, 0, 1, 1], [0, 0, 0, 0], [0, 1, 1, 1], [0, 0, 0, 1]], bool)
    success = np.array([[0, 0, 1, 1], [1, 1, 1, 1], [0, 0, 1, 1], [0, 1, 0, 0]], bool)
    keep, length, solved = demos.episode_outcomes(done, success, 4)
    # 2nd: never done; 3rd: done before success; 4th: the goal held in passing before the
    # expert was done (LIBERO's first success ends the episode): kept
    np.testing.assert_array_equal(keep, [True, False, False, True])
    np.testing.assert_array_equal(length[[0, 2, 3]], [3, 2, 4])
    np.testing.assert_array_equal(solved, [True, True, True, True])  # goal held at some step
    keep, length, solved = demos.episode_outcomes(done, success, 2)  # cut at 2 steps
    np.testing.assert_array_equal(keep, [False, False, False, False])
    np.testing.assert_array_equal(solved, [False, True, False, True])
    assert not demos.stage_sequence_ok(np.array([1, 1, 2, 1, 3]), 5)  # revisits stage 1
    assert not demos.stage_sequence_ok(np.array([1, 1, 3]), 5)  # skips stage 2
    assert demos.stage_sequence_ok(np.array([1, 2, 2, 3]), 5)
    # every fine stage once, but the study's "Place the alphabet soup" (fine 1, 2) is split
    # by the tomato sauce's: kept demos must be valid under every annotation set
    assert not demos.stage_sequence_ok(np.array([1, 3, 4, 2, 5]), 0)
    assert demos.stage_sequence_ok(np.array([3, 4, 1, 2, 5]), 0)  # swapped subgoals are fine


@pytest.mark.slow
def test_smoke_preset_demos_on_the_real_sim(tmp_path):
    sim = pytest.importorskip("stagejax.sim")
    if not hasattr(sim, "build_scene"):
        pytest.skip("sim not built yet")
    cfg = get_preset("smoke")
    summary = demos.generate_demos(cfg, tmp_path)
    assert len(summary) == 10
    A.load(tmp_path / "annotations.json")
    D.load_dataset(tmp_path, demos_per_task=cfg.data.demos_per_task)


# ----------------------------------------------------------------------------- pretraining corpus
def test_pretrain_corpus_is_single_stage_subtasks(generated, tmp_path):
    from stagejax.data import pretrain_corpus as P

    cfg, demos_out, _, _ = generated
    cfg = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, pretrain_demos_per_stage=2))
    info = P.build_corpus(cfg, tmp_path, tasks=[5, 9], recorder=_recorder(cfg), log=lambda s: None)
    assert info["episodes"] == 2 * (NUM_STAGES[5] + NUM_STAGES[9])
    meta = json.loads((tmp_path / "corpus.json").read_text())
    instr = meta["instructions"]
    # own instructions: templated sub-task prompts, never a LIBERO-10 instruction or a
    # stage phrase (the whole vocabulary's disjointness: tests/test_pretrain_corpus.py)
    assert set(instr) <= set(P.corpus_prompts([5, 9]))
    assert not {i.lower() for i in instr} & ({p.lower() for t in STAGE_PHRASES for p in t}
                                            | set(LIBERO10))
    per = {}
    for r in meta["episodes"]:
        per[(r["task_id"], r["stage"])] = per.get((r["task_id"], r["stage"]), 0) + 1
        # the template's sentence, alone or with a context clause before or after it
        sentence = P.stage_sentences(r["task_id"], r["stage"])[r["template"]]
        text = instr[r["instruction_id"]]
        assert text == sentence or text.startswith(sentence + ". ") or text.endswith(". " + sentence)
        assert r["layout"] == r["task_id"] and r["name"] == f"study task {r['task_id']}"
        assert instr[r["instruction_id"]] == P.episode_prompts(
            cfg.data.corpus_seed, r["task_id"], [r["source_demo"]], [r["stage"]])[0]
    assert any("book" in i for i in instr) and any("microwave door" in i for i in instr)
    assert set(per.values()) == {2} and len(per) == NUM_STAGES[5] + NUM_STAGES[9]
    with np.load(tmp_path / "task9.npz") as f, np.load(demos_out / "task9.npz") as d:
        for s, n, k in zip(f["episode_start"], f["episode_length"], f["segment_stage"]):
            assert np.all(f["stage"][s:s + n] == k)  # one stage per episode
        # fresh init states: no corpus source demo starts where a fine-tuning demo starts
        firsts = f["state"][f["episode_start"][f["segment_stage"] == 1]]
        for x in firsts:
            assert not np.any(np.all(np.isclose(d["state"][d["episode_start"]], x), axis=1))
    corpus = P.load_corpus(tmp_path)
    ds = corpus.dataset
    assert corpus.instructions == tuple(instr) and len(corpus.phrases) == len(instr)
    assert np.all(np.asarray(ds.stage) == 1) and np.all(np.asarray(ds.phrase_stage) == 1)
    starts = np.flatnonzero(np.diff(np.concatenate([[-1], np.asarray(ds.episode_end)])))
    assert len(starts) == info["episodes"]
    np.testing.assert_array_equal(np.asarray(ds.progress)[starts], 0.0)
    assert np.asarray(ds.prompt_id).max() == len(instr) - 1


def test_demos_and_corpus_share_one_compiled_program(tmp_path):
    """The corpus records in the demos' batch shape, so one recorder compiles its start and
    chunk programs once for both steps (each used to compile its own)."""
    from stagejax.data import pretrain_corpus as P

    cfg = _cfg()
    cfg = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, pretrain_demos_per_stage=1))
    rec = _recorder(cfg)
    sizes = []
    run = rec.run
    rec.run = lambda task_ids, *a, **kw: sizes.append(len(task_ids)) or run(task_ids, *a, **kw)
    demos.generate_demos(cfg, tmp_path / "demos", tasks=[5, 9], recorder=rec, log=lambda s: None)
    P.build_corpus(cfg, tmp_path / "corpus", tasks=[5, 9], recorder=rec, log=lambda s: None)
    assert len(sizes) >= 4 and set(sizes) == {demos.batch_size(cfg)}
    assert rec._chunk._cache_size() == 1 and rec._start._cache_size() == 1


def test_runner_gives_the_demos_and_the_corpus_one_recorder(tmp_path, monkeypatch):
    from stagejax.data import pretrain_corpus as P
    from stagejax.experiment import jobs, runner

    seen, made = [], []
    monkeypatch.setattr(demos, "Recorder", lambda cfg, scene=None: made.append(1) or object())
    monkeypatch.setattr(jobs.Sources, "scene", lambda self: None)
    monkeypatch.setattr(demos, "generate_demos",
                        lambda cfg, folder, tasks, log, recorder: seen.append(recorder))
    monkeypatch.setattr(P, "build_corpus",
                        lambda cfg, tmp, log, recorder: seen.append(recorder) or {})
    r = runner.Runner(get_preset("smoke"), runner.RunOptions(out=tmp_path))
    r.make("demos")
    r.make("corpus")
    assert len(seen) == 2 and seen[0] is seen[1] and made == [1]
