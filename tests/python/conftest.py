"""Shared pytest setup for tests/python: paths, and a guard that keeps DDS on loopback."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def network_is_isolated() -> bool:
    """True inside a network namespace whose only interface is loopback (launch_scripts/isolated.sh)."""
    try:
        out = subprocess.run(["ip", "-o", "link", "show"], capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return False
    names = [line.split(":")[1].strip() for line in out.splitlines() if ":" in line]
    return names == ["lo"]


@pytest.fixture
def isolated_dds() -> None:
    """Tests that start DDS participants use this: they run only inside isolated.sh."""
    if not network_is_isolated():
        pytest.skip("starts DDS participants: run inside launch_scripts/isolated.sh (test.sh does)")
    os.environ.setdefault("ROS_LOG_DIR", "/tmp/bagger-ros-log")
