"""Bring your own novice: a policy that is not `bagger novice`, gated by the arbiter.

A small NumPy MLP (one tanh hidden layer, full-batch Adam) trained on the training set D that
`bagger export RECORD_DIR --out D.npz` writes, served as a ROS 2 node: for every
bagger_msgs/Observation on `observation` it publishes a bagger_msgs/Command on
`novice/command` stamped with the observation's (episode, step).

The arbiter takes a novice command only when it carries the version of the model that gates
the step (`Command.model_version`, README "Topics"): this node reads it from the latched
`arbiter/status` and stamps every command with the latest. The gate itself is the arbiter's:
its error predictor psi was trained on the errors of the arbiter's own novice on D, so the
bound mu + k sigma <= tau is about that novice; a novice of your own is gated by it soundly
when it is at least as close to the expert on D (this script prints its own error on D so
that you can compare with `bagger train`'s `novice val loss`).

    .venv/bin/python sim_bridge/examples/numpy_novice.py --data D.npz --ros-args -r __ns:=/robot1

Replace `MlpPolicy` by your own (PyTorch, ONNX Runtime, ...): the node only needs
`act(state) -> action`.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from pathlib import Path

import numpy as np


class MlpPolicy:
    """state -> action: inputs standardised with D's mean and std, one tanh hidden layer."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: int, seed: int) -> None:
        rng = np.random.default_rng(seed)
        self.w1 = rng.standard_normal((obs_dim, hidden)) / np.sqrt(obs_dim)
        self.b1 = np.zeros(hidden)
        self.w2 = rng.standard_normal((hidden, act_dim)) / np.sqrt(hidden)
        self.b2 = np.zeros(act_dim)
        self.mean = np.zeros(obs_dim)
        self.std = np.ones(obs_dim)

    def params(self) -> list[np.ndarray]:
        return [self.w1, self.b1, self.w2, self.b2]

    def act(self, state: np.ndarray) -> np.ndarray:
        h = np.tanh(((state - self.mean) / self.std) @ self.w1 + self.b1)
        return h @ self.w2 + self.b2

    def fit(self, x: np.ndarray, y: np.ndarray, steps: int, lr: float = 1e-2) -> float:
        """Full-batch Adam on the mean squared error; returns the final MSE."""
        self.mean = x.mean(axis=0)
        self.std = np.where(x.std(axis=0) > 1e-8, x.std(axis=0), 1.0)
        xs = (x - self.mean) / self.std
        m = [np.zeros_like(p) for p in self.params()]
        v = [np.zeros_like(p) for p in self.params()]
        n = len(x)
        for t in range(1, steps + 1):
            h = np.tanh(xs @ self.w1 + self.b1)
            err = h @ self.w2 + self.b2 - y
            g_out = 2.0 * err / n
            g_h = (g_out @ self.w2.T) * (1.0 - h * h)
            grads = [xs.T @ g_h, g_h.sum(axis=0), h.T @ g_out, g_out.sum(axis=0)]
            for i, (p, g) in enumerate(zip(self.params(), grads, strict=True)):
                m[i] = 0.9 * m[i] + 0.1 * g
                v[i] = 0.999 * v[i] + 0.001 * g * g
                p -= lr * (m[i] / (1 - 0.9**t)) / (np.sqrt(v[i] / (1 - 0.999**t)) + 1e-8)
        return float(np.mean((self.act(x) - y) ** 2))


def train(data: Path, hidden: int, steps: int, seed: int) -> MlpPolicy:
    with np.load(data) as d:
        x, y = d["states"], d["expert_actions"]
        episodes = len(set(d["episode"].tolist()))
    if len(x) == 0:
        raise SystemExit(f"{data}: no queries")
    # 20 % of D held out, to print an honest error (the policy then trains on all of D).
    rng = np.random.default_rng(seed)
    held = rng.random(len(x)) < 0.2
    probe = MlpPolicy(x.shape[1], y.shape[1], hidden, seed)
    probe.fit(x[~held], y[~held], steps)
    held_mse = float(np.mean((probe.act(x[held]) - y[held]) ** 2)) if held.any() else float("nan")
    policy = MlpPolicy(x.shape[1], y.shape[1], hidden, seed)
    t0 = time.perf_counter()
    mse = policy.fit(x, y, steps)
    print(f"[numpy_novice] trained on {len(x)} queries of {episodes} episodes in "
          f"{time.perf_counter() - t0:.2f} s: MSE on D {mse:.5f}, held-out (20 %) {held_mse:.5f}", flush=True)
    return policy


def serve(policy: MlpPolicy, ros_args: list[str], clip: tuple[np.ndarray, np.ndarray] | None) -> int:
    import rclpy
    from bagger_msgs.msg import ArbiterStatus, Command, Observation
    from rclpy.executors import ExternalShutdownException
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    reliable = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=10)
    latched = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=1,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    rclpy.init(args=["numpy_novice", *ros_args])
    node = Node("numpy_novice")
    pub = node.create_publisher(Command, "novice/command", reliable)
    version = [0]
    counts = {"answered": 0, "rejected": 0}
    lock = threading.Lock()

    def on_status(m: ArbiterStatus) -> None:
        with lock:
            if int(m.model_version) != version[0]:
                node.get_logger().info(f"arbiter model version {m.model_version}: stamping it")
            version[0] = int(m.model_version)

    def on_obs(m: Observation) -> None:
        state = np.asarray(m.data, dtype=np.float64)
        if state.shape != policy.mean.shape or not np.all(np.isfinite(state)):
            counts["rejected"] += 1
            return
        action = policy.act(state)
        if clip is not None:
            action = np.clip(action, clip[0], clip[1])
        out = Command()
        out.header.stamp = node.get_clock().now().to_msg()
        out.episode, out.step = m.episode, m.step
        with lock:
            out.model_version = version[0]
        out.data = [float(a) for a in action]
        pub.publish(out)
        counts["answered"] += 1

    node.create_subscription(ArbiterStatus, "arbiter/status", on_status, latched)
    node.create_subscription(Observation, "observation", on_obs, reliable)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        print(f"[numpy_novice] answered {counts['answered']}, rejected {counts['rejected']}", flush=True)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def main(argv: list[str]) -> int:
    own, ros = (argv[: argv.index("--ros-args")], argv[argv.index("--ros-args"):]) if "--ros-args" in argv \
        else (argv, [])
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, required=True, help="D as `bagger export` writes it (.npz)")
    p.add_argument("--hidden", type=int, default=64)
    p.add_argument("--steps", type=int, default=3000, help="Adam steps (full batch)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--low", type=float, default=-1.0, help="clip actions to [low, high] (Reacher: -1, 1)")
    p.add_argument("--high", type=float, default=1.0)
    a = p.parse_args(own)
    policy = train(a.data, a.hidden, a.steps, a.seed)
    act_dim = policy.b2.shape[0]
    return serve(policy, ros, (np.full(act_dim, a.low), np.full(act_dim, a.high)))


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
