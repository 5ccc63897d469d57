#!/usr/bin/env python3
"""scikit-learn peer of bagger's GP benchmark (benches/core_gp.rs): GaussianProcessRegressor
with RBF(ARD, 11 length scales, init 1) + WhiteKernel(init 0.1), bounds 1e-5..1e5,
normalize_y=True, n_restarts_optimizer = $GP_RESTARTS (default 1, as the Rust side), on the
first n rows of the same train.csv (inputs standardised with the training mean / std, as the
Rust GP's normalize_x does). Reports fit time, predict time on the 1000 held-out rows of
test.csv, and the held-out one-sided UCB coverage P(y <= mu + 2 sigma).

Usage: sklearn_gp_peer.py N [N ...]   (sizes; a size whose fit would take more than a couple
of minutes here is better left out: the cost is O(n^3) per likelihood evaluation and sklearn's
kernel-gradient tensor is n x n x 12 doubles). Prints one JSON object per line.
"""
import json
import os
import sys
import time

import numpy as np
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, WhiteKernel

OBS = 11


def main():
    d = os.environ.get("CORE_PEERS_DIR", "target/core-peers")
    train = np.loadtxt(os.path.join(d, "train.csv"), delimiter=",")
    test = np.loadtxt(os.path.join(d, "test.csv"), delimiter=",")
    xt, yt = test[:, :OBS], test[:, -1]
    restarts = int(os.environ.get("GP_RESTARTS", "1"))
    sizes = [int(v) for v in sys.argv[1:]] or [1000, 2000]
    for n in sizes:
        x, y = train[:n, :OBS], train[:n, -1]
        t0 = time.perf_counter()
        m, s = x.mean(0), x.std(0)
        s[s <= 1e-12] = 1.0
        k = RBF(np.ones(OBS), (1e-5, 1e5)) + WhiteKernel(0.1, (1e-5, 1e5))
        gp = GaussianProcessRegressor(
            kernel=k, normalize_y=True, n_restarts_optimizer=restarts, random_state=0
        )
        gp.fit((x - m) / s, y)
        fit_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        mu, sd = gp.predict((xt - m) / s, return_std=True)
        pred_s = time.perf_counter() - t0
        cov = float(np.mean(yt <= mu + 2 * sd))
        rmse = float(np.sqrt(np.mean((mu - yt) ** 2)))
        print(
            json.dumps(
                {
                    "bench": f"gp_exact/{n}",
                    "impl": "sklearn",
                    "fit_s": fit_s,
                    "predict_s": pred_s,
                    "n_test": len(yt),
                    "coverage": cov,
                    "rmse": rmse,
                }
            ),
            flush=True,
        )


if __name__ == "__main__":
    main()
