"""Reading the arbiter's MCAP recordings from Python (mcap + mcap-ros2-support).

The arbiter records every query as bagger_msgs/msg/QueriedSample (schema = msg/QueriedSample.msg,
ros2msg encoding, rosbag2 conventions). A file cut off by kill -9 is read up to its last
complete message.
"""

from __future__ import annotations

import logging
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mcap.exceptions import EndOfFile, McapError
from mcap.reader import NonSeekingReader
from mcap_ros2.decoder import DecoderFactory

log = logging.getLogger("sim_bridge.bags")

QUERY_SCHEMA = "bagger_msgs/msg/QueriedSample"


@dataclass(frozen=True)
class Query:
    episode: int
    step: int
    model_version: int
    observation: tuple[float, ...]
    expert_action: tuple[float, ...]
    topic: str


def mcap_files(root: Path) -> list[Path]:
    return sorted(root.rglob("*.mcap")) if root.is_dir() else [root]


def iter_messages(path: Path, schema_name: str) -> Iterator[tuple[str, Any]]:
    """(topic, decoded message) for every message of `schema_name` in one file."""
    with path.open("rb") as f:
        reader = NonSeekingReader(f, decoder_factories=[DecoderFactory()])
        try:
            for schema, channel, _msg, decoded in reader.iter_decoded_messages(log_time_order=False):
                if schema is not None and schema.name == schema_name:
                    yield channel.topic, decoded
        except EndOfFile:
            # No footer: the writer was stopped before it closed the file. Every complete
            # record before the end has been read.
            log.debug("%s ends without a footer (not closed by its writer)", path)
        except (McapError, EOFError, ValueError, struct.error) as err:
            log.warning("%s: stopped at a damaged or cut-off record (%s)", path, err)


def read_queries(paths: Iterable[Path]) -> list[Query]:
    out = []
    for p in paths:
        for topic, m in iter_messages(p, QUERY_SCHEMA):
            out.append(Query(int(m.episode), int(m.step), int(m.model_version),
                             tuple(m.observation), tuple(m.expert_action), topic))
    return out
