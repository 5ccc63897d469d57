"""`bagger recover` on a bag bagger wrote and a crash cut off, read back by independent tools.

The bag is `bagger replay`'s decisions bag (written by bagger's BagWriter), cut off the way a
`kill -9` leaves it: (a) in its summary (after the last chunk and its message indexes), and
(b) inside its chunk. Before recovery rosbags' AnyReader and the `mcap` package's seeking
reader refuse the file; after it both open it, with the messages the cut-off file held (counted
by mcap's streaming reader on the cut-off bytes, which reads up to the damage).
"""

from __future__ import annotations

import io
import shutil
import struct
import subprocess
from pathlib import Path

import pytest

from test_replay_rosbags import bagger_bin, run, synthetic_spec, write_bag


def records(buf: bytes) -> list[tuple[int, int, int]]:
    """Top-level MCAP records: (offset, opcode, end), up to the data end."""
    out, pos = [], 8
    while pos + 9 <= len(buf):
        op = buf[pos]
        (length,) = struct.unpack_from("<Q", buf, pos + 1)
        out.append((pos, op, pos + 9 + length))
        if op == 0x0F:
            break
        pos += 9 + length
    return out


def streamed(buf: bytes) -> list[tuple[int, bytes]]:
    """(log_time, data) of each message a streaming reader gets before the damage."""
    from mcap.exceptions import McapError
    from mcap.records import Message
    from mcap.stream_reader import StreamReader

    out = []
    try:
        for r in StreamReader(io.BytesIO(buf), skip_magic=False).records:
            if isinstance(r, Message):
                out.append((r.log_time, bytes(r.data)))
    except (McapError, EOFError, struct.error, ValueError):
        pass
    return out


def seek_read(path: Path) -> list[tuple[int, bytes]]:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        msgs = [(m.log_time, bytes(m.data)) for _, _, m in reader.iter_messages()]
        assert summary.statistics.message_count == len(msgs)
        return msgs


def any_reader_count(bag: Path) -> int:
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as r:
        return sum(1 for _ in r.messages())


@pytest.fixture(scope="module")
def decisions_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("recover")
    spec = synthetic_spec(300)
    mcap_file = write_bag(tmp / "foreign", spec)
    model = tmp / "model.safetensors"
    run("train", str(tmp / "foreign"), "--out", str(model), "--seed", "3")
    out = tmp / "out"
    run("replay", str(mcap_file), "--model", str(model), "--seed", "5", "--out", str(out), "--tau", "0.15")
    bag = out / "decisions"
    assert (bag / "metadata.yaml").exists() and list(bag.glob("*.mcap")), list(out.rglob("*"))
    return bag


@pytest.mark.parametrize("where", ["summary", "chunk"])
def test_a_cut_off_bag_opens_in_rosbags_and_mcap_after_recover(decisions_bag: Path, tmp_path: Path, where: str) -> None:
    bag = tmp_path / "decisions"
    shutil.copytree(decisions_bag, bag)
    (f,) = sorted(bag.glob("*.mcap"))
    full = f.read_bytes()
    whole = seek_read(f)
    assert len(whole) == 300
    recs = records(full)
    chunks = [r for r in recs if r[1] == 0x06]
    assert chunks, recs
    if where == "summary":
        data_end = recs[-1]
        assert data_end[1] == 0x0F
        cut = data_end[2] + 40  # a kill -9 while the summary was being written
    else:
        start, _, end = chunks[-1]
        cut = (start + end) // 2
    f.write_bytes(full[:cut])
    before = streamed(full[:cut])
    # The ROS tools refuse the cut-off file.
    from mcap.exceptions import McapError
    from rosbags.highlevel import AnyReaderError

    with pytest.raises(AnyReaderError):
        any_reader_count(bag)
    with pytest.raises((McapError, AssertionError, EOFError, ValueError)):
        seek_read(f)

    p = subprocess.run([str(bagger_bin()), "recover", str(bag)], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, f"rc {p.returncode}\n{p.stdout}\n{p.stderr}"
    assert f"{f.name}: cut off: rewritten with {len(before)} messages" in p.stdout, p.stdout
    assert (bag / (f.name + ".orig")).read_bytes() == full[:cut]

    got = seek_read(f)
    assert got == before == whole[: len(before)]
    assert any_reader_count(bag) == len(before)
    if where == "summary":
        assert len(got) == 300
    meta = (bag / "metadata.yaml").read_text()
    assert f"message_count: {len(before)}" in meta, meta

    # A second run changes nothing.
    bytes_after = f.read_bytes()
    p2 = subprocess.run([str(bagger_bin()), "recover", str(bag)], capture_output=True, text=True, timeout=120)
    assert p2.returncode == 0, p2.stdout + p2.stderr
    assert "unchanged" in p2.stdout and "0 rewritten" in p2.stdout, p2.stdout
    assert f.read_bytes() == bytes_after
