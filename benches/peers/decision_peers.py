#!/usr/bin/env python3
"""NumPy and onnxruntime peers of one BAgger decision, on the very psi that
benches/decision_peers.rs trained and wrote to psi.json (same weights, same M, same dropout):
standardise the state, M stochastic passes (dropout kept on) as one batched product per layer,
mu + k sigma of the M outputs. Timed call by call (p50), as the Rust side times its decision.

Both peers are checked against Rust's deterministic output of the same state first (dropout
off), so a mismatch of weights or layout stops the run.

Usage: decision_peers.py DIR [CALLS]. Prints one JSON object per line.
"""
import json
import os
import sys
import time

import numpy as np


def load(d):
    with open(os.path.join(d, "psi.json")) as f:
        p = json.load(f)
    layers = [(np.array(lay["w"], dtype=np.float64), np.array(lay["b"], dtype=np.float64)) for lay in p["layers"]]
    return p, layers


def deterministic(p, layers, s):
    h = (np.asarray(s) - np.asarray(p["x_mean"])) / np.asarray(p["x_scale"])
    for i, (w, b) in enumerate(layers):
        h = w @ h + b
        if i < len(layers) - 1:
            h = np.maximum(h, 0.0)
    return float(h[0]) * p["y_scale"] + p["y_mean"]


def numpy_decision(p, layers, rng):
    xm, xs = np.asarray(p["x_mean"]), np.asarray(p["x_scale"])
    m, keep = p["samples"], 1.0 - p["dropout"]
    ym, ys, k, sc = p["y_mean"], p["y_scale"], p["k"], p["sigma_scale"]
    (w0, b0), *mid, (wl, bl) = layers

    def decide(x):
        h = np.maximum(w0 @ ((x - xm) / xs) + b0, 0.0)
        a = h[:, None] * ((rng.random((h.shape[0], m)) < keep) / keep)
        for w, b in mid:
            a = np.maximum(w @ a + b[:, None], 0.0) * ((rng.random((w.shape[0], m)) < keep) / keep)
        out = (wl @ a + bl[:, None])[0] * ys + ym
        return out.mean() + k * sc * out.std(ddof=1)

    return decide


def onnx_model(p, layers):
    """The decision as one ONNX graph: state (11,) -> ucb (scalar), masks drawn in the graph
    (Dropout in training mode, the ONNX way of keeping dropout on at inference)."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    m = p["samples"]
    nodes, inits = [], []

    def const(name, arr):
        inits.append(numpy_helper.from_array(np.asarray(arr, dtype=np.float32), name))
        return name

    const("xm", p["x_mean"])
    const("xs", p["x_scale"])
    inits.append(numpy_helper.from_array(np.array([1, len(p["x_mean"])], dtype=np.int64), "shape1"))
    inits.append(numpy_helper.from_array(np.array([m, 1], dtype=np.int64), "rep"))
    inits.append(numpy_helper.from_array(np.array(p["dropout"], dtype=np.float32), "ratio"))
    inits.append(numpy_helper.from_array(np.array(True), "train"))
    nodes += [
        helper.make_node("Sub", ["x", "xm"], ["xc"]),
        helper.make_node("Div", ["xc", "xs"], ["xn"]),
        helper.make_node("Reshape", ["xn", "shape1"], ["x1"]),
    ]
    cur = "x1"
    for i, (w, b) in enumerate(layers):
        const(f"w{i}", w)
        const(f"b{i}", b)
        nodes.append(helper.make_node("Gemm", [cur, f"w{i}", f"b{i}"], [f"z{i}"], transB=1))
        cur = f"z{i}"
        if i < len(layers) - 1:
            nodes.append(helper.make_node("Relu", [cur], [f"r{i}"]))
            cur = f"r{i}"
            if i == 0:  # the first layer is shared by the M passes: tile, then drop
                nodes.append(helper.make_node("Tile", [cur, "rep"], ["tiled"]))
                cur = "tiled"
            nodes.append(helper.make_node("Dropout", [cur, "ratio", "train"], [f"d{i}"]))
            cur = f"d{i}"
    const("ym", p["y_mean"])
    const("ys", p["y_scale"])
    const("kc", p["k"] * p["sigma_scale"])
    const("bessel", m / (m - 1))
    nodes += [
        helper.make_node("Mul", [cur, "ys"], ["o1"]),
        helper.make_node("Add", ["o1", "ym"], ["o"]),
        helper.make_node("ReduceMean", ["o"], ["mu"], keepdims=0),
        helper.make_node("Sub", ["o", "mu"], ["dev"]),
        helper.make_node("Mul", ["dev", "dev"], ["dev2"]),
        helper.make_node("ReduceMean", ["dev2"], ["var0"], keepdims=0),
        helper.make_node("Mul", ["var0", "bessel"], ["var"]),
        helper.make_node("Sqrt", ["var"], ["sd"]),
        helper.make_node("Mul", ["sd", "kc"], ["ksd"]),
        helper.make_node("Add", ["mu", "ksd"], ["ucb"]),
    ]
    n_in = len(p["x_mean"])
    g = helper.make_graph(
        nodes,
        "bagger_decision",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, [n_in])],
        [helper.make_tensor_value_info("ucb", TensorProto.FLOAT, [])],
        inits,
    )
    model = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    return model


def p50(f, x, calls):
    for _ in range(1000):
        f(x)
    t = []
    for _ in range(calls):
        t0 = time.perf_counter_ns()
        f(x)
        t.append(time.perf_counter_ns() - t0)
    return float(np.median(t)) * 1e-9


def main():
    d = sys.argv[1]
    calls = int(sys.argv[2]) if len(sys.argv) > 2 else 20000
    p, layers = load(d)
    s = np.asarray(p["state"], dtype=np.float64)
    det = deterministic(p, layers, s)
    assert abs(det - p["deterministic"]) <= 1e-9 * max(1.0, abs(det)), (det, p["deterministic"])
    out = lambda r: print(json.dumps(r), flush=True)  # noqa: E731
    rng = np.random.default_rng(0)
    nd = numpy_decision(p, layers, rng)
    out({"bench": "decision", "impl": "numpy", "seconds": p50(nd, s, calls), "numpy": np.__version__})
    try:
        import onnxruntime as ort
    except ImportError:
        out({"bench": "decision", "impl": "onnxruntime", "seconds": None, "note": "onnxruntime not installed"})
        return
    model = onnx_model(p, layers)
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    sess = ort.InferenceSession(model.SerializeToString(), so, providers=["CPUExecutionProvider"])
    s32 = s.astype(np.float32)
    # dropout off (ratio 0) reproduces the deterministic output: same weights, same layout
    ratio0 = onnx_model({**p, "dropout": 0.0}, layers)
    s0 = ort.InferenceSession(ratio0.SerializeToString(), so, providers=["CPUExecutionProvider"])
    det_ort = float(s0.run(None, {"x": s32})[0]) - 0.0
    # with ratio 0 the M outputs are equal: the UCB is the deterministic output (sd = 0)
    assert abs(det_ort - det) <= 1e-4 * max(1.0, abs(det)), (det_ort, det)
    run = sess.run
    feed = {"x": s32}
    out(
        {
            "bench": "decision",
            "impl": "onnxruntime",
            "seconds": p50(lambda _x: run(None, feed), s32, calls),
            "onnxruntime": ort.__version__,
        }
    )


if __name__ == "__main__":
    main()
