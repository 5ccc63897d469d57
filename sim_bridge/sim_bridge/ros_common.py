"""rclpy plumbing shared by the nodes: QoS profiles of the contract, init/shutdown, signals."""

from __future__ import annotations

import os
import signal
import threading
from collections.abc import Iterator, Sequence
from contextlib import contextmanager

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions


def reliable(depth: int) -> QoSProfile:
    return QoSProfile(
        reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=depth
    )


def latched() -> QoSProfile:
    return QoSProfile(
        reliability=ReliabilityPolicy.RELIABLE,
        history=HistoryPolicy.KEEP_LAST,
        depth=1,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
    )


# docs/ARCHITECTURE.md, "Topics".
QOS_OBSERVATION = reliable(10)
QOS_COMMAND = reliable(10)
QOS_DECISION = reliable(100)
QOS_EPISODE = reliable(10)
QOS_STATUS = latched()


class Stop(Exception):
    """Raised in the main thread on SIGINT / SIGTERM so that every node shuts down cleanly."""


def _raise_stop(signum: int, _frame: object) -> None:
    raise Stop(signal.Signals(signum).name)


@contextmanager
def ros_node(name: str, ros_args: Sequence[str]) -> Iterator[tuple[Node, SingleThreadedExecutor]]:
    """Initialises rclpy with `ros_args` (--ros-args ...), makes a node, spins it on a thread.

    The caller's main thread runs the control loop; callbacks run on the executor thread.
    SIGINT and SIGTERM raise `Stop` in the main thread; the node is destroyed on the way out.
    """
    os.environ.setdefault("ROS_LOG_DIR", os.path.join(os.environ.get("TMPDIR", "/tmp"), "bagger-ros-log"))
    old_int = signal.signal(signal.SIGINT, _raise_stop)
    old_term = signal.signal(signal.SIGTERM, _raise_stop)
    context = rclpy.Context()
    rclpy.init(args=list(ros_args), context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = Node(name, context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    thread = threading.Thread(target=_spin, args=(executor,), name=f"{name}-spin", daemon=True)
    thread.start()
    try:
        yield node, executor
    finally:
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        context.try_shutdown()
        thread.join(timeout=2.0)
        signal.signal(signal.SIGINT, old_int)
        signal.signal(signal.SIGTERM, old_term)


def _spin(executor: SingleThreadedExecutor) -> None:
    try:
        executor.spin()
    except Exception:  # the context was shut down under it: nothing left to spin
        pass
