"""Reacher expert: closed-form 2-link inverse kinematics, then a torque-capped joint PD.

From the observation alone: the joint angles (atan2 of their sin, cos), the joint velocities and
the target position. Of the two IK solutions (elbow up / down) the one nearer the current joints
is taken; the PD `u = clip(kp (q* - q) - kd qd, +-u_max)` tracks it. Capping the torque well
below the actuator's 1.0 pays because Reacher's reward charges |u|^2 every step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

L1, L2 = 0.1, 0.11  # link lengths in reacher.xml (shoulder-elbow, elbow-fingertip)


def wrap(angle: np.ndarray | float) -> np.ndarray | float:
    """Angle difference wrapped into [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi


def ik_solutions(x: float, y: float) -> list[np.ndarray]:
    """Joint angles (q0, q1) that put the fingertip at (x, y); clamped to the reachable ring."""
    r2 = x * x + y * y
    c2 = np.clip((r2 - L1 * L1 - L2 * L2) / (2.0 * L1 * L2), -1.0, 1.0)
    sols = []
    for s in (1.0, -1.0):
        q1 = s * np.arccos(c2)
        q0 = np.arctan2(y, x) - np.arctan2(L2 * np.sin(q1), L1 + L2 * np.cos(q1))
        sols.append(np.array([q0, q1]))
    return sols


@dataclass
class ReacherIK:
    kp: float = 0.35
    kd: float = 0.06
    u_max: float = 0.3
    name: str = "reacher_ik"

    def reset(self) -> None:
        pass

    def act(self, observation: np.ndarray) -> np.ndarray:
        o = np.asarray(observation, dtype=np.float64)
        q = np.arctan2(o[2:4], o[0:2])
        qd = o[6:8]
        # Fingertip-to-target in the observation gives the target relative to the arm base
        # exactly as the target joints do (the arm base is at the origin).
        tx, ty = o[4], o[5]
        best = min(ik_solutions(tx, ty), key=lambda s: float(np.sum(wrap(s - q) ** 2)))
        err = wrap(best - q)
        u = self.kp * err - self.kd * qd
        return np.clip(u, -self.u_max, self.u_max)
