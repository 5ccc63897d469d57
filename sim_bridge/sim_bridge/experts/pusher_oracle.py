"""Upper bounds on what a Pusher-v5 controller can do: the wrist's fork as a kinematic body.

The fork's three capsules (the only arm geoms that touch the object in pusher_v5.xml) are put on
a mocap body, which MuJoCo moves exactly where it is told (infinite mass, no torque limit, no
joint limits, no tracking error), with pusher_v5.xml's object, table, defaults and options
unchanged. The fork is held at a fixed offset from the object's centre from the first physics
step on: the object is pushed as hard as that contact arrangement can push it, for the whole
episode. Arrangements: one capsule, an inner corner of the fork's U (two contacts at right
angles), a knuckle (the bar's end, where the bar's and a prong's end spheres coincide: two
contacts of one depth and one normal, whose forces add up). The object's travel in the
episode's 5 s (or what is left of them after an approach) bounds any controller's that uses
that arrangement; against the seeds' starting distances it bounds the success rate.

    python -m sim_bridge.experts.pusher_oracle [--first-seed 1000] [--seeds 100]
"""

from __future__ import annotations

import argparse

import mujoco
import numpy as np

from ..tasks.base import gymnasium_asset
from ..tasks.pusher import Pusher

FORK = """
<body name="fork" mocap="true" pos="0 -0.5 -0.26">
  <geom type="capsule" fromto="0 -0.1 0. 0.0 +0.1 0" size="0.02" contype="1" conaffinity="1"/>
  <geom type="capsule" fromto="0 -0.1 0. 0.1 -0.1 0" size="0.02" contype="1" conaffinity="1"/>
  <geom type="capsule" fromto="0 +0.1 0. 0.1 +0.1 0." size="0.02" contype="1" conaffinity="1"/>
</body>
"""


def oracle_model() -> mujoco.MjModel:
    """pusher_v5.xml with the arm replaced by its fork on a mocap body (the object, the table,
    the defaults, the timestep and the solver untouched)."""
    spec = mujoco.MjSpec.from_file(str(gymnasium_asset("pusher_v5.xml")))
    arm = spec.body("r_shoulder_pan_link")
    spec.delete(arm)
    for act in list(spec.actuators):
        spec.delete(act)
    fork = mujoco.MjSpec.from_string(f"<mujoco><worldbody>{FORK}</worldbody></mujoco>")
    frame = spec.worldbody.add_frame()
    frame.attach_body(fork.body("fork"), "oracle-", "")
    return spec.compile()


def travel(model: mujoco.MjModel, offset: np.ndarray, yaw: float, z: float, seconds: float) -> np.ndarray:
    """The object's distance from its start after each physics step, the fork held with the
    object's centre at `offset` in the fork's frame (fork yawed by `yaw`, its capsules at z)."""
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    obj = model.body("object").id
    c, s = np.cos(yaw), np.sin(yaw)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, rot.reshape(-1))
    data.mocap_quat[0] = quat
    start = data.xpos[obj][:2].copy()
    out = np.zeros(int(round(seconds / model.opt.timestep)))
    for i in range(len(out)):
        centre = data.xpos[obj]
        data.mocap_pos[0] = np.array([centre[0], centre[1], z]) - rot @ offset
        mujoco.mj_step(model, data)
        out[i] = float(np.linalg.norm(data.xpos[obj][:2] - start))
    return out


def knuckle_offset(rho: float) -> np.ndarray:
    """The object's centre in the fork's frame with the +y knuckle (the bar's end, where the
    +y prong starts: both capsules end in the same sphere there) `rho` from the object's axis
    behind it, along the knuckle's outward bisector (-1, 1)/sqrt(2): overlap 0.07 - rho."""
    return np.array([-rho, 0.1 * np.sqrt(2) + rho, 0.0]) / np.sqrt(2)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--first-seed", type=int, default=1000)
    p.add_argument("--seeds", type=int, default=100)
    args = p.parse_args(argv)
    model = oracle_model()
    task = Pusher()
    episode = task.max_steps * task.dt
    need = []
    for seed in range(args.first_seed, args.first_seed + args.seeds):
        task.reset(seed)
        need.append(task.distance() - task.success_radius)
    needed = np.array(need)
    print(f"seeds {args.first_seed}-{args.first_seed + args.seeds - 1}: travel needed (start distance - "
          f"{task.success_radius} m): median {np.median(needed):.3f} m, max {needed.max():.3f} m")
    print("arrangement                 | overlap | speed (m/s) | travel 5 s | "
          "seeds within reach with an approach of 0 / 0.5 / 1.0 / 1.5 s")
    dt = model.opt.timestep
    for name, z, cases in (
        ("one capsule (bar), z -0.26", -0.26, [0.03, 0.02]),
        ("one capsule (bar), z -0.275", -0.275, [0.02, 0.012, 0.005]),
        ("corner (bar + prong), z -0.26", -0.26, [0.03, 0.02]),
        ("corner (bar + prong), z -0.275", -0.275, [0.02, 0.012, 0.005]),
        ("knuckle (bar's end), z -0.275", -0.275, [0.02, 0.012, 0.005]),
        ("knuckle (bar's end), z -0.26", -0.26, [0.02, 0.012]),
    ):
        for s in cases:
            if name.startswith("corner"):
                off, yaw = np.array([s, 0.1 - s, 0.0]), np.pi / 4
            elif name.startswith("knuckle"):
                off, yaw = knuckle_offset(s), 0.3
            else:
                off, yaw = np.array([s, 0.0, 0.0]), 0.0
            tr = travel(model, off, yaw, z, episode)
            speed = (tr[-1] - tr[len(tr) // 2]) / (episode / 2)
            reach = []
            for approach in (0.0, 0.5, 1.0, 1.5):
                k = int(round((episode - approach) / dt)) - 1
                reach.append(int((needed <= tr[k]).sum()))
            print(f"{name:<27} | {0.07 - s:.3f}   | {speed:.4f}      | {tr[-1]:.3f} m    | "
                  + " / ".join(str(r) for r in reach) + f" of {len(needed)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
