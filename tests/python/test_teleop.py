"""A person as the expert: `python -m sim_bridge teleop` (sensor_msgs/Joy -> expert/command).

1. Without DDS: the teleop_twist_joy-style mapping (axes, scales, deadman, turbo, short
   messages, bad parameters) and the once-per-request policy.
2. Through real DDS (the release arbiter on demand, bagger novice, the teleop node and the
   Reacher sim in one isolated namespace): a scripted Joy publisher holds the deadman for
   episode 0 (every step the gate gives the expert gets the Joy-mapped command, and the teleop
   node logs the handover `help needed: ...`), then releases it for episode 1 (the teleop node
   answers nothing: every step gets the arbiter's safe command, zero torque for Reacher).

Run: PYTHONPATH=$PWD/sim_bridge launch_scripts/isolated.sh .venv/bin/python -m pytest -q tests/python/test_teleop.py
"""

from __future__ import annotations

import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from sim_bridge.teleop import JoyMapping, MappingError, Teleop, handover_line

# ---- 1. The mapping, without DDS --------------------------------------------------------------


def test_the_mapping_follows_teleop_twist_joy() -> None:
    m = JoyMapping(2, axis_action=[1, 0], scale_action=[0.5, -2.0], scale_action_turbo=[1.0],
                   enable_button=4, enable_turbo_button=5)
    axes = [0.2, -0.4, 0.9]
    held = [0, 0, 0, 0, 1, 0]
    assert m.map(axes, [0] * 6) is None, "deadman released: no command"
    assert m.map(axes, held) == pytest.approx([-0.2, -0.4])
    turbo = [0, 0, 0, 0, 1, 1]
    assert m.map(axes, turbo) == pytest.approx([-0.4, 0.2])
    assert m.map(axes, [0, 0, 0, 0, 0, 1]) is None, "turbo alone does not enable"
    assert m.map(axes, [1, 1]) is None, "a deadman index past the buttons is not held"
    assert m.map([0.2], held) == pytest.approx([0.0, -0.4]), "an axis past the axes reads 0"
    assert m.map([float("nan"), 0.1], held) is None
    free = JoyMapping(3, axis_action=[0, -1, 2], scale_action=[1.0], require_enable_button=False)
    assert free.map([0.3, 0.5, -0.7], []) == pytest.approx([0.3, 0.0, -0.7]), "-1: no axis"
    assert JoyMapping(2).axis_action == [1, 0], "default: the left stick"
    assert JoyMapping(7).axis_action == [1, 0, 4, 3, 2, 5, -1]


def test_bad_mapping_parameters_are_refused() -> None:
    with pytest.raises(MappingError, match="axis_action"):
        JoyMapping(2, axis_action=[1, 0, 3])
    with pytest.raises(MappingError, match="scale_action"):
        JoyMapping(3, scale_action=[1.0, 2.0])
    with pytest.raises(MappingError, match="not finite"):
        JoyMapping(2, scale_action_turbo=[float("inf")])
    with pytest.raises(MappingError, match="act_dim"):
        JoyMapping(0)


def test_teleop_answers_once_from_the_latest_fresh_joy() -> None:
    t = Teleop(JoyMapping(2, axis_action=[0, 1], scale_action=[1.0]), joy_timeout_s=0.5)
    assert t.action(now=0.0) is None, "no Joy yet"
    assert t.on_joy([0.1, 0.2], [1], now=10.0) == "deadman held: commands go to the arbiter"
    assert t.on_joy([0.3, 0.4], [1], now=10.1) is None, "no change, no line"
    assert t.action(now=10.2) == pytest.approx([0.3, 0.4])
    assert t.action(now=11.0) is None, "older than joy_timeout_s counts as released"
    assert "released" in (t.on_joy([0.3, 0.4], [0], now=11.0) or "")
    assert t.action(now=11.0) is None
    assert t.first_request(0, 5) and not t.first_request(0, 5)
    assert t.first_request(1, 5), "a new episode"
    assert t.duplicates == 1
    assert handover_line(1, "ucb_above_tau", 3, 17) == "help needed: ucb_above_tau at episode 3 step 17"


