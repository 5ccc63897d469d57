"""Command authentication (issue 11): the robot side of src/security/command_mac.rs.

rclpy (the PyPI wheels) cannot join a DDS Security domain and does not tell a subscriber which
writer sent a sample, so the sim cannot pin `command` to the arbiter's writer. Instead the
arbiter tags each command with HMAC-SHA256 under a key shared with the sim (a file of hex digits
named by BAGGER_COMMAND_KEY), appended to header.frame_id as `#mac=<hex>`; the sim applies only
commands whose tag verifies.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import struct
from pathlib import Path

from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

# The robot's `command` reader when tags are checked: keep all. The writers of a topic share a
# keep-last reader's history (Fast DDS: depth per instance), so a burst of 10 forged commands
# pushed the arbiter's command out before the sim took and checked it, and the lockstep run
# stalled (issue 11: a rogue publishing 12 steps ahead per observation).
QOS_CHECKED_COMMAND = QoSProfile(reliability=ReliabilityPolicy.RELIABLE,
                                 history=HistoryPolicy.KEEP_ALL)

KEY_ENV = "BAGGER_COMMAND_KEY"
TAG_MARK = "#mac="


def load_key(path: str | os.PathLike[str]) -> bytes:
    text = Path(path).read_text().strip()
    try:
        key = bytes.fromhex(text)
    except ValueError as e:
        raise ValueError(f"{path}: not a key (hex digits): {e}") from None
    if len(key) < 16:
        raise ValueError(f"{path}: not a key (at least 32 hex digits)")
    return key


def key_from_env() -> bytes | None:
    """The key BAGGER_COMMAND_KEY names, or None when it is unset or empty."""
    p = os.environ.get(KEY_ENV, "")
    return load_key(p) if p else None


def mac_input(episode: int, step: int, model_version: int, data, frame: str) -> bytes:
    values = [float(x) for x in data]
    return (
        b"bagger-command-v1\0"
        + struct.pack("<IIQQ", episode, step, model_version, len(values))
        + struct.pack(f"<{len(values)}d", *values)
        + frame.encode()
    )


def tag(key: bytes, episode: int, step: int, model_version: int, data, frame: str) -> str:
    return hmac.new(key, mac_input(episode, step, model_version, data, frame), hashlib.sha256).hexdigest()


def verify(key: bytes, msg) -> bool:
    """Whether a bagger_msgs/Command carries a valid tag."""
    frame, sep, got = msg.header.frame_id.rpartition(TAG_MARK)
    if not sep:
        return False
    want = tag(key, msg.episode, msg.step, msg.model_version, msg.data, frame)
    return hmac.compare_digest(want, got)
