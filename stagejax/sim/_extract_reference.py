"""Host tool: copy the facts the replica needs from shared/libero10/ into the package.

Run once: `python -m stagejax.sim._extract_reference /work/shared/libero10`. The package then
works on a fresh machine without the shared kit (the kit stays the source of truth).
"""

import json
import os
import sys

from stagejax._host import atomic_write_text


# per site: world pose at init state 0 (xmat: region boxes follow the site's own rotation) and
# the pose in its own LIBERO body (local_*: tests cross-check the replica's local rotation);
# the world quat is dropped, it repeats xmat
_SITE_KEYS = ("name", "pos", "size", "type", "body", "xmat", "local_pos", "local_quat")


def _site(site: dict) -> dict:
    missing = [k for k in _SITE_KEYS if k not in site]
    if missing:
        raise KeyError(f"reference.json site {site.get('name')!r} lacks {missing}; use a kit that has site xmat/local_*")
    return {k: site[k] for k in _SITE_KEYS}


def main(kit: str) -> None:
    ref = json.load(open(os.path.join(kit, "reference.json")))
    panda = json.load(open(os.path.join(kit, "panda.json")))
    tasks = []
    for t in ref["tasks"]:
        tasks.append({
            "index": t["index"], "name": t["name"], "language": t["language"], "bddl": t["bddl"],
            "bodies": [b for b in t["bodies"] if not b["body"].startswith(("robot0", "gripper0", "mount0"))],
            "robot_base": next(b for b in t["bodies"] if b["body"] == "robot0_base"),
            "joints": t["joints"], "sites": [_site(s) for s in t["sites"]],
            "cameras": [c for c in t["cameras"] if c["name"] in ("agentview", "robot0_eye_in_hand")],
            "init_states": t["init_states"], "eef_site_pos_at_init0": t["eef_site_pos_at_init0"],
        })
    p = panda["KITCHEN_SCENE3"]
    robot = {
        "bodies": [{k: b[k] for k in ("name", "parent", "pos", "quat", "joints", "cameras")}
                   | {"pad_geoms": [g for g in b["geoms"] if g["type"] == "box"]}
                   for b in p["bodies"]],
        "init_qpos": p["init_qpos"], "controller": p["controller"], "actuators": p["actuators"],
    }
    out = os.path.join(os.path.dirname(__file__), "data", "libero10.json")
    atomic_write_text(out, json.dumps({"source": ref["source"], "tasks": tasks, "panda": robot}))
    print("wrote", out, os.path.getsize(out))


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "/work/shared/libero10")
