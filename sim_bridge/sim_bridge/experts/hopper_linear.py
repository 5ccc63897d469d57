"""Hopper expert: a linear state-feedback policy a = clip(M (s - mu) / sd, -1, 1).

M, mu and sd were found by Augmented Random Search on this project's Hopper task
(train_hopper_ars.py, which wrote weights/hopper_ars.safetensors and its .log.json; the
metadata of the file records the training cost and the score it reached).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

WEIGHTS = Path(__file__).resolve().parent / "weights" / "hopper_ars.safetensors"
# Variants by name: `ars` (the default, trained for return alone) and `ars_robust` (the same
# policy trained on from `ars` with N(0, 0.3^2) added to every action of every training
# rollout, so that it recovers from actions it did not choose; train_hopper_ars --init
# --action-noise, its command in the file's metadata).
VARIANTS: dict[str, Path] = {
    "ars": WEIGHTS,
    "ars_robust": WEIGHTS.with_name("hopper_ars_robust.safetensors"),
}
DEFAULT_VARIANT = "ars"
ENV = "BAGGER_HOPPER_EXPERT"


@dataclass
class HopperLinear:
    M: np.ndarray
    mu: np.ndarray
    sd: np.ndarray
    metadata: dict[str, str] = field(default_factory=dict)
    name: str = "hopper_ars_linear"

    @classmethod
    def load(cls, path: Path = WEIGHTS) -> "HopperLinear":
        from safetensors import safe_open

        if not path.is_file():
            raise FileNotFoundError(
                f"{path} missing: train it with python -m sim_bridge.experts.train_hopper_ars --out {path}"
            )
        with safe_open(str(path), framework="numpy") as f:
            t = {k: f.get_tensor(k) for k in ("M", "mu", "sd")}
            meta = dict(f.metadata() or {})
        if t["M"].shape != (3, 11) or t["mu"].shape != (11,) or t["sd"].shape != (11,):
            raise ValueError(f"{path}: unexpected shapes {[v.shape for v in t.values()]}")
        return cls(t["M"], t["mu"], t["sd"], meta)

    def reset(self) -> None:
        pass

    def act(self, observation: np.ndarray) -> np.ndarray:
        s = np.asarray(observation, dtype=np.float64)
        return np.clip(self.M @ ((s - self.mu) / self.sd), -1.0, 1.0)


def variant(name: str | None = None) -> HopperLinear:
    """The Hopper expert `name` (or $BAGGER_HOPPER_EXPERT, else DEFAULT_VARIANT)."""
    name = name or os.environ.get(ENV) or DEFAULT_VARIANT
    if name not in VARIANTS:
        raise ValueError(f"no Hopper expert variant {name!r}; known: {', '.join(VARIANTS)}")
    expert = HopperLinear.load(VARIANTS[name])
    if name != DEFAULT_VARIANT:
        expert.name = f"hopper_{name}_linear"
    return expert
