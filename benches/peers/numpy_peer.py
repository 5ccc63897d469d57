#!/usr/bin/env python3
"""NumPy (and, where installed, PyTorch) peers of bagger's core benchmarks, same sizes:

- decision: one MC-dropout decision of psi (11 -> 16 -> 16 -> 1, dropout 0.2, M = 32 passes
  as one batched product, mean + 2 std), p50 over many calls;
- retrain: novice (11 -> 16 -> 16 -> 2) + psi (11 -> 16 -> 16 -> 1, dropout 0.2), Adam,
  batch 64, 20 epochs each, L2 on psi, on |D| = 1k, 5k, 25k.

Prints one JSON object per line: {"bench": ..., "impl": ..., "seconds": ...}.
"""
import json
import os
import sys
import time

import numpy as np

OBS, ACT, H, M, P = 11, 2, 16, 32, 0.2


_TRAIN = None


def data(n):
    """The first n samples of the benchmark data benches/core_gp.rs wrote (same samples as the
    Rust side): 11 observation columns, 2 expert-action columns."""
    global _TRAIN
    if _TRAIN is None:
        d = os.environ.get("CORE_PEERS_DIR", "target/core-peers")
        _TRAIN = np.loadtxt(os.path.join(d, "train.csv"), delimiter=",")
    if _TRAIN.shape[0] < n:
        raise SystemExit(f"train.csv has {_TRAIN.shape[0]} rows, need {n}")
    return _TRAIN[:n, :OBS].copy(), _TRAIN[:n, OBS : OBS + ACT].copy()


def init(sizes, r):
    return [(r.standard_normal((o, i)) * np.sqrt(2.0 / i), np.zeros(o)) for i, o in zip(sizes[:-1], sizes[1:], strict=True)]


def decision_numpy(params, xm, xs, ym, ys, x, rng):
    (w0, b0), (w1, b1), (w2, b2) = params
    xn = (x - xm) / xs
    h0 = np.maximum(w0 @ xn + b0, 0.0)
    a = h0[:, None] * ((rng.random((H, M)) >= P) / (1 - P))
    z = np.maximum(w1 @ a + b1[:, None], 0.0) * ((rng.random((H, M)) >= P) / (1 - P))
    out = (w2 @ z + b2[:, None])[0] * ys + ym
    return out.mean() + 2.0 * out.std(ddof=1)


def train_numpy(params, x, y, epochs, dropout, l2, rng, lr=3e-3, bs=64):
    m = [(np.zeros_like(w), np.zeros_like(b)) for w, b in params]
    v = [(np.zeros_like(w), np.zeros_like(b)) for w, b in params]
    t = 0
    n = x.shape[0]
    xs = (x - x.mean(0)) / x.std(0)
    ysd = (y - y.mean(0)) / y.std(0)
    for _ in range(epochs):
        perm = rng.permutation(n)
        for k in range(0, n, bs):
            idx = perm[k : k + bs]
            a = [xs[idx].T]
            zs, masks = [], []
            for li, (w, b) in enumerate(params):
                z = w @ a[-1] + b[:, None]
                zs.append(z)
                if li < len(params) - 1:
                    mk = (rng.random(z.shape) >= dropout) / (1 - dropout) if dropout > 0 else 1.0
                    masks.append(mk)
                    a.append(np.maximum(z, 0.0) * mk)
            yb = ysd[idx].T
            d = 2.0 * (zs[-1] - yb) / yb.size
            t += 1
            for li in range(len(params) - 1, -1, -1):
                w, b = params[li]
                gw = d @ a[li].T + 2 * l2 * w
                gb = d.sum(1)
                if li > 0:
                    d = (w.T @ d) * (zs[li - 1] > 0) * masks[li - 1]
                for j, (p, g) in enumerate(((w, gw), (b, gb))):
                    mm, vv = m[li][j], v[li][j]
                    mm *= 0.9
                    mm += 0.1 * g
                    vv *= 0.999
                    vv += 0.001 * g * g
                    p -= lr * (mm / (1 - 0.9**t)) / (np.sqrt(vv / (1 - 0.999**t)) + 1e-8)
    return params


