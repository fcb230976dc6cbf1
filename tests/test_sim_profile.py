"""benchmarks/sim_profile.py: its switches really switch parts off, and the script runs."""

import json

import mujoco
import numpy as np
import pytest

from stagejax.config import SimConfig
from stagejax.errors import ConfigError
from tests.bench_loader import load_benchmark

prof = load_benchmark("sim_profile")


def test_flag_injection_disables_contacts_and_constraints():
    base = prof.build_variant_scene(SimConfig())
    no_con = prof.build_variant_scene(SimConfig(), ("contact",))
    no_efc = prof.build_variant_scene(SimConfig(), ("constraint",))
    dis = mujoco.mjtDisableBit
    assert base.mj_model.opt.disableflags == 0
    assert no_con.mj_model.opt.disableflags & dis.mjDSBL_CONTACT
    assert no_efc.mj_model.opt.disableflags & dis.mjDSBL_CONSTRAINT
    # MJX sizes its contact and constraint arrays from the model: the flags empty them
    assert base.data0._impl.ncon > 0 and base.data0._impl.nefc > 0
    assert no_con.data0._impl.ncon == 0
    assert no_efc.data0._impl.nefc == 0 and no_efc.data0._impl.ncon > 0
    # the wrapper is gone again: a later scene is the default one
    assert prof.scene_mod._mjcf.__name__ == "_mjcf"


def test_unknown_step_part_is_refused_before_tracing():
    with pytest.raises(ConfigError, match="bogus"):
        prof.profiled_step(None, None, None, off=("bogus",))


@pytest.mark.slow
def test_profile_runs_at_two_envs(tmp_path):
    """Reset + 2 step compiles: 2.3 CPU-minutes (8 wall minutes with the 2 cores shared)."""
    out = tmp_path / "p.json"
    res = prof.main(["--envs", "2", "--steps", "2", "--rounds", "1", "--variants", "base",
                     "no_controller", "--out", str(out)])
    saved = json.loads(out.read_text())
    assert saved["n_envs"] == 2 and set(saved["variants"]) == {"base", "no_controller"}
    for name, r in saved["variants"].items():
        assert r["finite"] and r["step_compile_s"] > 0 and len(r["round_ms"]) == 2
        assert np.isclose(r["env_steps_per_s"], 2000 / r["ms_per_control_step"])
    nc = saved["variants"]["no_controller"]
    assert np.isclose(nc["share"], 1 - nc["ms_per_control_step"] / saved["variants"]["base"]["ms_per_control_step"])
    assert res["variants"].keys() == saved["variants"].keys()
