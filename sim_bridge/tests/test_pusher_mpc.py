"""The experimental MPC Pusher expert (experts/pusher_mpc.py): its rollouts, set from the
observation alone, predict the sim; its torques stay capped. (Its success rate is in
docs/RESULTS.md, "Pusher"; it is not the task's expert.)"""

from __future__ import annotations

import mujoco
import numpy as np
from mujoco import rollout

from sim_bridge.experts.pusher_mpc import PusherMPC
from sim_bridge.tasks import Pusher


def test_a_rollout_from_the_observation_predicts_the_pushed_object() -> None:
    # The observation's body positions lag the state by one physics step; uncorrected, the
    # rollouts predicted 20% less of the push than the sim made (measured on seed 2000).
    task, expert = Pusher(), PusherMPC()
    obs = task.reset(1000)
    expert.reset()
    errors, moved = [], []
    for t in range(60):
        u = expert.act(obs)
        s0 = expert._last_s0 if expert._pushing else None
        nxt = task.step(u).observation
        if s0 is not None and t > 30:
            st, _ = rollout.rollout(expert._model, expert._data, s0[None], np.repeat(u[None], 5, axis=0)[None])
            # The object's slides in the predicted state against the sim's (qpos 7:9).
            errors.append(float(np.linalg.norm(st[0, -1, 8:10] - task.data.qpos[7:9])))
            moved.append(float(np.linalg.norm(nxt[17:19] - obs[17:19])))
        obs = nxt
    assert len(errors) > 10 and np.mean(moved) > 1e-3, (errors, moved)  # it does push
    assert np.mean(errors) < 0.05 * np.mean(moved), (errors, moved)


def test_the_mpc_expert_is_torque_capped_and_plans_on_its_own_model() -> None:
    task, expert = Pusher(), PusherMPC()
    obs = task.reset(1000)
    expert.reset()
    for _ in range(25):
        u = expert.act(obs)
        assert np.abs(u).max() <= expert.u_max + 1e-12
        obs = task.step(u).observation
    assert isinstance(expert._model, mujoco.MjModel) and expert._model is not task.model
