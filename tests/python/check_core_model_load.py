#!/usr/bin/env python3
"""Loads a bagger model file with safetensors + numpy and recomputes the novice and the MC-dropout
net's deterministic output in numpy.

A helper script, not a pytest module: tests/core_python.rs writes a model file and the values
the Rust library computes from it, then runs `python check_core_model_load.py MODEL EXPECTED_JSON`;
any mismatch raises (non-zero exit), which fails that Rust test.
"""
import json
import sys

import numpy as np
from safetensors import safe_open
from safetensors.numpy import load_file


def mlp_forward(t, prefix, meta, x):
    spec = meta["spec"]
    n_layers = len(spec["hidden"]) + 1
    a = (x - t[f"{prefix}.x_mean"]) / t[f"{prefix}.x_scale"]
    for layer in range(n_layers):
        a = t[f"{prefix}.w{layer}"] @ a + t[f"{prefix}.b{layer}"]
        if layer < n_layers - 1:
            a = np.maximum(a, 0.0)
    if meta["loss"] == "mse":
        a = a * t[f"{prefix}.y_scale"] + t[f"{prefix}.y_mean"]
    return a


def check(model_path, expected_path):
    t = load_file(model_path)
    with safe_open(model_path, framework="np") as f:
        md = f.metadata()
    assert md["format"] == "bagger-model/1", md["format"]
    exp = json.load(open(expected_path))
    assert int(md["version"]) == exp["version"]
    nov = json.loads(md["novice"])
    lo = np.array([-np.inf if b[0] is None else b[0] for b in nov["bounds"]])
    hi = np.array([np.inf if b[1] is None else b[1] for b in nov["bounds"]])
    for s, a in zip(exp["states"], exp["actions"], strict=True):
        got = np.clip(mlp_forward(t, "novice", nov["net"], np.array(s)), lo, hi)
        assert np.allclose(got, a, rtol=1e-12, atol=1e-12), (got, a)
    pred = json.loads(md["predictor"])
    assert pred["kind"] == "mc_dropout"
    for s, m in zip(exp["states"], exp["psi_deterministic"], strict=True):
        got = mlp_forward(t, "psi", pred["meta"]["net"], np.array(s))
        assert np.allclose(got, m, rtol=1e-12, atol=1e-12), (got, m)
    assert t["psi.calibration"].shape == (2,)
    print(f"ok: {len(t)} tensors, novice and psi agree on {len(exp['states'])} states")


if __name__ == "__main__":
    check(sys.argv[1], sys.argv[2])
