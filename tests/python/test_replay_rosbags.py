"""`bagger replay` / `bagger train` on a bag written by an independent tool (`rosbags`).

The bag holds std_msgs/Float64MultiArray topics (what other people's robots publish), in
rosbag2's MCAP layout as `rosbags` writes it. The decisions bagger writes are read back with
`mcap-ros2-support`, a reader independent of bagger.

Also a command-line helper for the Rust test tests/replay_rosbags.rs:
    python tests/python/test_replay_rosbags.py write BAG_DIR SPEC.json
where SPEC.json is {"t0_ns": int, "dt_ns": int, "states": [[..]], "novice": [[..]],
"expert": [[..]], "expert_delay_ns": int}.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def write_bag(bag_dir: Path, spec: dict) -> Path:
    """Writes /observation, /novice/command, /expert/command as Float64MultiArray with rosbags."""
    import numpy as np
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    F64 = ts.types["std_msgs/msg/Float64MultiArray"]
    Layout = ts.types["std_msgs/msg/MultiArrayLayout"]
    msgtype = "std_msgs/msg/Float64MultiArray"

    def msg(values: list[float]):
        return F64(layout=Layout(dim=[], data_offset=0), data=np.array(values, dtype=np.float64))

    t0, dt = int(spec["t0_ns"]), int(spec["dt_ns"])
    delay = int(spec.get("expert_delay_ns", 2_000_000))
    with Writer(bag_dir, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        obs = w.add_connection("/observation", msgtype, typestore=ts)
        nov = w.add_connection("/novice/command", msgtype, typestore=ts)
        exp = w.add_connection("/expert/command", msgtype, typestore=ts)
        for k, s in enumerate(spec["states"]):
            t = t0 + k * dt
            w.write(obs, t, ts.serialize_cdr(msg(s), msgtype))
            if spec.get("novice"):
                w.write(nov, t + 1_000_000, ts.serialize_cdr(msg(spec["novice"][k]), msgtype))
            if spec.get("expert"):
                w.write(exp, t + delay, ts.serialize_cdr(msg(spec["expert"][k]), msgtype))
    files = sorted(bag_dir.glob("*.mcap"))
    assert len(files) == 1, files
    return files[0]


def bagger_bin() -> Path:
    """$BAGGER_BIN, else the newer of target/release/bagger and target/debug/bagger."""
    if os.environ.get("BAGGER_BIN"):
        return Path(os.environ["BAGGER_BIN"])
    built = [p for p in (ROOT / "target/release/bagger", ROOT / "target/debug/bagger") if p.exists()]
    if not built:
        raise FileNotFoundError("build bagger first (cargo build), or set BAGGER_BIN")
    return max(built, key=lambda p: p.stat().st_mtime)


def synthetic_spec(n: int) -> dict:
    """An 11-d state walk; the expert is a smooth function, the novice a perturbed copy."""
    states, novice, expert = [], [], []
    for k in range(n):
        s = [math.sin(0.05 * k * (i + 1) + 0.3 * i) for i in range(11)]
        a = [math.tanh(s[0] - s[3]), math.tanh(s[1] * s[2])]
        states.append(s)
        expert.append(a)
        novice.append([a[0] + 0.3 * s[5] * s[7], a[1] - 0.2 * s[6]])
    return {"t0_ns": 1_700_000_000_000_000_000, "dt_ns": 20_000_000, "states": states, "novice": novice,
            "expert": expert}


def read_decisions(out_dir: Path) -> list[tuple[int, object]]:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    files = sorted(out_dir.rglob("*.mcap"))
    assert files, f"no MCAP under {out_dir}"
    res = []
    for f in files:
        with open(f, "rb") as fh:
            reader = make_reader(fh, decoder_factories=[DecoderFactory()])
            for schema, _channel, message, decoded in reader.iter_decoded_messages():
                assert schema.name == "bagger_msgs/msg/Decision", schema.name
                res.append((message.log_time, decoded))
    return res


def run(*args: str) -> subprocess.CompletedProcess:
    p = subprocess.run([str(bagger_bin()), *args], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, f"{args}: rc {p.returncode}\n{p.stdout}\n{p.stderr}"
    return p


def test_train_and_replay_a_rosbags_bag(tmp_path: Path) -> None:
    spec = synthetic_spec(400)
    bag = tmp_path / "foreign"
    mcap_file = write_bag(bag, spec)
    model = tmp_path / "model.safetensors"
    run("train", str(bag), "--out", str(model), "--seed", "3")
    assert model.stat().st_size > 0
    outs = []
    for i in range(2):
        out = tmp_path / f"out{i}"
        run("replay", str(mcap_file), "--model", str(model), "--seed", "5", "--out", str(out), "--tau", "0.15")
        outs.append(out)
    d0, d1 = read_decisions(outs[0]), read_decisions(outs[1])
    assert len(d0) == 400
    # Original timestamps: each decision carries its observation's log time and stamp.
    t0, dt = spec["t0_ns"], spec["dt_ns"]
    for k, (log_time, d) in enumerate(d0):
        assert log_time == t0 + k * dt
        assert d.header.stamp.sec * 1_000_000_000 + d.header.stamp.nanosec == t0 + k * dt
        assert (d.episode, d.step) == (0, k)
        assert d.source in (0, 1, 2)
        assert math.isfinite(d.mu) and d.sigma >= 0.0
        assert d.query == (d.source == 1)
        assert (d.source == 0) == (d.ucb <= d.tau)
    # Deterministic: same bag, model and seed, same decisions.
    assert [(d.source, d.mu, d.sigma, d.reason) for _, d in d0] == [(d.source, d.mu, d.sigma, d.reason) for _, d in d1]
    summary = json.loads((outs[0] / "summary.json").read_text())
    assert summary["steps"] == 400
    assert summary["queries"] == sum(1 for _, d in d0 if d.query)
    assert summary["labelled"] == 400 and summary["miss_rate"] is not None


def test_bad_bag_is_one_line_error(tmp_path: Path) -> None:
    spec = synthetic_spec(50)
    mcap_file = write_bag(tmp_path / "b", spec)
    data = mcap_file.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:20])
    p = subprocess.run([str(bagger_bin()), "replay", str(cut), "--out", str(tmp_path / "o")],
                       capture_output=True, text=True)
    assert p.returncode != 0
    lines = [line for line in p.stderr.strip().splitlines() if line.strip()]
    assert len(lines) == 1 and str(cut) in lines[0], p.stderr
    assert "panicked" not in p.stderr


if __name__ == "__main__":
    if len(sys.argv) == 4 and sys.argv[1] == "write":
        print(write_bag(Path(sys.argv[2]), json.loads(Path(sys.argv[3]).read_text())))
    else:
        sys.exit(__doc__)
