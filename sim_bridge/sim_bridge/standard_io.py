"""The robot side as ros2_control speaks it (`sim --io standard`, `expert --io standard`).

The sim publishes `/joint_states` (sensor_msgs/JointState: the MJCF's hinge and slide joints by
name, position, velocity, effort = the actuator force on the joint) every control step and
takes effort commands as std_msgs/Float64MultiArray on `/forward_effort_controller/commands`,
as a forward_command_controller would; it frames episodes by calling the arbiter's
std_srvs/Trigger services `~/start_episode` and `~/end_episode`, publishing the return
(std_msgs/Float64 on `episode_return`) first. The commands carry no step: the first command
after a state message is that step's.

The expert subscribes to `/joint_states`, rebuilds the task's observation from it with its own
MuJoCo model (qpos, qvel by joint name, mj_forward, task.observe) and publishes its command as
Float64MultiArray on `expert/commands`.
"""

from __future__ import annotations

import logging
import threading
import time

import mujoco
import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray
from std_srvs.srv import Trigger

from .bridge import BridgeError, SimBridge
from .experts import Expert
from .ros_common import QOS_COMMAND, QOS_EPISODE, QOS_OBSERVATION
from .tasks import Task

log = logging.getLogger("sim_bridge")

STATE_TOPIC = "/joint_states"
COMMAND_TOPIC = "/forward_effort_controller/commands"
EXPERT_TOPIC = "expert/commands"
NOVICE_TOPIC = "novice/commands"
RETURN_TOPIC = "episode_return"
_JOINT_TYPES = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))


def joints(model: mujoco.MjModel) -> list[tuple[str, int, int]]:
    """(name, qpos address, dof address) of the model's hinge and slide joints, in MJCF order."""
    out = []
    for j in range(model.njnt):
        if int(model.jnt_type[j]) in _JOINT_TYPES:
            out.append((model.joint(j).name, int(model.jnt_qposadr[j]), int(model.jnt_dofadr[j])))
    return out


def joint_state(task: Task, stamp) -> JointState:
    """The task's joint state now."""
    msg = JointState()
    msg.header.stamp = stamp
    js = joints(task.model)
    data = task.data
    msg.name = [n for n, _, _ in js]
    msg.position = [float(data.qpos[q]) for _, q, _ in js]
    msg.velocity = [float(data.qvel[d]) for _, _, d in js]
    msg.effort = [float(data.qfrc_actuator[d]) for _, _, d in js]
    return msg


def observation_from_joint_state(task: Task, msg: JointState) -> np.ndarray:
    """The task's observation for the joint state `msg` (joints by name; those it lacks keep
    their last value). Raises ValueError for a malformed message."""
    if len(msg.position) != len(msg.name) or len(msg.velocity) != len(msg.name):
        raise ValueError(f"{len(msg.name)} names, {len(msg.position)} positions, "
                         f"{len(msg.velocity)} velocities")
    index = {n: i for i, n in enumerate(msg.name)}
    data = task.data
    for name, q, d in joints(task.model):
        i = index.get(name)
        if i is None:
            raise ValueError(f"no joint {name!r} in the joint state")
        data.qpos[q] = msg.position[i]
        data.qvel[d] = msg.velocity[i]
    if not (np.all(np.isfinite(data.qpos)) and np.all(np.isfinite(data.qvel))):
        raise ValueError("joint state not finite")
    mujoco.mj_forward(task.model, data)
    return task.observe()


