"""The unicycle among Gaussian bumps (paper §Unicycle, eq. car)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from nomj.config import documented

from .barriers import BUMP_NORMALIZATIONS
from .base import (
    Problem,
    _bump_tokens,
    _cat,
    _check_fields,
    _env_barrier,
    _pad_bumps,
    _QuadraticBarrierCost,
    check_common,
)
from .dynamics import UNICYCLE
from .tasks import Bump, UnicycleTask


# --------------------------------------------------------------------------------------------
# Unicycle (paper §Unicycle, eq. car)
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class UnicycleConfig:
    n_bumps: int = documented(2, "number of Gaussian bumps (not stated by the paper; nomj: 2)")
    n_steps: int = documented(30, "Euler steps N_t (paper Table hyper: 30)")
    horizon: float = documented(1.0, "terminal time T (not stated by the paper; nomj: 1)")
    w_r: float = documented(1.0, "weight of the control energy (paper: 1)")
    w_B: float = documented(50.0, "weight of the bump barrier (paper: 50)")
    w_t: float = documented(200.0, "weight of |x(T) - x_T|^2 (paper: 200)")
    x0: tuple[float, float, float, float] = documented(
        (0.0, 0.0, math.pi / 2, 0.0), "initial state (x, y, phi, v) (paper: (0, 0, pi/2, 0))"
    )
    target_low: float = documented(0.9, "(x_T, y_T) ~ U([target_low, target_high]^2) (paper: [0.9, 1])")
    target_high: float = documented(1.0, "upper end of the target box")
    center_low: float = documented(0.3, "bump centres ~ U([center_low, center_high]^2) (not stated; nomj: [0.3, 0.6])")
    center_high: float = documented(0.6, "upper end of the centre box")
    sigma_low: float = documented(0.05, "sigma ~ U[sigma_low, sigma_high] (as the bump families: [0.05, 0.1])")
    sigma_high: float = documented(0.1, "upper end of sigma")
    height_low: float = documented(0.1, "h ~ U[height_low, height_high] (as the bump families: [0.1, 1])")
    height_high: float = documented(1.0, "upper end of h")
    bump_normalization: str = documented("density", "'density' (paper eq. gauss) or 'peak'")

    def __post_init__(self):
        self.validate()

    def validate(self):
        """Raise ValueError naming the first bad field."""
        check_common(self)
        c = self
        if not isinstance(c.n_bumps, int) or c.n_bumps < 0:
            raise ValueError(f"n_bumps: must be a non-negative integer, got {c.n_bumps!r}")
        if len(c.x0) != 4 or not all(math.isfinite(v) for v in c.x0):
            raise ValueError(f"x0: expected 4 finite numbers, got {c.x0!r}")
        _check_fields(c, positive=("sigma_low", "sigma_high"), nonneg=("w_r", "w_B", "w_t"))
        if c.bump_normalization not in BUMP_NORMALIZATIONS:
            raise ValueError(f"bump_normalization: must be one of {BUMP_NORMALIZATIONS}")


class UnicycleProblem(_QuadraticBarrierCost, Problem):
    """Unicycle steering to a sampled pose among Gaussian bumps (paper eq. ``car``, eq. ``uni_dyn``).

    * state ``(x, y, φ, v)``, control ``(u, a) = (φ̇, v̇)``;
    * cost ``J = w_r ∫ ½|u|² dt + w_B ∫ B(x) dt + w_t |x(T) - x_T|²`` over all four state
      components, ``w_r = 1``, ``w_B = 50``, ``w_t = 200`` (paper);
    * ``x0 = (0, 0, π/2, 0)``; ``(x_T, y_T) ~ U([0.9, 1]²)``, ``φ_T ~ U[-π, π]``, ``v_T = 0`` (paper);
    * the paper states neither the horizon nor the bump distribution of this task: nomj uses
      ``T = 1`` and two bumps drawn as in the 2D bump family (``c ~ U([0.3, 0.6]²)``,
      ``σ ~ U[0.05, 0.1]``, ``h ~ U[0.1, 1]``), which sit across the straight path to the target.
    """

    task_type = UnicycleTask

    def features(self, env):
        """Token ``[c_j, h_j, σ_j²]``; global ``[x0, target]``."""
        return _bump_tokens(env), env["bump_mask"], _cat([env["x0"], env["target"]], -1)

    def operator_recipe(self, architecture=None):
        """Table ``hyper``'s unicycle column: 300 wide, 4 + 2 layers."""
        super().operator_recipe(architecture)
        return "DeepSetsOperator", dict(enc_width=300, enc_layers=2, head_width=300, head_layers=4, time_mode="grid")

    dynamics = UNICYCLE

    @property
    def intrinsic_dim(self) -> int:
        return 4 * self.config.n_bumps

    @property
    def initial_dim(self) -> int:
        return 3  # target (x_T, y_T, φ_T)

    def sample(self, rng) -> UnicycleTask:
        c = self.config
        xy = rng.uniform(c.target_low, c.target_high, 2)
        phi = rng.uniform(-math.pi, math.pi)
        bumps = tuple(
            Bump(
                tuple(rng.uniform(c.center_low, c.center_high, 2)),
                rng.uniform(c.sigma_low, c.sigma_high),
                rng.uniform(c.height_low, c.height_high),
            )
            for _ in range(c.n_bumps)
        )
        return UnicycleTask(tuple(c.x0), (xy[0], xy[1], phi, 0.0), bumps)

    def arrays(self, tasks, max_bumps=None, max_walls=None):
        tasks = [self.check_task(t) for t in tasks]
        out = {"x0": np.array([t.x0 for t in tasks]), "target": np.array([t.target for t in tasks])}
        out.update(_pad_bumps(tasks, 2, max_bumps, moving=False))
        return out

    def barrier(self, t, x, env, ops):
        return _env_barrier(t, x, env, ops, 2, self.config.bump_normalization, None)

    def weights(self):
        return self.config.w_r, self.config.w_B, self.config.w_t
