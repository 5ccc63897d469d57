"""Pusher experts, experimental, for the objects near the arm's base (docs/RESULTS.md, "A
whole-episode planner", "Three more candidates").

`PusherSynced`: pusher_jacobian with the joints moved together on the way to the object (the
joint loop's errors scaled alike to at most `sync_max` rad): the shoulder pan, its torque
saturated, no longer lags the other joints into postures with the forearm on the table. Two
of the planner's candidates (experts/pusher_plan.py) are this class.

The prong sweep tried beside it (one prong's inner side as the contact, and a hand-over to a
fresh corner expert once the object is out) is a measured negative result (RESULTS.md) and in
no candidate, so its code is not kept here: `git show 6741540:sim_bridge/sim_bridge/experts/
pusher_sweep.py` has it (`PusherProng`, `PusherSweep`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .pusher_jacobian import PusherJacobian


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
