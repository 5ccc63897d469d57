"""Pusher experts, experimental, for the objects near the arm's base (docs/RESULTS.md, "A
whole-episode planner", "Three more candidates").

`PusherSynced`: pusher_jacobian with the joints moved together on the way to the object (the
joint loop's errors scaled alike to at most `sync_max` rad): the shoulder pan, its torque
saturated, no longer lags the other joints into postures with the forearm on the table. Two
of the planner's candidates (experts/pusher_plan.py) are this class.

`PusherProng` and `PusherSweep` (not in the planner; measured, a negative result): one prong's
inner side as the contact, which gets behind objects near the base that the corner does not
reach (the arm out along +y, the forearm swung back), but pushes too late and too slowly to
finish (tuning seeds 2012, 2022, 2063: 15 cm in the episode, 6-10 cm left at best with the
fork turned to the corner once pushing); handing over to a fresh corner expert once the
object is out (`PusherSweep`) leaves 16-25 cm: the re-approach costs about 1 s."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .pusher_jacobian import PRONG_Y, PusherJacobian, _rot2

SHOULDER_XY = np.array([0.0, -0.6])  # the shoulder's pan axis in the plane (pusher_v5.xml)


@dataclass
class PusherSynced(PusherJacobian):
    """pusher_jacobian with its joints moved together on the way to the object."""

    sync_max: float | None = 0.5  # on the way, the joint loop's largest error (rad); None: as is
    name: str = "pusher_synced"

    def _command(self, q: np.ndarray, q_des: np.ndarray) -> np.ndarray:
        # On the way (not pushing): the joints' errors scaled to at most sync_max, all alike, so
        # that they move together along a line in joint space; the pan, the slowest (its torque
        # saturated), no longer lags the others into postures that put the forearm on the table.
        if self.sync_max is None or self._pushing:
            return q_des
        e = q_des - q
        big = float(np.max(np.abs(e)))
        return q_des if big <= self.sync_max else q + e * (self.sync_max / big)


@dataclass
class PusherProng(PusherSynced):
    """pusher_jacobian's approach, IK and joint loop with one prong's inner side for the corner:
    the prong pushes along its normal (the fork turned 45 degrees off the corner's bisector)."""

    contact_x: float = 0.07  # the object's centre this far along the prong from the bar (m)
    s: float = 0.012  # ... and this far from the prong's axis (pressed)
    standoff: float = 0.065
    z_push: float = -0.265
    w_rot: float = 0.03
    starts: int = 20
    sync_max: float | None = None
    name: str = "pusher_prong"

    # Once the object is this far from the shoulder in the plane, pushing, the fork turns to the
    # corner's bisector (pusher_jacobian's push: the bar comes in, two contacts); None: never.
    r_corner: float | None = None
    w_fr: float = 0.0  # weight of the forearm roll capsule's clearance over the table in the IK
    fr_min: float = -0.29  # its lowest end's lowest height (m): table -0.325, radius 0.02
    prong: bool = True  # False: the corner from the start (pusher_jacobian with sync_max)

    def __post_init__(self) -> None:
        super().__post_init__()
        self._fr = self._model.body("r_forearm_roll_link").id
        self._as_corner = not self.prong

    def reset(self) -> None:
        super().reset()
        self._as_corner = not self.prong

    def _residual(self, q: np.ndarray, corner: np.ndarray, target: np.ndarray, r_des: np.ndarray) -> np.ndarray:
        res = super()._residual(q, corner, target, r_des)
        if self.w_fr <= 0.0:
            return res
        dat = self._data
        p, r = dat.xpos[self._fr], dat.xmat[self._fr].reshape(3, 3)
        low = min(float(p[2] + r[2, 0] * 0.1), float(p[2] - r[2, 0] * 0.1))
        return np.concatenate([res, [self.w_fr * max(0.0, self.fr_min - low)]])

    def act(self, observation: np.ndarray) -> np.ndarray:
        o = np.asarray(observation, dtype=np.float64)
        if (
            self.r_corner is not None
            and self._pushing
            and not self._as_corner
            and float(np.linalg.norm(o[17:19] - SHOULDER_XY)) >= self.r_corner
        ):
            self._as_corner = True
        return super().act(o)

    def _frame(self, d: np.ndarray, side: float, face: float) -> np.ndarray:
        if self._as_corner:
            return super()._frame(d, side, face)
        x = _rot2(side * face * np.pi / 2, d)
        xv = np.array([x[0], x[1], 0.0])
        z = np.array([0.0, 0.0, face])
        return np.column_stack([xv, np.cross(z, xv), z])

    def _corner(self, side: float, d_fork: np.ndarray | None = None) -> np.ndarray:
        if self._as_corner:
            return super()._corner(side, d_fork)
        return np.array([self.contact_x, side * (PRONG_Y - self.s), 0.0])


@dataclass
class PusherSweep:
    """Two phases: the prong sweeps the object out until it is `r_hand` from the shoulder in the
    plane, then the corner expert takes over from that state (its own start: corner, face, IK)."""

    r_hand: float = 0.5
    first: PusherJacobian | None = None
    second: PusherJacobian | None = None
    name: str = "pusher_sweep"

    def __post_init__(self) -> None:
        self._first = self.first if self.first is not None else PusherProng()
        self._second = self.second if self.second is not None else PusherJacobian()
        self._phase = 0

    def reset(self) -> None:
        self._first.reset()
        self._second.reset()
        self._phase = 0

    def act(self, observation: np.ndarray) -> np.ndarray:
        o = np.asarray(observation, dtype=np.float64)
        if self._phase == 0 and float(np.linalg.norm(o[17:19] - SHOULDER_XY)) >= self.r_hand:
            self._phase = 1
            self._second.reset()
        return (self._first if self._phase == 0 else self._second).act(o)
