"""Where one env control step's time goes: the rollout's batch timed with parts switched off.

    python benchmarks/sim_profile.py [--envs 500] [--steps 32] [--cameras]
                                     [--variants base no_render ...] [--rounds 2] [--out PATH]

The unit is one control step of the vmapped batch the rollout runs: `env.step` plus the goal
check (`sim.success` with a traced task id, as `rollout.evaluation.make_env` calls it after
every step), and with `--cameras` the observation (both cameras at the preset's resolution,
64x64 for `paper`, + robot state) every 8 control steps (one action chunk). The envs are the
ten tasks round-robin at LIBERO's init row 0, reset once (settled) and shared by every variant.
The step is a jitted vmapped call driven from the host, as benchmarks/sim.py does; the arm
moves (+-0.3 in x on alternate steps).

Each variant switches one part off (`VARIANTS`), in this one process:
- env parts, through `profiled_step(..., off=...)` (this script's `env.step`, composed from
  the step's parts in `stagejax.sim.env` with those named in `off` left out):
  `no_controller` (no IK, arm held), `no_interp` (hand at its end pose for every substep),
  `no_grasp` (no grasp assist, no pinning of unused slots);
- physics, through the model: `no_collision` (MJCF `<flag contact="disable"/>`: no collision
  and no contact rows), `no_constraint` (`<flag constraint="disable"/>`: collision still runs,
  no constraint solve), `solver_it1` (1 solver and 1 line-search iteration); the flags are
  injected by wrapping `stagejax.sim.scene._mjcf` while that variant's scene is built;
- the loop's parts: `no_success` (no goal check), `no_render` (observation without images),
  `no_obs` (no observation at all);
- `physics_only`: every env part, the goal check and the observation off: what is left is
  the first forward kinematics of the arm and the substeps' `mjx.step`.

Parts that change the trajectory (no_controller, no_grasp, no_interp) also change the state
the physics sees, and MJX's CG solver is a while loop that, under vmap, runs until every env
of the batch has converged: their share includes any change of solver iterations.

Per variant: scene build, compile time of the step and of the observation (apart from run
time), then ms per control step and env control steps/s; `share` = 1 - t_variant / t_base,
the part of the base step's time the switched-off part costs. After every variant is
compiled and timed once, `--rounds` rounds visit the variants in turn (background load hits
them alike) and the median is the figure. The JSON (benchmarks/results/sim_profile_<device>.json)
is rewritten after every variant and every round, so a `timeout` loses only the current one.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import re
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from mujoco import mjx  # noqa: E402

from stagejax import sim  # noqa: E402  (imports set the CPU dispatch flag, jax-ml/jax#25861)
from stagejax.config import get_preset  # noqa: E402
from stagejax.errors import ConfigError  # noqa: E402
from stagejax.sim import env, robot, scene as scene_mod  # noqa: E402

CHUNK = 8  # control steps per observation (one executed action chunk)
# Parts of `env.step` that `profiled_step` can leave out to time them.
STEP_PARTS = ("controller", "interpolation", "grasp")

VARIANTS = {
    "base": {},
    "no_render": {"render": False},
    "no_obs": {"observe": False},
    "no_success": {"success": False},
    "no_grasp": {"off": ("grasp",)},
    "no_interp": {"off": ("interpolation",)},
    "no_controller": {"off": ("controller",)},
    "no_collision": {"flags": ("contact",)},
    "no_constraint": {"flags": ("constraint",)},
    "solver_it1": {"sim": {"iterations": 1, "ls_iterations": 1}},
    "physics_only": {"off": STEP_PARTS, "success": False, "observe": False},
}


def device_slug() -> str:
    dev = jax.devices()[0]
    if dev.platform == "cpu":
        return "cpu"
    kind = getattr(dev, "device_kind", str(dev))
    m = re.search(r"([A-Z]\d{2,4}[A-Z]?)", kind)
    return (m.group(1) if m else re.sub(r"\W+", "_", kind)).lower()


def profiled_step(scene, state, action, off: tuple = ()):
    """`env.step` with the STEP_PARTS named in `off` left out: "controller" holds the arm (no
    IK), "interpolation" puts the hand at its end pose for every substep, "grasp" drops the
    grasp assist (and the pinning of unused slots). With `off=()` it is `env.step` itself."""
    bad = [p for p in off if p not in STEP_PARTS]
    if bad:
        raise ConfigError(f"profiled_step off={bad}: choose from {list(STEP_PARTS)}")
    if not off:
        return env.step(scene, state, action)
    m = scene_mod.model_for_task(scene, state.task_id)
    tp = scene_mod.task_params_for(scene, state.task_id)
    a = env.clip_action(action)
    links0 = robot.fk(state.arm_q, tp.robot_base)
    if "controller" in off:
        q_new, links1 = state.arm_q, links0
    else:
        q_new, links1 = env.controller(scene.cfg, tp, state.arm_q, links0, a)
    hand0, hand1 = env.hand_poses(links0, links1)
    g = a[6]
    ctrl = env.finger_ctrl(g)

    def pin(d, hp, hq):
        return d if "grasp" in off else env.pin_slots(scene, tp, state, d, hp, hq)

    if "interpolation" in off:
        d0 = env.set_mocap(scene, state.data, *links1, *hand1).replace(ctrl=ctrl)
        m_end = env.hand_model(scene, m, *hand1)

        def sub(d, _):
            return pin(mjx.step(m_end, d), *hand1), None

        d, _ = jax.lax.scan(sub, d0, jnp.arange(scene.cfg.substeps, dtype=jnp.float32))
    else:
        d = env.substeps(scene, m, state.data, links0, links1, hand0, hand1, ctrl, pin)
    if "grasp" in off:
        return dataclasses.replace(state, data=d, t=state.t + 1, arm_q=q_new, gripper_cmd=g,
                                   attached=jnp.int32(-1))
    return env.grasp_assist(scene, m, tp, state, d, q_new, links1, g)


def build_variant_scene(sim_cfg, flags=()):
    """`sim.build_scene`, with MuJoCo `<flag NAME="disable"/>` for each of `flags`."""
    if not flags:
        return sim.build_scene(sim_cfg)
    orig = scene_mod._mjcf
    tag = "<flag " + " ".join(f'{f}="disable"' for f in flags) + "/>"

    def patched(*a, **k):
        xml = orig(*a, **k)
        head = 'cone="pyramidal"/>'
        if head not in xml:
            raise RuntimeError("sim_profile: scene._mjcf's <option> changed; update the flag injection")
        return xml.replace(head, f'cone="pyramidal">{tag}</option>', 1)

    scene_mod._mjcf = patched
    try:
        return sim.build_scene(sim_cfg)
    finally:
        scene_mod._mjcf = orig


def adapt_state(scene, st):
    """The batched base state on a scene whose mjx.Data has other shapes (no contacts / no
    constraint rows): its fresh data with the base state's positions, velocities, mocap
    poses and controls. `mjx.step` recomputes every derived field from these."""
    n = st.task_id.shape[0]
    d0 = scene.data0
    same = (jax.tree_util.tree_structure(d0) == jax.tree_util.tree_structure(st.data)
            and all(a.shape == b.shape[1:] for a, b in zip(jax.tree_util.tree_leaves(d0),
                                                           jax.tree_util.tree_leaves(st.data))))
    if same:
        return st
    d = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), d0)
    b = st.data
    d = d.replace(qpos=b.qpos, qvel=b.qvel, mocap_pos=b.mocap_pos, mocap_quat=b.mocap_quat,
                  ctrl=b.ctrl, act=b.act, time=b.time)
    return dataclasses.replace(st, data=d)


def make_fns(scene, cam_cfg, spec, cameras):
    off = tuple(spec.get("off", ()))
    check = spec.get("success", True)

    def control(s, a):
        s = profiled_step(scene, s, a, off=off)
        if not check:
            return s, jnp.zeros((), bool)
        terms = env.success(scene, s)
        return s, jnp.stack([terms[f"goal_{k}"] for k in range(env.MAX_TERMS)])

    obs = None
    if cameras and spec.get("observe", True):
        if spec.get("render", True):
            obs = jax.jit(jax.vmap(lambda s: sim.observe(scene, s, cam_cfg)))
        else:
            obs = jax.jit(jax.vmap(lambda s: {"state": env.robot_state(scene, s)}))
    return jax.jit(jax.vmap(control)), obs


def run_steps(control, obs, st, actions, steps):
    for k in range(steps):
        st, goal = control(st, actions[k % 2])
        if obs is not None and (k + 1) % CHUNK == 0:
            o = obs(st)
    jax.block_until_ready((st, goal) if obs is None or steps < CHUNK else (st, goal, o))
    return st


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--envs", type=int, default=500 if jax.default_backend() == "gpu" else 10)
    ap.add_argument("--steps", type=int, default=32, help="timed control steps per variant and round")
    ap.add_argument("--cameras", action="store_true", help="observe (render) every 8 control steps")
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    ap.add_argument("--rounds", type=int, default=2, help="round-robin rounds after the first timing")
    ap.add_argument("--preset", default="paper", help="SimConfig and CameraConfig of this preset")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    names = ["base"] + [v for v in args.variants if v != "base"]
    cfg = get_preset(args.preset)
    n = args.envs
    path = args.out or os.path.join(os.path.dirname(os.path.abspath(__file__)), "results",
                                    f"sim_profile_{device_slug()}.json")
    dev = jax.devices()[0]
    out = {"platform": jax.default_backend(), "device": getattr(dev, "device_kind", str(dev)),
           "jax": jax.__version__, "cpu_count": os.cpu_count(), "preset": args.preset, "n_envs": n,
           "steps": args.steps, "cameras": args.cameras,
           "resolution": cfg.camera.resolution if args.cameras else None,
           "sim": dataclasses.asdict(cfg.sim), "started": time.strftime("%Y-%m-%d %H:%M:%S"),
           "unit": "one vmapped control step (env.step + goal check; observation every 8 steps "
                   "with cameras), host-driven jit calls", "variants": {}}

    def save():
        os.makedirs(os.path.dirname(path), exist_ok=True)
        with open(path + ".tmp", "w") as f:
            json.dump(out, f, indent=1)
        os.replace(path + ".tmp", path)

    t0 = time.time()
    base_scene = sim.build_scene(cfg.sim)
    out["scene_build_s"] = time.time() - t0
    tid = jnp.arange(n) % 10
    rows = [jax.tree_util.tree_map(lambda x: x[0], sim.libero_init_states(base_scene, t)) for t in range(10)]
    init = jax.tree_util.tree_map(lambda *x: jnp.stack(x)[tid], *rows)
    t0 = time.time()
    st0 = jax.block_until_ready(jax.jit(jax.vmap(lambda ti, i: env.reset(base_scene, ti, i)))(tid, init))
    out["reset_compile_and_run_s"] = time.time() - t0
    print(f"scene {out['scene_build_s']:.1f}s, reset (compile + run) {out['reset_compile_and_run_s']:.1f}s "
          f"at {n} envs on {out['device']}", flush=True)
    save()
    a = jnp.zeros((n, 7)).at[:, 0].set(0.3)
    actions = (a, -a)
    steps = max(args.steps, CHUNK) if args.cameras else args.steps
    live = {}
    for name in names:
        spec = VARIANTS[name]
        rec = {"spec": {k: list(v) if isinstance(v, tuple) else v for k, v in spec.items()}}
        t0 = time.time()
        if "flags" in spec or "sim" in spec:
            scene = build_variant_scene(dataclasses.replace(cfg.sim, **spec.get("sim", {})),
                                        spec.get("flags", ()))
            rec["scene_build_s"] = time.time() - t0
        else:
            scene = base_scene
        st = adapt_state(scene, st0)
        control, obs = make_fns(scene, cfg.camera, spec, args.cameras)
        t0 = time.time()
        st = jax.block_until_ready(control(st, a))
        rec["step_compile_s"] = time.time() - t0
        if obs is not None:
            t0 = time.time()
            jax.block_until_ready(obs(st[0]))
            rec["obs_compile_s"] = time.time() - t0
        st = st[0]
        st = run_steps(control, obs, st, actions, CHUNK)  # warm-up (caches, first-run costs)
        t0 = time.time()
        st = run_steps(control, obs, st, actions, steps)
        ms = 1000 * (time.time() - t0) / steps
        rec.update(ms_first=ms, round_ms=[ms], finite=bool(np.isfinite(np.asarray(st.data.qpos)).all()))
        _summarise(out, name, rec, n)
        live[name] = (control, obs, st)
        save()
        print(f"[{time.strftime('%H:%M:%S')}] {name:14s} compile step {rec['step_compile_s']:6.1f}s"
              + (f" obs {rec['obs_compile_s']:5.1f}s" if "obs_compile_s" in rec else " " * 15)
              + f" | {ms:8.2f} ms/step {1000 * n / ms:10.1f} env steps/s"
              + (f" share {out['variants'][name]['share']:+.2f}" if name != "base" else ""), flush=True)
    for rnd in range(args.rounds):
        for name, (control, obs, st) in live.items():
            t0 = time.time()
            st = run_steps(control, obs, st, actions, steps)
            out["variants"][name]["round_ms"].append(1000 * (time.time() - t0) / steps)
            live[name] = (control, obs, st)
        for name in live:
            _summarise(out, name, out["variants"][name], n)
        out["rounds_done"] = rnd + 1
        save()
    out["finished"] = time.strftime("%Y-%m-%d %H:%M:%S")
    out["loadavg_end"] = os.getloadavg()
    save()
    print(f"\n{out['device']}, {n} envs, {steps} control steps x {1 + args.rounds} rounds (median), "
          f"cameras {'every 8 steps, %dx%d' % (cfg.camera.resolution, cfg.camera.resolution) if args.cameras else 'off'}")
    print(f"| variant | compile step / obs (s) | ms per control step | env steps/s | share of base |")
    print("|---|---:|---:|---:|---:|")
    for name in live:
        r = out["variants"][name]
        c = f"{r['step_compile_s']:.1f}" + (f" / {r['obs_compile_s']:.1f}" if "obs_compile_s" in r else "")
        print(f"| {name} | {c} | {r['ms_per_control_step']:.2f} | {r['env_steps_per_s']:,.0f} | "
              f"{'' if name == 'base' else '%.2f' % r['share']} |")
    print("wrote", path)
    return out


def _summarise(out, name, rec, n):
    ms = float(np.median(rec["round_ms"]))
    rec.update(ms_per_control_step=ms, env_steps_per_s=1000 * n / ms)
    out["variants"][name] = rec
    base = out["variants"].get("base")
    if base is not None:
        rec["share"] = 1.0 - ms / base["ms_per_control_step"]
        rec["speedup_vs_base"] = base["ms_per_control_step"] / ms


if __name__ == "__main__":
    main()
