"""benches/security/run.sh's measurements (see there). Prints two markdown tables."""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import rclpy
from bagger_msgs.msg import Command, Observation
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

ROOT = Path(__file__).resolve().parents[2]
BAGGER = ROOT / "target/release/bagger"
PARAMS = ROOT / "config/reacher.yaml"


def startup_once(tmp: Path, secure: bool, i: int) -> float:
    env = dict(os.environ)
    args = [str(BAGGER), "arbiter", "--ros-args", "--params-file", str(PARAMS),
            "-p", "startup_wait_ms:=0.0", "-p", "obs_dim:=10", "-p", "act_dim:=2"]
    if secure:
        env.update(ROS_SECURITY_ENABLE="true", ROS_SECURITY_STRATEGY="Enforce",
                   ROS_SECURITY_KEYSTORE=str(tmp / "ks"))
        args += ["--enclave", "/bagger_arbiter"]
    log = tmp / f"startup-{'secure' if secure else 'plain'}-{i}.log"
    with log.open("w") as f:
        t0 = time.monotonic()
        p = subprocess.Popen(args, stdout=f, stderr=subprocess.STDOUT, env=env)
        try:
            while time.monotonic() - t0 < 60:
                if " up: " in log.read_text():
                    return time.monotonic() - t0
                if p.poll() is not None:
                    raise RuntimeError(f"arbiter exited: {log.read_text()[-2000:]}")
                time.sleep(0.005)
            raise RuntimeError("arbiter not up in 60 s")
        finally:
            p.terminate()
            p.wait(timeout=10)


class Monitor:
    """Receipt times of observations and the arbiter's commands, per (episode, step)."""

    def __init__(self) -> None:
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, args=["monitor"])
        self.node = Node("latency_monitor", context=self.ctx)
        q = QoSProfile(depth=100_000, reliability=ReliabilityPolicy.RELIABLE,
                       history=HistoryPolicy.KEEP_LAST)
        self.obs: dict[tuple[int, int], float] = {}
        self.cmd: dict[tuple[int, int], float] = {}
        self.node.create_subscription(Observation, "observation",
                                      lambda m: self.obs.setdefault((m.episode, m.step), time.monotonic()), q)
        self.node.create_subscription(Command, "command",
                                      lambda m: self.cmd.setdefault((m.episode, m.step), time.monotonic()), q)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        threading.Thread(target=self.ex.spin, daemon=True).start()

    def latencies_ms(self) -> list[float]:
        return [1e3 * (self.cmd[k] - t) for k, t in self.obs.items() if k in self.cmd]

    def close(self) -> None:
        self.ex.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.ctx)


def loop_once(tmp: Path, secure: bool, episodes: int) -> tuple[list[float], float]:
    out = tmp / f"loop-{'secure' if secure else 'plain'}"
    mon = Monitor()
    try:
        t0 = time.monotonic()
        r = subprocess.run([str(ROOT / "launch_scripts/demo.sh"), "--no-setup", "--task", "reacher",
                            "--episodes", str(episodes), "--out", str(out),
                            # the sim waits for the monitor's reader too: it sees every step
                            "--sim-subscribers", "4"]
                           + (["--secure"] if secure else []),
                           capture_output=True, text=True, timeout=900)
        wall = time.monotonic() - t0
        if r.returncode != 0:
            raise RuntimeError(f"demo.sh failed: {r.stdout[-2000:]}{r.stderr[-2000:]}")
        time.sleep(0.5)
        return mon.latencies_ms(), wall
    finally:
        mon.close()


def pct(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, int(q * len(s)))]


def main() -> int:
    reps, episodes = int(sys.argv[1]), int(sys.argv[2])
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        pol = str(ROOT / "config/security_policy.yaml")
        subprocess.run([str(BAGGER), "security", "create-keystore", str(tmp / "ks"), "--policy", pol],
                       check=True, capture_output=True)
        subprocess.run([str(BAGGER), "security", "create-enclave", str(tmp / "ks"), "/bagger_arbiter",
                        "--policy", pol], check=True, capture_output=True)
        start: dict[bool, list[float]] = {False: [], True: []}
        for i in range(reps):
            for secure in (False, True):
                start[secure].append(startup_once(tmp, secure, i))
        lat: dict[bool, tuple[list[float], float]] = {}
        for secure in (False, True):
            lat[secure] = loop_once(tmp, secure, episodes)
    load = os.getloadavg()[0]
    print(f"load average (1 min) at the end: {load:.2f}")
    print("\n| arbiter startup (process start to \"up\") | runs | median s | min s | max s |")
    print("|---|---|---|---|---|")
    for secure in (False, True):
        xs = start[secure]
        print(f"| {'DDS Security (enclave)' if secure else 'plain DDS'} | {len(xs)} | "
              f"{statistics.median(xs):.3f} | {min(xs):.3f} | {max(xs):.3f} |")
    print("\n| lockstep Reacher loop | steps | obs->command p50 ms | p99 ms | max ms | demo.sh wall s |")
    print("|---|---|---|---|---|---|")
    for secure in (False, True):
        xs, wall = lat[secure]
        print(f"| {'demo.sh --secure' if secure else 'demo.sh'} | {len(xs)} | {pct(xs, 0.5):.3f} | "
              f"{pct(xs, 0.99):.3f} | {max(xs):.3f} | {wall:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