# ---- 2. Through real DDS -------------------------------------------------------------------

AXES = [0.3, -0.6, 0.0, 0.0, 0.0, 0.0]  # left stick: vertical -0.6, horizontal 0.3
SCALES = [0.5, 0.25]
# axis_action 1,0: action = (axes[1] * 0.5, axes[0] * 0.25)
EXPECTED = [AXES[1] * SCALES[0], AXES[0] * SCALES[1]]
ENABLE = 4  # LB on an Xbox pad, as teleop_twist_joy's xbox config


class JoyScript:
    """Publishes sensor_msgs/Joy at 20 Hz, as joy_node does while a button is held."""

    def __init__(self, node) -> None:
        from sensor_msgs.msg import Joy

        self.Joy = Joy
        self.pub = node.create_publisher(Joy, "joy", 10)
        self.node = node
        self.held = True
        self.sent = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            m = self.Joy()
            m.header.stamp = self.node.get_clock().now().to_msg()
            m.axes = [float(a) for a in AXES]
            m.buttons = [1 if (i == ENABLE and self.held) else 0 for i in range(8)]
            self.pub.publish(m)
            self.sent += 1
            self._stop.wait(0.05)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)


def wait_for_line(log: Path, text: str, timeout_s: float = 60.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if log.exists() and text in log.read_text(errors="replace"):
            return True
        time.sleep(0.05)
    return False


def start_teleop_loop(tmp_path: Path, ns: str, mode: str, *teleop_args: str) -> list:
    """The release arbiter (`expert_mode` per `mode`; no model is ever trained, min_samples: the
    gate gives the expert every step), bagger novice and the teleop node in place of the expert."""
    from loop_harness import BAGGER, ros_args, spawn, start_arbiter

    return [
        start_arbiter(tmp_path, ns, params=(f"expert_mode:={mode.replace('-', '_')}", "min_samples:=100000",
                                            "expert_timeout_ms:=500.0")),
        spawn([BAGGER, "novice", *ros_args(ns)], tmp_path / "novice.log"),
        spawn([sys.executable, "-m", "sim_bridge", "teleop", "--task", "reacher", "--mode", mode,
               "--axis-action", "1,0", "--ros-args", "-r", f"__ns:={ns}",
               "-p", f"scale_action:={SCALES}", "-p", f"enable_button:={ENABLE}", *teleop_args],
              tmp_path / "teleop.log"),
    ]


def test_teleop_expert_through_the_on_demand_arbiter(tmp_path: Path, isolated_dds) -> None:
    from bagger_msgs.msg import Decision, Handover
    from loop_harness import Listener, arbiter_available, expert_matched, logs, run_sim, stop

    from sim_bridge.ros_common import latched

    why = arbiter_available()
    if why:
        pytest.skip(why)
    ns = "/teleop"
    procs = start_teleop_loop(tmp_path, ns, "on-demand", "-p", "joy_timeout_s:=0.0")
    listener = Listener(ns)
    handovers: list[Handover] = []
    listener.node.create_subscription(Handover, "arbiter/handover", handovers.append, latched())
    joy = JoyScript(listener.node)
    teleop_log = tmp_path / "teleop.log"
    sim_args = ("--subscribers", "2", "--wait-topics", "expert/command,novice/command,expert/request")
    try:
        if not expert_matched(tmp_path / "arbiter.log", timeout_s=60.0):
            print("[teleop] the arbiter announced without matching the teleop node's publisher")
        assert wait_for_line(teleop_log, "deadman held"), logs(tmp_path)
        # The episodes named: a second sim that read the arbiter's status before episode 0's END
        # reached it would start at episode 0 again (seen on CI: 100 decisions in episode 0).
        rc, _ = run_sim(tmp_path, ns, 1, *sim_args, "--first-episode", "0", name="sim_held")
        assert rc == 0, logs(tmp_path)
        joy.held = False
        assert wait_for_line(teleop_log, "deadman released"), logs(tmp_path)
        rc, _ = run_sim(tmp_path, ns, 1, *sim_args, "--first-episode", "1", name="sim_released")
        assert rc == 0, logs(tmp_path)
        time.sleep(1.0)  # the last messages to the listener
        with listener._lock:
            decisions = list(listener.decisions)
            commands = dict(listener.command_data)
    finally:
        joy.close()
        listener.close()
        rcs = [stop(p) for p in procs]
    text = teleop_log.read_text(errors="replace")
    held = [d for d in decisions if d.episode == 0]
    released = [d for d in decisions if d.episode == 1]
    assert len(held) == len(released) == 50, (len(held), len(released))
    by_expert = [d for d in held if d.source == Decision.SOURCE_EXPERT]
    # The teleop answers within the 500 ms timeout but a loaded machine can make it late on a
    # step: that step gets the safe command; most steps must be the person's.
    assert len(by_expert) > len(held) // 2, [(d.step, d.source, d.reason) for d in held]
    for d in by_expert:
        assert np.allclose(commands[(d.episode, d.step)], EXPECTED), (d.step, commands[(d.episode, d.step)])
        assert d.query, "the person's command is a query (a label for D)"
    for d in released:
        assert d.source == Decision.SOURCE_FALLBACK, (d.step, d.source, d.reason)
        assert commands[(d.episode, d.step)] == [0.0, 0.0], (d.step, commands[(d.episode, d.step)])
    # Who is in control, as the person's node saw it: the expert in episode 0, then SAFE.
    assert any(h.in_control == Handover.IN_CONTROL_EXPERT and h.episode == 0 for h in handovers), handovers
    assert handovers[-1].in_control == Handover.IN_CONTROL_SAFE and handovers[-1].episode == 1, handovers[-1]
    assert handovers[-1].reason == "expert_pending"
    assert "help needed: " in text and " at episode 0 step " in text, text
    assert "safe command: expert_pending at episode 1 step " in text, text
    assert rcs[2] == 0 and "[teleop] teleop on-demand: answered " in text, text
    print(f"[teleop] episode 0 (held): {len(by_expert)} of {len(held)} steps the person's command "
          f"{EXPECTED}; episode 1 (released): {len(released)} safe commands; handovers "
          f"{[(h.episode, h.step, h.in_control, h.reason) for h in handovers]}; Joy messages {joy.sent}")
    print(text.strip().splitlines()[-1])


def test_teleop_expert_streams_one_command_per_observation(tmp_path: Path, isolated_dds) -> None:
    """Stream mode: the teleop node answers every observation (the arbiter's default
    expert_mode), with the default Joy timeout (0.5 s) against a 20 Hz Joy publisher."""
    from bagger_msgs.msg import Decision
    from loop_harness import Listener, arbiter_available, expert_matched, logs, run_sim, stop

    why = arbiter_available()
    if why:
        pytest.skip(why)
    ns = "/teleop_stream"
    procs = start_teleop_loop(tmp_path, ns, "stream")
    listener = Listener(ns)
    joy = JoyScript(listener.node)
    try:
        if not expert_matched(tmp_path / "arbiter.log", timeout_s=60.0):
            print("[teleop] the arbiter announced without matching the teleop node's publisher")
        assert wait_for_line(tmp_path / "teleop.log", "deadman held"), logs(tmp_path)
        rc, _ = run_sim(tmp_path, ns, 1, "--first-episode", "0")
        assert rc == 0, logs(tmp_path)
        time.sleep(1.0)
        with listener._lock:
            decisions = list(listener.decisions)
            commands = dict(listener.command_data)
    finally:
        joy.close()
        listener.close()
        rcs = [stop(p) for p in procs]
    text = (tmp_path / "teleop.log").read_text(errors="replace")
    assert len(decisions) == 50
    by_expert = [d for d in decisions if d.source == Decision.SOURCE_EXPERT]
    assert len(by_expert) > len(decisions) // 2, [(d.step, d.source, d.reason) for d in decisions]
    for d in by_expert:
        assert np.allclose(commands[(d.episode, d.step)], EXPECTED), (d.step, commands[(d.episode, d.step)])
    assert rcs[2] == 0 and "[teleop] teleop stream: answered " in text, text
    print(f"[teleop stream] {len(by_expert)} of {len(decisions)} steps the person's command; "
          f"{text.strip().splitlines()[-1]}")
