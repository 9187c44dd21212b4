"""A plan: what an operator or a solver hands to a controller."""

from __future__ import annotations

import copy
from dataclasses import dataclass, field, fields

import numpy as np


@dataclass
class Plan:
    """Open-loop controls on the Euler grid ``t_k = k·T/N`` and the states they predict.

    Attributes:
        controls: ``(N, nu)`` piecewise-constant controls.
        states: ``(N + 1, nx)`` predicted (Euler) states.
        horizon: T.
        cost: J of the plan under the problem's discretized cost functional.
        source: who made it (``"operator"``, ``"ipopt"``, ``"fatrop"``, ...).
        status: solver return status (``"ok"`` for operators).
        success: the solver reports convergence (always True for operators).
        iterations: solver iterations (0 for operators).
        wall_s: seconds spent producing the plan.
    """

    controls: np.ndarray
    states: np.ndarray
    horizon: float
    cost: float = float("nan")
    source: str = ""
    status: str = "ok"
    success: bool = True
    iterations: int = 0
    wall_s: float = 0.0
    extra: dict = field(default_factory=dict)

    @property
    def dt(self) -> float:
        return self.horizon / len(self.controls)

    @property
    def times(self) -> np.ndarray:
        return np.arange(len(self.states)) * self.dt

    def to_dict(self) -> dict:
        """Plain JSON-able data (what ``dataclasses.asdict`` gives, without deep-copying the arrays first)."""
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["controls"] = np.asarray(self.controls).tolist()
        d["states"] = np.asarray(self.states).tolist()
        d["extra"] = copy.deepcopy(self.extra)
        return d
