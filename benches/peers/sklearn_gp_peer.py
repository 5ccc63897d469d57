#!/usr/bin/env python3
"""scikit-learn peer of bagger's GP benchmarks: GaussianProcessRegressor(RBF(ARD) + WhiteKernel,
normalize_y=True, n_restarts_optimizer=0) fit and predict (200 points) on the same synthetic
11-d data as benches/core.rs, at the sizes given (default 1000 2000). Also the held-out
one-sided UCB coverage P(y <= mu + 2 sigma) on 1000 fresh points. 25k is not attempted: the
kernel-gradient tensor alone is 25k x 25k x 12 doubles (60 GB).

Prints one JSON object per line.
"""
import json
import sys
import time

import numpy as np
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, WhiteKernel

OBS = 11


def data(n, seed):
    r = np.random.default_rng(seed)
    x = r.standard_normal((n, OBS))
    y = 0.3 + 0.2 * np.sin(2 * x[:, 0]) + 0.1 * x[:, 1] * x[:, 2] + 0.05 * r.standard_normal(n)
    return x, y


def main():
    sizes = [int(v) for v in sys.argv[1:]] or [1000, 2000]
    xq, _ = data(200, 99)
    xt, yt = data(1000, 1234)
    for n in sizes:
        x, y = data(n, 5)
        k = RBF(np.ones(OBS), (1e-5, 1e5)) + WhiteKernel(0.1, (1e-5, 1e5))
        gp = GaussianProcessRegressor(kernel=k, normalize_y=True, n_restarts_optimizer=0)
        t0 = time.perf_counter()
        gp.fit(x, y)
        fit_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        gp.predict(xq, return_std=True)
        pred_s = time.perf_counter() - t0
        m, s = gp.predict(xt, return_std=True)
        cov = float(np.mean(yt <= m + 2 * s))
        print(json.dumps({"bench": f"gp_exact_fit/{n}", "impl": "sklearn", "seconds": fit_s, "coverage": cov}), flush=True)
        print(json.dumps({"bench": f"gp_exact_predict_200/{n}", "impl": "sklearn", "seconds": pred_s}), flush=True)


if __name__ == "__main__":
    main()
