"""The launch scripts: --help, clear refusal of bad options, isolation, idempotent set-up."""

from __future__ import annotations

import subprocess

import pytest

from conftest import ROOT

SCRIPTS = ["setup.sh", "demo.sh", "test.sh", "isolated.sh"]


def sh(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([str(a) for a in args], capture_output=True, text=True, cwd=ROOT, timeout=timeout)


@pytest.mark.parametrize("script", SCRIPTS)
def test_every_script_has_help(script: str) -> None:
    out = sh(ROOT / "launch_scripts" / script, "--help")
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith(f"Usage: launch_scripts/{script}")


@pytest.mark.parametrize("script", ["setup.sh", "demo.sh", "test.sh"])
def test_unknown_option_is_refused(script: str) -> None:
    out = sh(ROOT / "launch_scripts" / script, "--no-such-option")
    assert out.returncode == 2
    assert "unknown option" in out.stderr


def test_demo_checks_its_arguments_before_doing_anything() -> None:
    out = sh(ROOT / "launch_scripts" / "demo.sh", "--task", "walker")
    assert out.returncode == 2 and "reacher, hopper or pusher" in out.stderr
    out = sh(ROOT / "launch_scripts" / "demo.sh", "--episodes", "0")
    assert out.returncode == 2 and "positive integer" in out.stderr


def test_isolated_has_only_loopback_with_multicast_and_passes_the_exit_code() -> None:
    iso = ROOT / "launch_scripts" / "isolated.sh"
    out = sh(iso, "ip", "-o", "link", "show")
    assert out.returncode == 0, out.stderr
    links = [line.split(":")[1].strip() for line in out.stdout.splitlines()]
    assert links == ["lo"]
    assert "MULTICAST" in out.stdout and "UP" in out.stdout
    route = sh(iso, "ip", "route", "show")
    assert "224.0.0.0/4 dev lo" in route.stdout
    assert sh(iso, "bash", "-c", "exit 7").returncode == 7


def test_setup_is_a_no_op_when_nothing_changed() -> None:
    # The suite runs after a set-up; a second one must find every stamp current.
    out = sh(ROOT / "launch_scripts" / "setup.sh", "--no-rust", "-q")
    assert out.returncode == 0, out.stderr
    assert "Python wheels up to date" in out.stdout
    assert "bagger_msgs up to date" in out.stdout
