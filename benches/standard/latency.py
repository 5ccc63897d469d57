"""Latency from a state message to the arbiter's output command in io standard (issue 12).

Starts `bagger arbiter` (the release binary, io standard, no recording) for each tick mode and
rate, publishes sensor_msgs/JointState on /joint_states at the rate, answers every state at once
with an expert command (Float64MultiArray on expert/commands; no model, so the expert acts) and
times, for each state, the first output command on /forward_effort_controller/commands received
after it (tick state: the step it opened; tick timer: the next tick, which uses it).
Run inside the isolated namespace:

    launch_scripts/isolated.sh .venv/bin/python benches/standard/latency.py [--states 1000]
"""

from __future__ import annotations

import argparse
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger

ROOT = Path(__file__).resolve().parents[2]
BAGGER = ROOT / "target" / "release" / "bagger"
NAMES = ["joint0", "joint1", "target_x", "target_y"]


def qos() -> QoSProfile:
    return QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)


class Robot:
    def __init__(self) -> None:
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, args=["bench"])
        self.node = Node("latency_bench", context=self.ctx)
        self.pub_state = self.node.create_publisher(JointState, "/joint_states", qos())
        self.pub_expert = self.node.create_publisher(Float64MultiArray, "expert/commands", qos())
        self.node.create_subscription(JointState, "/joint_states", self._on_state, qos())
        self.node.create_subscription(Float64MultiArray, "/forward_effort_controller/commands",
                                      self._on_command, qos())
        self.start = self.node.create_client(Trigger, "bagger_arbiter/start_episode")
        self.lock = threading.Lock()
        self.pending: list[float] = []  # publish times of states not answered yet
        self.latencies: list[float] = []
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        threading.Thread(target=self.executor.spin, daemon=True).start()

    def _on_state(self, _m: JointState) -> None:
        self.pub_expert.publish(Float64MultiArray(data=[0.1, -0.1]))

    def _on_command(self, _m: Float64MultiArray) -> None:
        now = time.perf_counter()
        with self.lock:
            self.latencies.extend(now - t for t in self.pending)
            self.pending.clear()

    def publish_state(self, k: int) -> None:
        m = JointState()
        m.name = NAMES
        m.position = [0.01 * k, 0.0, 0.1, -0.1]
        m.velocity = [0.0] * 4
        m.effort = [0.0] * 4
        with self.lock:
            self.pending.append(time.perf_counter())
        self.pub_state.publish(m)

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.ctx.try_shutdown()


def run(tick: str, rate: float, states: int) -> np.ndarray:
    args = [str(BAGGER), "arbiter", "--ros-args", "--params-file", str(ROOT / "config" / "ros2_control_example.yaml"),
            "-p", f"tick:={tick}", "-p", f"control_rate_hz:={rate}", "-p", "mode:=realtime",
            "-p", f"step_deadline_ms:={min(15.0, 750.0 / rate)}", "-p", "startup_wait_ms:=2000.0"]
    arb = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    robot = Robot()
    try:
        if not robot.start.wait_for_service(timeout_sec=30):
            raise RuntimeError("no start_episode service")
        time.sleep(2.5)  # the arbiter's startup wait for the expert's publisher
        fut = robot.start.call_async(Trigger.Request())
        t0 = time.monotonic()
        while not fut.done() and time.monotonic() - t0 < 10:
            time.sleep(0.01)
        period = 1.0 / rate
        for _ in range(50):  # warm-up, not counted
            robot.publish_state(0)
            time.sleep(period)
        with robot.lock:
            robot.latencies.clear()
            robot.pending.clear()
        next_t = time.perf_counter()
        for k in range(states):
            robot.publish_state(k)
            next_t += period
            time.sleep(max(0.0, next_t - time.perf_counter()))
        time.sleep(0.2)
        with robot.lock:
            return np.array(robot.latencies) * 1e3
    finally:
        robot.close()
        arb.terminate()
        arb.wait(timeout=10)


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--states", type=int, default=1000)
    a = p.parse_args()
    print("| tick | rate (Hz) | states timed | p50 (ms) | p90 (ms) | p99 (ms) | max (ms) |")
    print("|---|---|---|---|---|---|---|")
    for tick in ("state", "timer"):
        for rate in (100.0, 500.0):
            lat = run(tick, rate, a.states)
            q = np.percentile(lat, [50, 90, 99]) if lat.size else [float("nan")] * 3
            print(f"| {tick} | {rate:.0f} | {lat.size} of {a.states} | {q[0]:.2f} | {q[1]:.2f} | "
                  f"{q[2]:.2f} | {lat.max() if lat.size else float('nan'):.2f} |", flush=True)


if __name__ == "__main__":
    main()
