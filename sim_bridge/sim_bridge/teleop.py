"""A person as the expert: a gamepad's sensor_msgs/Joy (on `joy`, as `joy_node` publishes it)
mapped to the expert's bagger_msgs/Command on `expert/command`.

The mapping follows teleop_twist_joy's conventions, one action dimension where it has one twist
field: `axis_action[i]` is the Joy axis that drives action dimension i (-1: none, the dimension
stays 0), scaled by `scale_action[i]` (a negative scale inverts the axis); while
`enable_turbo_button` is held the scales are `scale_action_turbo`. An axis index past the
message's axes reads 0, as in teleop_twist_joy. With `require_enable_button` (the default)
nothing is sent unless the deadman `enable_button` is held: the arbiter then finds no expert
command and sends its safe command (the fallback). A Joy message older than `joy_timeout_s`
(the gamepad unplugged, joy_node stopped) counts as released.

Both expert modes of the arbiter:
- stream: one command per Observation on `observation`, from the latest Joy;
- on-demand: one command per ExpertRequest on `expert/request` (each request answered once),
  from the latest Joy.

The teleop node also reads `arbiter/handover` (latched) and logs each change of who is in
control, so the person knows when to take over: `help needed: ucb_above_tau at episode 3 step
17` when the gate hands the robot to the expert.

The mapping (`JoyMapping`) and the policy of when to answer (`Teleop`) have no ROS in them;
`TeleopNode` only wires them to topics.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

log = logging.getLogger("sim_bridge.teleop")

MODES = ("stream", "on-demand")

# Default axes: the left stick (vertical, horizontal), the right stick (vertical, horizontal),
# the triggers, as joy_node numbers an Xbox-style pad: linear.x is axis 1 and angular.z axis 0
# in teleop_twist_joy's defaults. Dimensions past these get no axis.
DEFAULT_AXES = (1, 0, 4, 3, 2, 5)


class MappingError(ValueError):
    """A parameter of the mapping that cannot work (wrong length, not finite)."""


def default_axes(act_dim: int) -> list[int]:
    return [DEFAULT_AXES[i] if i < len(DEFAULT_AXES) else -1 for i in range(act_dim)]


def _per_dim(name: str, values: Sequence[float], act_dim: int) -> np.ndarray:
    """One value per action dimension; a single value applies to all."""
    v = np.asarray(list(values), dtype=np.float64)
    if v.size == 1:
        v = np.full(act_dim, float(v[0]))
    if v.shape != (act_dim,):
        raise MappingError(f"{name}: expected 1 or act_dim = {act_dim} values, got {v.size}")
    if not np.all(np.isfinite(v)):
        raise MappingError(f"{name}: not finite: {list(v)}")
    return v


@dataclass
class JoyMapping:
    """teleop_twist_joy's mapping for an action vector. `map` returns the action, or None when
    no command may be sent (deadman released, or a malformed message)."""

    act_dim: int
    axis_action: list[int] = field(default_factory=list)
    scale_action: Sequence[float] = (0.5,)
    scale_action_turbo: Sequence[float] = (1.0,)
    enable_button: int = 0
    enable_turbo_button: int = -1
    require_enable_button: bool = True

    def __post_init__(self) -> None:
        if self.act_dim < 1:
            raise MappingError(f"act_dim must be at least 1, got {self.act_dim}")
        if not self.axis_action:
            self.axis_action = default_axes(self.act_dim)
        self.axis_action = [int(a) for a in self.axis_action]
        if len(self.axis_action) != self.act_dim:
            raise MappingError(f"axis_action: expected act_dim = {self.act_dim} axes, got {len(self.axis_action)}")
        self._scale = _per_dim("scale_action", self.scale_action, self.act_dim)
        self._turbo = _per_dim("scale_action_turbo", self.scale_action_turbo, self.act_dim)

    @staticmethod
    def _pressed(buttons: Sequence[int], index: int) -> bool:
        return 0 <= index < len(buttons) and int(buttons[index]) != 0

    def enabled(self, buttons: Sequence[int]) -> bool:
        """Whether a command may be sent: the deadman is held (or not required)."""
        return not self.require_enable_button or self._pressed(buttons, self.enable_button)

    def map(self, axes: Sequence[float], buttons: Sequence[int]) -> np.ndarray | None:
        if not self.enabled(buttons):
            return None
        a = np.asarray(list(axes), dtype=np.float64)
        if not np.all(np.isfinite(a)):
            return None
        scale = self._turbo if self._pressed(buttons, self.enable_turbo_button) else self._scale
        out = np.zeros(self.act_dim)
        for i, ax in enumerate(self.axis_action):
            if 0 <= ax < a.size:
                out[i] = a[ax] * scale[i]
        return out

    def table(self) -> str:
        """One line per dimension, for the start-up log."""
        return "; ".join(
            f"action[{i}] = axis {ax} x {self._scale[i]:g} (turbo {self._turbo[i]:g})" if ax >= 0
            else f"action[{i}] = 0 (no axis)"
            for i, ax in enumerate(self.axis_action))


class Teleop:
    """When to answer, without ROS: the latest Joy (and when it came, `time.monotonic()`),
    requests answered once per (episode, step), counters for the summary line."""

    def __init__(self, mapping: JoyMapping, joy_timeout_s: float = 0.5) -> None:
        self.mapping = mapping
        self.joy_timeout_s = joy_timeout_s
        self.answered = 0
        self.not_enabled = 0
        self.duplicates = 0
        self.malformed_joy = 0
        self._axes: list[float] = []
        self._buttons: list[int] = []
        self._joy_at: float | None = None
        self._held: bool | None = None
        self._episode: int | None = None
        self._answered_steps: set[tuple[int, int]] = set()
        self._lock = threading.Lock()

    def on_joy(self, axes: Sequence[float], buttons: Sequence[int], now: float) -> str | None:
        """Stores the latest Joy; returns a line to log when the deadman changed."""
        with self._lock:
            if not all(np.isfinite(x) for x in axes):
                self.malformed_joy += 1
                return "joy: an axis is not finite: ignored" if self.malformed_joy == 1 else None
            self._axes, self._buttons, self._joy_at = list(axes), list(buttons), now
            held = self.mapping.enabled(self._buttons)
            changed, self._held = held != self._held, held
        if not changed:
            return None
        return "deadman held: commands go to the arbiter" if held else \
            "deadman released: no commands (the arbiter sends its safe command)"

    def action(self, now: float) -> np.ndarray | None:
        """The action from the latest Joy, or None: none yet, too old, or deadman released."""
        with self._lock:
            fresh = self._joy_at is not None and (
                self.joy_timeout_s <= 0 or now - self._joy_at <= self.joy_timeout_s)
            act = self.mapping.map(self._axes, self._buttons) if fresh else None
            if act is None:
                self.not_enabled += 1
            return act

    def first_request(self, episode: int, step: int) -> bool:
        """Whether this (episode, step) was not asked before (on demand answers once)."""
        key = (episode, step)
        with self._lock:
            if episode != self._episode:
                self._answered_steps.clear()
                self._episode = episode
            if key in self._answered_steps:
                self.duplicates += 1
                return False
            self._answered_steps.add(key)
            return True

    def summary(self, mode: str) -> str:
        return (f"teleop {mode}: answered {self.answered}, not enabled {self.not_enabled}, "
                f"duplicate requests {self.duplicates}, malformed joy {self.malformed_joy}")


IN_CONTROL = {0: "novice", 1: "expert", 2: "safe"}


def handover_line(in_control: int, reason: str, episode: int, step: int) -> str:
    """What a person reads on each change of who is in control."""
    where = f"at episode {episode} step {step}"
    if in_control == 1:
        return f"help needed: {reason} {where}"
    if in_control == 2:
        return f"safe command: {reason} {where}"
    if in_control == 0:
        return f"novice in control: {reason} {where} (you may let go)"
    return f"in control {in_control} (unknown): {reason} {where}"


@dataclass
class TeleopParams:
    """The node's parameters; each is a flag and a ROS parameter of the same name (the ROS
    parameter, `-p name:=value` or a params file, wins)."""

    act_dim: int
    mode: str = "stream"
    axis_action: list[int] = field(default_factory=list)
    scale_action: list[float] = field(default_factory=lambda: [0.5])
    scale_action_turbo: list[float] = field(default_factory=lambda: [1.0])
    enable_button: int = 0
    enable_turbo_button: int = -1
    require_enable_button: bool = True
    joy_timeout_s: float = 0.5


class TeleopNode:
    """The ROS side: `joy` and `arbiter/handover` in; `expert/command` out, answering
    `observation` (stream) or `expert/request` (on demand)."""

    def __init__(self, node, params: TeleopParams) -> None:
        from bagger_msgs.msg import Command, ExpertRequest, Handover, Observation
        from sensor_msgs.msg import Joy

        from .ros_common import QOS_COMMAND, QOS_OBSERVATION, latched

        p = self._declare(node, params)
        if p.mode not in MODES:
            raise MappingError(f"mode must be one of {MODES}, not {p.mode!r}")
        self.node = node
        self.mode = p.mode
        self.params = p
        mapping = JoyMapping(p.act_dim, p.axis_action, p.scale_action, p.scale_action_turbo,
                             p.enable_button, p.enable_turbo_button, p.require_enable_button)
        self.teleop = Teleop(mapping, p.joy_timeout_s)
        self.handovers = 0
        self._Command = Command
        self.pub = node.create_publisher(Command, "expert/command", QOS_COMMAND)
        self.sub_joy = node.create_subscription(Joy, "joy", self._on_joy, 10)
        self.sub_handover = node.create_subscription(Handover, "arbiter/handover", self._on_handover, latched())
        if p.mode == "stream":
            self.sub = node.create_subscription(Observation, "observation", self._on_obs, QOS_OBSERVATION)
        else:
            self.sub = node.create_subscription(ExpertRequest, "expert/request", self._on_request, QOS_COMMAND)

    @staticmethod
    def _declare(node, p: TeleopParams) -> TeleopParams:
        """Declares every parameter with the flag's value as default and reads it back."""
        def get(name: str, default):
            try:
                return node.declare_parameter(name, default).value
            except Exception as err:  # rclpy's InvalidParameterTypeException and kin
                raise MappingError(f"parameter {name}: {err}") from None

        axes = p.axis_action or default_axes(p.act_dim)
        return TeleopParams(
            act_dim=p.act_dim,
            mode=str(get("mode", p.mode)).replace("_", "-"),
            axis_action=[int(a) for a in get("axis_action", [int(a) for a in axes])],
            scale_action=[float(x) for x in get("scale_action", [float(x) for x in p.scale_action])],
            scale_action_turbo=[float(x) for x in get("scale_action_turbo",
                                                       [float(x) for x in p.scale_action_turbo])],
            enable_button=int(get("enable_button", p.enable_button)),
            enable_turbo_button=int(get("enable_turbo_button", p.enable_turbo_button)),
            require_enable_button=bool(get("require_enable_button", p.require_enable_button)),
            joy_timeout_s=float(get("joy_timeout_s", float(p.joy_timeout_s))),
        )

    def _on_joy(self, msg) -> None:
        line = self.teleop.on_joy(list(msg.axes), list(msg.buttons), time.monotonic())
        if line:
            log.info("%s", line)

    def _on_handover(self, msg) -> None:
        self.handovers += 1
        log.info("%s", handover_line(int(msg.in_control), msg.reason, int(msg.episode), int(msg.step)))

    def _on_obs(self, msg) -> None:
        self._answer(int(msg.episode), int(msg.step), msg.header.frame_id)

    def _on_request(self, msg) -> None:
        if self.teleop.first_request(int(msg.episode), int(msg.step)):
            self._answer(int(msg.episode), int(msg.step), msg.header.frame_id)

    def _answer(self, episode: int, step: int, frame_id: str) -> None:
        action = self.teleop.action(time.monotonic())
        if action is None:
            return
        out = self._Command()
        out.header.stamp = self.node.get_clock().now().to_msg()
        out.header.frame_id = frame_id
        out.episode = episode
        out.step = step
        out.model_version = 0
        out.data = [float(x) for x in action]
        self.pub.publish(out)
        self.teleop.answered += 1

    def summary(self) -> str:
        """The line the node prints when it stops."""
        return f"{self.teleop.summary(self.mode)}, handovers seen {self.handovers}"