class StandardSimBridge(SimBridge):
    """SimBridge on the standard interfaces (see the module docs); the loop is SimBridge's."""

    def __init__(self, node: Node, task: Task, config, arbiter: str = "bagger_arbiter",
                 service_timeout_s: float = 30.0) -> None:
        self._current: tuple[int, int] | None = None
        self._arbiter = arbiter
        self._service_timeout_s = service_timeout_s
        super().__init__(node, task, config)

    def _make_io(self) -> None:
        node = self.node
        self.pub_obs = node.create_publisher(JointState, STATE_TOPIC, QOS_OBSERVATION)
        self.pub_return = node.create_publisher(Float64, RETURN_TOPIC, QOS_EPISODE)
        self.sub_cmd = node.create_subscription(
            Float64MultiArray, COMMAND_TOPIC, self._on_std_command, QOS_COMMAND
        )
        # The expert's unstamped commands, counted for the episode running (metrics' expert_calls).
        self.sub_std_expert = node.create_subscription(
            Float64MultiArray, EXPERT_TOPIC, self._on_std_expert, QOS_COMMAND
        )
        self.cli_start = node.create_client(Trigger, f"{self._arbiter}/start_episode")
        self.cli_end = node.create_client(Trigger, f"{self._arbiter}/end_episode")

    def _on_std_expert(self, msg: Float64MultiArray) -> None:
        with self._cv:
            if self._current is not None:
                self._counts[self._current[0]].expert_calls += 1

    def _on_std_command(self, msg: Float64MultiArray) -> None:
        data = np.asarray(msg.data, dtype=np.float64)
        with self._cv:
            if self._current is None:
                return  # a command before the first state, or between episodes
            e, k = self._current
            counts = self._counts[e]
            counts.commands_per_step[k] += 1
            if data.shape != (self.task.act_dim,) or not np.all(np.isfinite(data)):
                counts.invalid += 1
                return
            self._commands.setdefault((e, k), data)
            self._cv.notify_all()

    def _wait_for_peers(self) -> None:
        for cli in (self.cli_start, self.cli_end):
            if not cli.wait_for_service(timeout_sec=self.cfg.startup_timeout_s):
                raise BridgeError(f"no service {cli.srv_name} (is the arbiter running with io:=standard?)")
        super()._wait_for_peers()

    def _publish_obs(self, episode: int, step: int, obs: np.ndarray) -> None:
        with self._cv:
            self._current = (episode, step)
        msg = joint_state(self.task, self.node.get_clock().now().to_msg())
        msg.header.frame_id = self.cfg.frame_id
        self.pub_obs.publish(msg)

    def _call(self, cli, what: str) -> str:
        future = cli.call_async(Trigger.Request())
        deadline = time.monotonic() + self._service_timeout_s
        done = threading.Event()
        future.add_done_callback(lambda _f: done.set())
        while not done.wait(0.05):
            if time.monotonic() > deadline:
                raise BridgeError(f"{what}: no answer from {cli.srv_name} in {self._service_timeout_s:.0f} s")
        res = future.result()
        if res is None or not res.success:
            raise BridgeError(f"{what} refused: {res.message if res else 'no response'}")
        return str(res.message)

    def _publish_episode(self, kind: int, episode: int, ret: float = 0.0, length: int = 0) -> None:
        from bagger_msgs.msg import EpisodeEvent

        if kind == EpisodeEvent.START:
            answer = self._call(self.cli_start, f"start_episode (episode {episode})")
            # "episode N started": the arbiter numbers the episodes; the sim's must agree.
            words = answer.split()
            if len(words) < 2 or words[1] != str(episode):
                raise BridgeError(f"the arbiter started {answer!r}, the sim episode {episode} "
                                  "(start the sim with --first-episode unset)")
        else:
            msg = Float64()
            msg.data = float(ret)
            self.pub_return.publish(msg)
            # The return travels on its own topic: a moment for it to arrive first.
            time.sleep(0.005)
            self._call(self.cli_end, f"end_episode (episode {episode})")
            with self._cv:
                self._current = None


class StandardExpertNode:
    """The expert on `/joint_states` -> `expert/commands` (see the module docs)."""

    def __init__(self, node: Node, expert: Expert, task: Task) -> None:
        self.node = node
        self.expert = expert
        self.task = task
        self.answered = 0
        self.rejected = 0
        self._lock = threading.Lock()
        self.pub = node.create_publisher(Float64MultiArray, EXPERT_TOPIC, QOS_COMMAND)
        self.sub = node.create_subscription(JointState, STATE_TOPIC, self._on_state, QOS_OBSERVATION)
        expert.reset()

    def _on_state(self, msg: JointState) -> None:
        with self._lock:
            try:
                obs = observation_from_joint_state(self.task, msg)
            except ValueError as err:
                self.rejected += 1
                log.warning("joint state ignored: %s", err)
                return
            action = self.expert.act(obs)
        out = Float64MultiArray()
        out.data = [float(x) for x in action]
        self.pub.publish(out)
        self.answered += 1

    def summary(self) -> str:
        """The line the node prints when it stops (as ExpertNode.summary)."""
        return f"expert standard stream: answered {self.answered}, rejected {self.rejected}"
