"""A plain rclpy relay doing no work: observation -> Command on TOPIC (argv[1], default
relay/command); benches/latency/run.sh runs it with PY_RELAY=1 on relay_py/command."""

import sys

import rclpy
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from bagger_msgs.msg import Command, Observation

QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
                 history=HistoryPolicy.KEEP_LAST, depth=10)


def main() -> None:
    rclpy.init()
    node = Node("plain_relay")
    topic = sys.argv[1] if len(sys.argv) > 1 else "relay/command"
    pub = node.create_publisher(Command, topic, QOS)

    def on_obs(o: Observation) -> None:
        c = Command()
        c.header = o.header
        c.episode, c.step, c.data = o.episode, o.step, [0.0, 0.0]
        pub.publish(c)

    node.create_subscription(Observation, "observation", on_obs, QOS)
    try:
        rclpy.spin(node)
    except KeyboardInterrupt:
        pass


if __name__ == "__main__":
    main()
