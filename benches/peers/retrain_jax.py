#!/usr/bin/env python3
"""JAX (jit, CPU) peer of one bagger retrain, on the samples benches/retrain_peers.rs wrote:
novice 11-16-16-2 (L2 1e-4), then psi 11-16-16-1 with dropout 0.2 (L2 0.01) on the novice's
errors; standardised inputs and targets, He-normal init, Adam (lr 3e-3), batch 64 with the
short last batch, 20 epochs each, a fresh permutation per epoch. Each epoch is one jitted
lax.scan over its full batches plus one jitted step for the short batch.

Timed after a warm-up retrain at the same |D| (compilation excluded: the steady state, JAX's
best case); the warm-up's time (with compilation) is printed too. float32 (JAX's default)
unless JAX_ENABLE_X64=1 (bagger trains in float64).

Usage: retrain_jax.py DIR N [N ...]. Prints one JSON object per line.
"""
import json
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

OBS, ACT, H, P, LR, BS, EPOCHS = 11, 2, 16, 0.2, 3e-3, 64, 20


def init(key, sizes):
    params = []
    for i, o in zip(sizes[:-1], sizes[1:], strict=True):
        key, k = jax.random.split(key)
        params.append((jax.random.normal(k, (o, i)) * np.sqrt(2.0 / i), jnp.zeros(o)))
    return params


def forward(params, x, key, dropout):
    h = x.T
    for li, (w, b) in enumerate(params):
        h = w @ h + b[:, None]
        if li < len(params) - 1:
            h = jnp.maximum(h, 0.0)
            if dropout > 0:
                key, k = jax.random.split(key)
                h = h * jax.random.bernoulli(k, 1 - dropout, h.shape) / (1 - dropout)
    return h.T


def make_step(dropout, l2):
    def loss(params, x, y, key):
        d = forward(params, x, key, dropout) - y
        return jnp.mean(d * d) + l2 * sum(jnp.sum(w * w) for w, _ in params)

    def step(state, batch):
        params, m, v, t = state
        x, y, key = batch
        g = jax.grad(loss)(params, x, y, key)
        t = t + 1
        m = jax.tree.map(lambda a, b: 0.9 * a + 0.1 * b, m, g)
        v = jax.tree.map(lambda a, b: 0.999 * a + 0.001 * b * b, v, g)
        mh = jax.tree.map(lambda a: a / (1 - 0.9**t), m)
        vh = jax.tree.map(lambda a: a / (1 - 0.999**t), v)
        params = jax.tree.map(lambda p, a, b: p - LR * a / (jnp.sqrt(b) + 1e-8), params, mh, vh)
        return (params, m, v, t), None

    epoch = jax.jit(lambda state, xb, yb, keys: jax.lax.scan(step, state, (xb, yb, keys))[0])
    one = jax.jit(lambda state, x, y, key: step(state, (x, y, key))[0])
    return epoch, one


STEPS = {}


def fit(params, x, y, dropout, l2, key):
    if (dropout, l2) not in STEPS:
        STEPS[(dropout, l2)] = make_step(dropout, l2)
    epoch, one = STEPS[(dropout, l2)]
    zeros = jax.tree.map(jnp.zeros_like, params)
    state = (params, zeros, zeros, jnp.zeros((), x.dtype))
    n = x.shape[0]
    nfull = n // BS
    for _ in range(EPOCHS):
        key, kp, kb, kt = jax.random.split(key, 4)
        perm = jax.random.permutation(kp, n)
        xp, yp = x[perm], y[perm]
        xb = xp[: nfull * BS].reshape(nfull, BS, -1)
        yb = yp[: nfull * BS].reshape(nfull, BS, -1)
        state = epoch(state, xb, yb, jax.random.split(kb, nfull))
        if n > nfull * BS:
            state = one(state, xp[nfull * BS :], yp[nfull * BS :], kt)
    return state[0]


def retrain(x, a, key):
    xs = (x - x.mean(0)) / x.std(0)
    am, asd = a.mean(0), a.std(0)
    k1, k2, k3, k4 = jax.random.split(key, 4)
    nov = fit(init(k1, [OBS, H, H, ACT]), xs, (a - am) / asd, 0.0, 1e-4, k2)
    pred = forward(nov, xs, k3, 0.0) * asd + am
    err = jnp.linalg.norm(pred - a, axis=1, keepdims=True)
    psi = fit(init(k4, [OBS, H, H, 1]), xs, (err - err.mean()) / err.std(), P, 0.01, k3)
    jax.block_until_ready(psi)
    return psi


def main():
    d = sys.argv[1]
    data = np.loadtxt(os.path.join(d, "train.csv"), delimiter=",")
    dtype = jnp.float64 if jax.config.jax_enable_x64 else jnp.float32
    for n in [int(v) for v in sys.argv[2:]]:
        if data.shape[0] < n:
            print(json.dumps({"bench": f"retrain/{n}", "impl": "jax", "seconds": None, "note": "not in train.csv"}))
            continue
        x = jnp.asarray(data[:n, :OBS], dtype=dtype)
        a = jnp.asarray(data[:n, OBS : OBS + ACT], dtype=dtype)
        t0 = time.perf_counter()
        retrain(x, a, jax.random.PRNGKey(0))
        first = time.perf_counter() - t0
        t0 = time.perf_counter()
        retrain(x, a, jax.random.PRNGKey(1))
        steady = time.perf_counter() - t0
        print(
            json.dumps(
                {
                    "bench": f"retrain/{n}",
                    "impl": "jax",
                    "seconds": steady,
                    "first_with_compile_s": first,
                    "dtype": str(np.dtype(dtype)),
                    "jax": jax.__version__,
                    "devices": str(jax.devices()),
                }
            ),
            flush=True,
        )


if __name__ == "__main__":
    main()
