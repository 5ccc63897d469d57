"""sim_bridge.bags reads QueriedSample records from MCAP, also from a file cut off mid-write."""

from __future__ import annotations

from pathlib import Path

from mcap_ros2.writer import Writer

from sim_bridge.bags import QUERY_SCHEMA, mcap_files, read_queries

ROOT = Path(__file__).resolve().parents[2]


def msgdef() -> str:
    """The ros2msg schema text: QueriedSample.msg followed by the definitions it uses."""
    venv_share = ROOT / ".venv" / "share"
    parts = [(ROOT / "msg" / "msg" / "QueriedSample.msg").read_text()]
    for name, path in [
        ("std_msgs/Header", venv_share / "std_msgs" / "msg" / "Header.msg"),
        ("builtin_interfaces/Time", venv_share / "builtin_interfaces" / "msg" / "Time.msg"),
    ]:
        parts.append("=" * 80 + f"\nMSG: {name}\n" + path.read_text())
    return "\n".join(parts)


def write_bag(path: Path, n: int, chunk_size: int = 1 << 20) -> None:
    with path.open("wb") as f:
        w = Writer(f, chunk_size=chunk_size)
        schema = w.register_msgdef(QUERY_SCHEMA, msgdef())
        for i in range(n):
            w.write_message("/queries", schema, {
                "header": {"stamp": {"sec": i, "nanosec": 0}, "frame_id": "sim"},
                "episode": i // 50, "step": i % 50, "model_version": i // 50,
                "observation": [float(i)] * 10, "expert_action": [0.1, -0.2],
                "novice_action": [], "mu": 0.0, "sigma": 0.0,
            }, log_time=i)
        w.finish()


def test_reads_every_query(tmp_path: Path) -> None:
    write_bag(tmp_path / "a.mcap", 120)
    qs = read_queries(mcap_files(tmp_path))
    assert len(qs) == 120
    assert (qs[0].episode, qs[0].step) == (0, 0)
    assert (qs[-1].episode, qs[-1].step, qs[-1].model_version) == (2, 19, 2)
    assert qs[7].observation == (7.0,) * 10 and qs[7].expert_action == (0.1, -0.2)


def test_cut_off_file_keeps_its_complete_chunks(tmp_path: Path) -> None:
    full = tmp_path / "full.mcap"
    write_bag(full, 400, chunk_size=2048)  # many small chunks
    data = full.read_bytes()
    cut = tmp_path / "cut" / "cut.mcap"
    cut.parent.mkdir()
    cut.write_bytes(data[: len(data) // 2])
    qs = read_queries([cut])
    assert 0 < len(qs) < 400
    assert [(q.episode, q.step) for q in qs] == [(i // 50, i % 50) for i in range(len(qs))]
