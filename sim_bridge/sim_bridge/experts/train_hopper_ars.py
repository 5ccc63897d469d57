"""Trains the Hopper expert: a linear policy found by Augmented Random Search (ARS V2-t).

Mania, Guy and Recht, "Simple random search provides a competitive approach to reinforcement
learning" (2018): a = clip(M (s - mu) / sd), M updated from the returns of 2N antithetic
perturbations M +- nu delta, keeping the b best directions; mu, sd are running statistics of
every state visited. Hopper-v1 settings of the paper: N = 8, b = 4, alpha = 0.01, nu = 0.025,
and the alive bonus subtracted from the training reward (shift = 1).

The rollouts run on `mujoco` directly with the physics of sim_bridge.tasks.Hopper (Gymnasium's
Hopper-v5); the policy is scored on that task at the end. Output: a safetensors file with
M, mu and sd (a few hundred bytes) and a JSON log of the training.

    python -m sim_bridge.experts.train_hopper_ars --out sim_bridge/sim_bridge/experts/weights/hopper_ars.safetensors
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import time
from pathlib import Path

import mujoco
import numpy as np

from ..tasks.base import gymnasium_asset
from ..tasks.hopper import Hopper, is_healthy, observation_of

OBS, ACT = 11, 3

_model: mujoco.MjModel | None = None
_data: mujoco.MjData | None = None


def _worker_init() -> None:
    global _model, _data
    _model = mujoco.MjModel.from_xml_path(str(gymnasium_asset("hopper.xml")))
    _data = mujoco.MjData(_model)


def rollout(args: tuple[np.ndarray, np.ndarray, np.ndarray, int, float, int, float]):
    """One episode: (return with the shift, true return, steps, sum of states, sum of squares).

    With `action_noise` > 0 every action gets N(0, action_noise^2) per joint added before the
    clip, drawn from the episode's seed (the two rollouts of an antithetic pair see the same
    noise): the policy is scored on how it recovers from actions it did not choose, as it must
    when a novice has acted."""
    M, mu, sd, seed, shift, horizon, action_noise = args
    m, d = _model, _data
    assert m is not None and d is not None
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed)))
    mujoco.mj_resetData(m, d)
    d.qpos[:] = m.qpos0 + rng.uniform(-5e-3, 5e-3, m.nq)
    d.qvel[:] = rng.uniform(-5e-3, 5e-3, m.nv)
    mujoco.mj_forward(m, d)
    s = observation_of(d.qpos, d.qvel)
    ret_shifted = ret = 0.0
    s_sum = np.zeros(OBS)
    s_sq = np.zeros(OBS)
    n = 0
    dt = m.opt.timestep * 4
    for _ in range(horizon):
        s_sum += s
        s_sq += s * s
        a = M @ ((s - mu) / sd)
        if action_noise > 0.0:
            a = a + action_noise * rng.standard_normal(ACT)
        a = np.clip(a, -1.0, 1.0)
        x0 = d.qpos[0]
        d.ctrl[:] = a
        mujoco.mj_step(m, d, nstep=4)
        healthy = is_healthy(d.qpos, d.qvel)
        r = (d.qpos[0] - x0) / dt + 1.0 * healthy - 1e-3 * float(a @ a)
        ret += r
        ret_shifted += r - shift
        n += 1
        s = observation_of(d.qpos, d.qvel)
        if not healthy:
            break
    return ret_shifted, ret, n, s_sum, s_sq


def evaluate_on_task(M: np.ndarray, mu: np.ndarray, sd: np.ndarray, seeds: range) -> list[float]:
    task = Hopper()
    rets = []
    for seed in seeds:
        s = task.reset(seed)
        total = 0.0
        for _ in range(task.max_steps):
            res = task.step(np.clip(M @ ((s - mu) / sd), -1.0, 1.0))
            s, total = res.observation, total + res.reward
            if res.terminated:
                break
        rets.append(total)
    return rets


def save(path: Path, M: np.ndarray, mu: np.ndarray, sd: np.ndarray, meta: dict[str, str]) -> None:
    from safetensors.numpy import save_file

    path.parent.mkdir(parents=True, exist_ok=True)
    save_file({"M": M.astype(np.float64), "mu": mu.astype(np.float64), "sd": sd.astype(np.float64)},
              str(path), metadata=meta)


def finalize(path: Path) -> None:
    from safetensors import safe_open

    with safe_open(str(path), framework="numpy") as f:
        M, mu, sd = (f.get_tensor(k) for k in ("M", "mu", "sd"))
        meta = dict(f.metadata() or {})
    t0 = time.time()
    rets = evaluate_on_task(M, mu, sd, range(20))
    meta.update({
        "method": "ARS V2-t (linear policy, state normalisation); best checkpoint of the run",
        "eval_seeds": "0-19 on sim_bridge.tasks.Hopper",
        "eval_return_mean": f"{np.mean(rets):.1f}",
        "eval_return_std": f"{np.std(rets):.1f}",
        "eval_return_min": f"{np.min(rets):.1f}",
    })
    save(path, M, mu, sd, meta)
    print(json.dumps(meta, indent=1), f"\n(evaluated in {time.time() - t0:.0f} s)")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--iterations", type=int, default=1500)
    p.add_argument("--directions", type=int, default=8)
    p.add_argument("--top", type=int, default=4)
    p.add_argument("--step-size", type=float, default=0.01)
    p.add_argument("--noise", type=float, default=0.025)
    p.add_argument("--shift", type=float, default=1.0)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--target", type=float, default=3500.0,
                   help="stop when the mean evaluation return reaches this")
    p.add_argument("--eval-every", type=int, default=10)
    p.add_argument("--eval-seeds", type=int, default=5,
                   help="evaluation episodes per checkpoint (seeds 10000..)")
    p.add_argument("--init", type=Path, default=None,
                   help="start from this policy file (M, mu, sd) instead of M = 0; its mu and sd "
                   "are kept fixed, so M keeps its meaning")
    p.add_argument("--action-noise", type=float, default=0.0,
                   help="N(0, this^2) added to every action of every training and evaluation "
                   "rollout (robustness to actions the policy did not choose); the best "
                   "checkpoint is the best mean return under this noise")
    p.add_argument("--finalize", action="store_true",
                   help="no training: score the checkpoint in --out on seeds 0-19 and record the "
                   "score in its metadata (for a run that was stopped by hand)")
    args = p.parse_args()
    if args.finalize:
        finalize(args.out)
        return

    rng = np.random.default_rng(args.seed)
    M = np.zeros((ACT, OBS))
    frozen = None
    if args.init is not None:
        from safetensors import safe_open

        with safe_open(str(args.init), framework="numpy") as f:
            M, frozen = f.get_tensor("M"), (f.get_tensor("mu"), f.get_tensor("sd"))
    # Running state statistics (Welford over all visited states), as ARS V2.
    n_states = 0
    s_mean = np.zeros(OBS)
    s_m2 = np.zeros(OBS)
    mu, sd = (np.zeros(OBS), np.ones(OBS)) if frozen is None else frozen
    log: list[dict[str, float]] = []
    steps_total = 0
    best = (-np.inf, M.copy(), mu.copy(), sd.copy())
    t0 = time.time()
    with mp.Pool(args.workers, initializer=_worker_init) as pool:
        for it in range(1, args.iterations + 1):
            deltas = rng.standard_normal((args.directions, ACT, OBS))
            seeds = rng.integers(0, 2**31, size=args.directions)
            jobs = []
            for k in range(args.directions):
                for sign in (1.0, -1.0):
                    jobs.append((M + sign * args.noise * deltas[k], mu, sd, int(seeds[k]),
                                 args.shift, 1000, args.action_noise))
            results = pool.map(rollout, jobs)
            r = np.array([x[0] for x in results]).reshape(args.directions, 2)
            # Update the state statistics with every state of this iteration (chunk merge).
            for _, _, n, s_sum, s_sq in results:
                steps_total += n
                if n == 0:
                    continue
                b_mean = s_sum / n
                b_m2 = s_sq - n * b_mean**2
                tot = n_states + n
                delta = b_mean - s_mean
                s_mean = s_mean + delta * n / tot
                s_m2 = s_m2 + b_m2 + delta**2 * n_states * n / tot
                n_states = tot
            top = np.argsort(-r.max(axis=1))[: args.top]
            sigma_r = r[top].std() + 1e-8
            step = np.einsum("k,kij->ij", r[top, 0] - r[top, 1], deltas[top])
            M = M + args.step_size / (args.top * sigma_r) * step
            if frozen is None:
                mu = s_mean.copy()
                sd = np.sqrt(np.maximum(s_m2 / max(n_states - 1, 1), 1e-4))
            if it % args.eval_every == 0:
                ev = pool.map(rollout, [(M, mu, sd, 10_000 + i, 0.0, 1000, args.action_noise)
                                        for i in range(args.eval_seeds)])
                mean_ret = float(np.mean([x[1] for x in ev]))
                mean_len = float(np.mean([x[2] for x in ev]))
                log.append({"iteration": it, "env_steps": steps_total, "wall_s": time.time() - t0,
                            "eval_return": mean_ret, "eval_length": mean_len})
                print(f"it {it:5d} steps {steps_total:9d} {time.time() - t0:7.0f} s  "
                      f"eval {mean_ret:8.1f} (length {mean_len:.0f})", flush=True)
                if mean_ret > best[0]:
                    best = (mean_ret, M.copy(), mu.copy(), sd.copy())
                    # A checkpoint: training can be stopped at any time and keeps the best so far.
                    save(args.out, M, mu, sd, {"method": "ARS V2-t checkpoint", "iteration": str(it),
                                               "env_steps": str(steps_total),
                                               f"eval_return_{args.eval_seeds}_seeds": f"{mean_ret:.1f}"})
                if mean_ret >= args.target:
                    break
    _, M, mu, sd = best
    rets = evaluate_on_task(M, mu, sd, range(20))
    summary = {
        "method": "ARS V2-t (linear policy, state normalisation)",
        "env_steps": str(steps_total),
        "wall_s": f"{time.time() - t0:.0f}",
        "eval_seeds": "0-19 on sim_bridge.tasks.Hopper",
        "eval_return_mean": f"{np.mean(rets):.1f}",
        "eval_return_std": f"{np.std(rets):.1f}",
        "args": json.dumps({k: str(v) for k, v in vars(args).items()}),
    }
    save(args.out, M, mu, sd, summary)
    args.out.with_suffix(".log.json").write_text(json.dumps({"summary": summary, "log": log}, indent=1))
    print(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