def retrain_numpy(x, a, epochs, rng):
    nov = train_numpy(init([OBS, H, H, ACT], rng), x, a, epochs, 0.0, 1e-4, rng)
    # errors of the new novice, then psi on them
    xs = (x - x.mean(0)) / x.std(0)
    h = xs.T
    for li, (w, b) in enumerate(nov):
        h = w @ h + b[:, None]
        if li < len(nov) - 1:
            h = np.maximum(h, 0)
    pred = h.T * a.std(0) + a.mean(0)
    err = np.linalg.norm(pred - a, axis=1)[:, None]
    train_numpy(init([OBS, H, H, 1], rng), x, err, epochs, P, 0.01, rng)


def torch_peers(out):
    try:
        import torch
    except ImportError:
        print(json.dumps({"bench": "torch", "impl": "pytorch", "seconds": None, "note": "torch not installed"}))
        return
    torch.set_num_threads(1)
    torch.set_default_dtype(torch.float64)

    def net(o, p):
        layers = [torch.nn.Linear(OBS, H), torch.nn.ReLU()]
        if p:
            layers.append(torch.nn.Dropout(p))
        layers += [torch.nn.Linear(H, H), torch.nn.ReLU()]
        if p:
            layers.append(torch.nn.Dropout(p))
        layers.append(torch.nn.Linear(H, o))
        return torch.nn.Sequential(*layers)

    psi = net(1, P)
    psi.train()
    x1 = torch.zeros(M, OBS)
    with torch.no_grad():
        times = []
        for _i in range(3000):
            t0 = time.perf_counter_ns()
            o = psi(x1)[:, 0]
            _ = (o.mean() + 2 * o.std()).item()
            times.append(time.perf_counter_ns() - t0)
    out({"bench": "decision", "impl": "pytorch", "seconds": float(np.median(times)) * 1e-9})

    def fit(model, x, y, epochs, l2):
        opt = torch.optim.Adam(model.parameters(), lr=3e-3)
        n = x.shape[0]
        for _ in range(epochs):
            perm = torch.randperm(n)
            for k in range(0, n, 64):
                idx = perm[k : k + 64]
                opt.zero_grad()
                loss = torch.mean((model(x[idx]) - y[idx]) ** 2)
                loss = loss + l2 * sum((p**2).sum() for name, p in model.named_parameters() if "weight" in name)
                loss.backward()
                opt.step()

    for n in (1000, 5000, 25000):
        xn, an = data(n)
        x = torch.tensor((xn - xn.mean(0)) / xn.std(0))
        a = torch.tensor((an - an.mean(0)) / an.std(0))
        t0 = time.perf_counter()
        nov = net(ACT, 0.0)
        fit(nov, x, a, 20, 1e-4)
        with torch.no_grad():
            err = torch.linalg.norm(nov(x) - a, dim=1, keepdim=True)
        fit(net(1, P), x, err, 20, 0.01)
        out({"bench": f"retrain/{n}", "impl": "pytorch", "seconds": time.perf_counter() - t0})


def main():
    def out(d):
        print(json.dumps(d), flush=True)

    rng = np.random.default_rng(0)
    x, a = data(1000)
    params = init([OBS, H, H, 1], rng)
    xm, xs = x.mean(0), x.std(0)
    s = x[5]
    times = []
    for _ in range(20000):
        t0 = time.perf_counter_ns()
        decision_numpy(params, xm, xs, 0.1, 0.05, s, rng)
        times.append(time.perf_counter_ns() - t0)
    out({"bench": "decision", "impl": "numpy", "seconds": float(np.median(times)) * 1e-9})
    sizes = [int(v) for v in sys.argv[1:]] or [1000, 5000, 25000]
    for n in sizes:
        xn, an = data(n)
        t0 = time.perf_counter()
        retrain_numpy(xn, an, 20, rng)
        out({"bench": f"retrain/{n}", "impl": "numpy", "seconds": time.perf_counter() - t0})
    torch_peers(out)


if __name__ == "__main__":
    main()
