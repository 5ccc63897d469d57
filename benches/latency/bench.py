"""Observation -> command latency through `bagger arbiter` (with `bagger novice`, M = 32) vs a
plain rclpy relay, side by side in the same run: one rclpy node publishes observations (and the
expert's command) at RATE Hz and receives both the arbiter's `command` and the relay's
`relay/command`. Prints p50 / p99 / max and deadline misses (no command within one period).

Run inside an isolated network namespace: benches/latency/run.sh [SECONDS] [RATE]."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import rclpy

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tests" / "python"))
from ros_harness import ScriptedSim, reliable, state  # noqa: E402

from bagger_msgs.msg import Command, Observation  # noqa: E402
from rclpy.node import Node  # noqa: E402


def main() -> None:
    seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 60.0
    rate = float(sys.argv[2]) if len(sys.argv) > 2 else 1000.0
    rclpy.init()
    sim = ScriptedSim()
    sim.wait_for_arbiter()
    assert sim.spin_until(lambda: sim.count_subscribers("observation") >= 3, 30), "relay/novice missing"
    # Episode 0 trains a model, so that M = 32 dropout passes gate every step after.
    for k in range(60):
        sim.step(0, k)
    sim.end_episode_and_wait(0, 60)
    # Real-time mode: the status comes at once, the model when trained.
    assert sim.spin_until(lambda: sim.status.model_version >= 1, 60), "no model"
    expert = sim.expert
    sim.destroy_node()

    # A lean measuring node: publishes observation + expert command, times both paths.
    node = Node("latency_probe")
    obs_pub = node.create_publisher(Observation, "observation", reliable(100))
    exp_pub = node.create_publisher(Command, "expert/command", reliable(100))
    relay_rx: dict = {}
    arb_rx: dict = {}
    sent: dict = {}
    node.create_subscription(Command, "relay/command",
                             lambda m: relay_rx.setdefault(m.step, time.perf_counter_ns()), reliable(100))
    node.create_subscription(Command, "command",
                             lambda m: arb_rx.setdefault(m.step, time.perf_counter_ns()), reliable(100))
    t_wait = time.monotonic() + 10
    while time.monotonic() < t_wait and (node.count_publishers("command") < 1
                                         or node.count_publishers("relay/command") < 1):
        rclpy.spin_once(node, timeout_sec=0.01)
    time.sleep(1.0)
    period = 1e9 / rate
    n = int(seconds * rate)
    e = 1
    states = [state(e, k) for k in range(500)]
    acts = [expert.act(np.asarray(x)) for x in states]
    t_next = time.perf_counter_ns()
    o = Observation()
    c = Command()
    o.episode = c.episode = e
    for k in range(n):
        while time.perf_counter_ns() < t_next:
            rclpy.spin_once(node, timeout_sec=0)
        st = states[k % len(states)]
        o.step = c.step = k
        o.data = st
        c.data = acts[k % len(states)]
        sent[k] = time.perf_counter_ns()
        obs_pub.publish(o)
        exp_pub.publish(c)
        rclpy.spin_once(node, timeout_sec=0)
        t_next += period
    end = time.perf_counter_ns() + 500_000_000
    while time.perf_counter_ns() < end:
        rclpy.spin_once(node, timeout_sec=0.001)

    def stats(rx: dict) -> tuple:
        lat = np.array([(rx[key] - t) / 1e6 for key, t in sent.items() if key in rx])
        missing = len(sent) - len(lat)
        misses = int((lat > period / 1e6).sum()) + missing
        return (np.percentile(lat, 50), np.percentile(lat, 99), lat.max(), misses, missing)

    print(f"\n{n} observations at {rate:.0f} Hz ({seconds:.0f} s); deadline = one period "
          f"({period / 1e6:.3f} ms)")
    print(f"{'path':<22}{'p50 ms':>9}{'p99 ms':>9}{'max ms':>9}{'misses':>8}{'lost':>6}")
    r = stats(relay_rx)
    a = stats(arb_rx)
    for name, s in (("plain rclpy relay", r), ("bagger arbiter", a)):
        print(f"{name:<22}{s[0]:>9.3f}{s[1]:>9.3f}{s[2]:>9.3f}{s[3]:>8d}{s[4]:>6d}")
    print(f"arbiter - relay: p50 {a[0] - r[0]:+.3f} ms, p99 {a[1] - r[1]:+.3f} ms "
          f"(ratio p99 {a[1] / r[1]:.2f})")
    node.destroy_node()
    rclpy.shutdown()


if __name__ == "__main__":
    main()
