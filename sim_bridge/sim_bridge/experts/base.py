"""The interface of an expert: a controller that maps an observation to an action."""

from __future__ import annotations

from typing import Protocol

import numpy as np


class Expert(Protocol):
    """pi_star: a trusted controller. `act` sees only the observation the robot publishes."""

    name: str

    def reset(self) -> None:
        """Called at the start of every episode (experts with internal state clear it)."""
        ...

    def act(self, observation: np.ndarray) -> np.ndarray: ...
