"""command_mac: the sim's check of the arbiter's command tags (src/security/command_mac.rs)."""

from pathlib import Path
from types import SimpleNamespace

import pytest

from sim_bridge import command_mac

ROOT = Path(__file__).resolve().parents[2]


def _cmd(frame: str, episode=1, step=2, model_version=3, data=(0.5,)):
    return SimpleNamespace(
        header=SimpleNamespace(frame_id=frame), episode=episode, step=step,
        model_version=model_version, data=list(data),
    )


def test_same_tag_as_the_rust_side():
    # tests/python_support/command_mac_vector.txt is asserted by the Rust unit test too.
    want = (ROOT / "tests/python_support/command_mac_vector.txt").read_text().strip()
    assert command_mac.tag(b"0123456789abcdef0123456789abcdef", 1, 2, 3, [0.5], "") == want


def test_verify_refuses_untagged_forged_and_replayed(tmp_path):
    key = bytes(range(32))
    good = _cmd("sim" + command_mac.TAG_MARK + command_mac.tag(key, 1, 2, 3, [0.5], "sim"))
    assert command_mac.verify(key, good)
    assert not command_mac.verify(key, _cmd("sim"))
    assert not command_mac.verify(key, _cmd(good.header.frame_id, step=3))
    assert not command_mac.verify(key, _cmd(good.header.frame_id, data=(0.6,)))
    assert not command_mac.verify(bytes(32), good)
    p = tmp_path / "k"
    p.write_text(key.hex() + "\n")
    assert command_mac.load_key(p) == key
    p.write_text("zz")
    with pytest.raises(ValueError, match="not a key"):
        command_mac.load_key(p)
