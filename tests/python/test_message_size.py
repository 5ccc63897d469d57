"""Huge messages cannot hurt the arbiter (issue 10, item 7): one 80 MB bagger_msgs/Command on
expert/command, from rclpy (Fast DDS) to a running `bagger arbiter`, inside an isolated network
namespace.

The user's report: the command never reached the arbiter, RustDDS logged 4,515 `max size (256)
exceeded` ERROR lines and the arbiter's memory went from 17 MB to 376 MB. What must hold now:
a few log lines at most, the arbiter's peak RSS (VmHWM) far below the message's size, the
oversized samples dropped with one warning (above the DDS sample limit) or counted as malformed
in /diagnostics (a sequence above the decoder's limit), and the arbiter still answering the
steps after them on the same topic.

Run by hand: launch_scripts/isolated.sh .venv/bin/python -m pytest tests/python/test_message_size.py
(BAGGER_BIN picks the binary; BAGGER_SIZE_REPORT=FILE writes the figures as JSON).
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import pytest
import rclpy

from bagger_msgs.msg import Command, EpisodeEvent
from ros_harness import ScriptedSim, start_nodes

HUGE_ELEMENTS = 10_000_000  # 80 MB of float64, the user's message: above the DDS limit
LONG_ELEMENTS = 70_000  # 560 KB: below every DDS limit, above the decoder's 65 536 elements
SETTLE_S = float(os.environ.get("BAGGER_SIZE_SETTLE_S", "20"))
# Peak memory may grow by at most this much over the arbiter's own peak before the message: the
# 80 MB message alone is 78 MiB (unpatched RustDDS grew by about 300 MiB). Growth, not an
# absolute figure (the release build idles at about 18 MiB).
MAX_RSS_GROWTH_KB = 32 * 1024
MAX_ERROR_LINES = 3


def vm_hwm_kb(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1])
    raise AssertionError("no VmHWM")


def vm_rss_kb(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise AssertionError("no VmRSS")


def malformed(sim: ScriptedSim) -> int | None:
    for arr in reversed(sim.diagnostics):
        for st in arr.status:
            for kv in st.values:
                if kv.key == "malformed_messages":
                    return int(kv.value)
    return None


@pytest.fixture()
def ros():
    rclpy.init()
    yield
    rclpy.shutdown()


def test_an_80_mb_command_neither_floods_the_log_nor_the_memory(isolated_dds, ros, tmp_path: Path,
                                                                monkeypatch) -> None:
    # The release build, the one users run (launch_scripts/setup.sh builds it): an unoptimised
    # build's peak grew by 37 MiB here with the patch in (30 -> 68 MiB), the release build's by 0.1.
    if not os.environ.get("BAGGER_BIN"):
        monkeypatch.setenv("BAGGER_BIN", str(Path(__file__).resolve().parents[2] / "target" / "release" / "bagger"))
    sim = ScriptedSim()
    arb, _ = start_nodes(sim, tmp_path, novice=False)
    try:
        pid = arb.p.pid
        sim.episode_event(EpisodeEvent.START, 0)
        sim.step(0, 0, timeout=20.0)
        sim.step(0, 1, timeout=20.0)
        rss_before = vm_rss_kb(pid)
        hwm_before = vm_hwm_kb(pid)
        errors_before = arb.text().count(" ERROR ")

        huge = Command()
        huge.header.stamp = sim.get_clock().now().to_msg()
        huge.episode, huge.step, huge.model_version = 0, 2, 0
        huge.data = [0.5] * HUGE_ELEMENTS
        t0 = time.monotonic()
        sim.exp_pub.publish(huge)
        del huge
        # A sequence a little too long for the decoder, on the same topic right after.
        long = Command()
        long.header.stamp = sim.get_clock().now().to_msg()
        long.episode, long.step, long.model_version = 0, 2, 0
        long.data = [0.5] * LONG_ELEMENTS
        sim.exp_pub.publish(long)
        # Let RustDDS receive (or refuse) it, and the writer repair whatever it asks for.
        sim.spin_until(lambda: False, SETTLE_S)
        settle = time.monotonic() - t0

        # The arbiter still answers, on the same expert/command topic (a reliable reader that
        # stalled on the huge sample would never deliver these).
        sim.step(0, 3, timeout=30.0)
        sim.step(0, 4, timeout=30.0)
        sim.spin_until(lambda: (malformed(sim) or 0) >= 1, 5.0)

        text = arb.text()
        error_lines = [line for line in text.splitlines() if " ERROR " in line]
        figures = {
            "binary": os.environ.get("BAGGER_BIN", "debug"),
            "elements": HUGE_ELEMENTS,
            "settle_s": round(settle, 1),
            "rss_before_kb": rss_before,
            "hwm_before_kb": hwm_before,
            "hwm_after_kb": vm_hwm_kb(pid),
            "error_lines": len(error_lines) - errors_before,
            "max_size_256_lines": text.count("max size (256) exceeded"),
            "malformed_messages": malformed(sim),
            "log_lines": len(text.splitlines()),
            "dropped_sample_warnings": text.count("Dropping sample"),
            "size_log_lines": [line for line in text.splitlines() if "size" in line.lower()][:5],
        }
        print(json.dumps(figures, indent=1))
        if os.environ.get("BAGGER_SIZE_REPORT"):
            Path(os.environ["BAGGER_SIZE_REPORT"]).write_text(json.dumps(figures, indent=1))
        assert figures["error_lines"] <= MAX_ERROR_LINES, error_lines[:5]
        assert figures["hwm_after_kb"] - figures["hwm_before_kb"] <= MAX_RSS_GROWTH_KB, figures
        # The 80 MB one is dropped by RustDDS (one warning), the 70 000-element one refused by
        # the decoder (a malformed message in /diagnostics).
        assert 1 <= figures["dropped_sample_warnings"] <= 2, figures
        assert figures["malformed_messages"] == 1, figures
    finally:
        arb.stop()
        sim.destroy_node()
