"""Local workaround (debug only): MJX places children of a mocap body from body_pos, so the
fingers never follow the mocap hand. Copy the hand's mocap pose into body_pos before each step."""
import types, mujoco
from mujoco import mjx as _mjx
from stagejax.sim import env as _env

_HAND = {}

def install(scene):
    m = scene.mj_model
    hb = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "hand")
    mid = int(m.body_mocapid[hb])
    def fix(mm, d):
        return mm.replace(body_pos=mm.body_pos.at[hb].set(d.mocap_pos[mid]),
                          body_quat=mm.body_quat.at[hb].set(d.mocap_quat[mid]))
    shim = types.SimpleNamespace(step=lambda mm, d: _mjx.step(fix(mm, d), d),
                                 forward=lambda mm, d: _mjx.forward(fix(mm, d), d),
                                 Data=_mjx.Data, make_data=_mjx.make_data, put_model=_mjx.put_model)
    _env.mjx = shim
