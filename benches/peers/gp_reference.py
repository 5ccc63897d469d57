#!/usr/bin/env python3
"""scikit-learn reference for bagger's exact GP (tests/core_sklearn.rs compares against it).

Fits GaussianProcessRegressor(RBF(ARD) + WhiteKernel, normalize_y=True) -- optionally
ConstantKernel * RBF + WhiteKernel -- on synthetic data made here from a seed, and writes the
data, the fitted hyperparameters, the log marginal likelihood and the predictive mean / std
at test points as JSON. Also predicts with fixed hyperparameters (optimizer=None), which checks
the posterior algebra independently of the optimiser.
"""
import argparse
import json

import numpy as np
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel


def make_data(n, d, seed, noise=0.05):
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1.0, 1.0, size=(n, d))
    y = 0.3 + 0.2 * np.sin(2.0 * x[:, 0]) + (0.1 * x[:, 1] if d > 1 else 0.0)
    y = y + noise * rng.standard_normal(n)
    xt = rng.uniform(-1.5, 1.5, size=(50, d))
    return x, y, xt


def kernel(d, amplitude, ls, noise, amp, fixed=False):
    b = "fixed" if fixed else (1e-5, 1e5)
    k = RBF(length_scale=np.full(d, ls) if np.isscalar(ls) else ls, length_scale_bounds=b)
    if amplitude:
        k = ConstantKernel(amp, constant_value_bounds=b) * k
    return k + WhiteKernel(noise_level=noise, noise_level_bounds=b)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--d", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--amplitude", action="store_true", help="ConstantKernel * RBF + WhiteKernel")
    ap.add_argument("--out", required=True)
    a = ap.parse_args()

    x, y, xt = make_data(a.n, a.d, a.seed)
    gp = GaussianProcessRegressor(
        kernel=kernel(a.d, a.amplitude, 1.0, 0.1, 1.0), normalize_y=True, n_restarts_optimizer=0, alpha=1e-10
    )
    gp.fit(x, y)
    mean, std = gp.predict(xt, return_std=True)
    k = gp.kernel_
    if a.amplitude:
        amp, ls, noise = k.k1.k1.constant_value, k.k1.k2.length_scale, k.k2.noise_level
    else:
        amp, ls, noise = 1.0, k.k1.length_scale, k.k2.noise_level

    fixed_ls = np.linspace(0.4, 1.2, a.d)
    gpf = GaussianProcessRegressor(
        kernel=kernel(a.d, a.amplitude, fixed_ls, 0.02, 1.5, fixed=True), normalize_y=True, optimizer=None, alpha=1e-10
    )
    gpf.fit(x, y)
    fmean, fstd = gpf.predict(xt, return_std=True)

    out = {
        "x": x.tolist(),
        "y": y.tolist(),
        "x_test": xt.tolist(),
        "amplitude_kernel": a.amplitude,
        "length_scales": np.atleast_1d(ls).tolist(),
        "noise": float(noise),
        "amplitude": float(amp),
        "lml": float(gp.log_marginal_likelihood_value_),
        "mean": mean.tolist(),
        "std": std.tolist(),
        "fixed": {
            "length_scales": fixed_ls.tolist(),
            "noise": 0.02,
            "amplitude": 1.5 if a.amplitude else 1.0,
            "lml": float(gpf.log_marginal_likelihood_value_),
            "mean": fmean.tolist(),
            "std": fstd.tolist(),
        },
    }
    with open(a.out, "w") as f:
        json.dump(out, f)


if __name__ == "__main__":
    main()
