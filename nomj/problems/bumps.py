"""Gaussian bumps, stationary or moving (paper §Gaussian Bump Barrier, eqs. Loss_gauss, gauss, moving_gauss)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nomj.config import documented

from .barriers import BUMP_NORMALIZATIONS
from .base import Problem, _bump_tokens, _check_fields, _env_barrier, _pad_bumps, _QuadraticBarrierCost, check_common
from .dynamics import single_integrator_dynamics
from .tasks import Bump, BumpsTask


# --------------------------------------------------------------------------------------------
# Gaussian bumps (paper §Gaussian Bump Barrier, eq. Loss_gauss)
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class BumpsConfig:
    """Single integrator among Gaussian bumps, stationary or moving."""

    dim: int = documented(2, "state dimension D (2 or 3)")
    n_bumps: int = documented(2, "number of Gaussian bumps N_b")
    moving: bool = documented(False, "bumps translate with constant velocity (eq. moving_gauss)")
    n_steps: int = documented(30, "Euler steps N_t (paper Table hyper: 30)")
    horizon: float = documented(3.0, "terminal time T (paper figures: T = 3)")
    w_t: float = documented(1.0, "terminal weight w_t on |x(T)|^2 (paper: w_t = 1 in the main runs)")
    center_low: float = documented(0.3, "bump centres ~ U([center_low, center_high]^D) (paper: [0.3, 0.6])")
    center_high: float = documented(0.6, "upper end of the centre box")
    sigma_low: float = documented(0.05, "sigma ~ U[sigma_low, sigma_high] (paper: [0.05, 0.1])")
    sigma_high: float = documented(0.1, "upper end of sigma")
    height_low: float = documented(0.1, "h ~ U[height_low, height_high] (paper: [0.1, 1])")
    height_high: float = documented(1.0, "upper end of h")
    speed: float = documented(0.15, "moving bumps: v ~ U([-speed, speed]^D) (paper: 0.15)")
    start: str = documented(
        "l-shape", "x0 region: 'l-shape' = ([0.5,1]x[0.9,1]) u ([0.9,1]x[0.5,1]) (paper, 2D), 'box' = [0.9,1]^D"
    )
    bump_normalization: str = documented("density", "'density' (paper eq. gauss) or 'peak' (peak-1 bumps)")

    def __post_init__(self):
        self.validate()

    def validate(self):
        """Raise ValueError naming the first bad field."""
        check_common(self)
        c = self
        if c.dim not in (2, 3):
            raise ValueError(f"dim: must be 2 or 3, got {c.dim!r}")
        if not isinstance(c.n_bumps, int) or c.n_bumps < 0:
            raise ValueError(f"n_bumps: must be a non-negative integer, got {c.n_bumps!r}")
        _check_fields(c, positive=("sigma_low", "sigma_high"), nonneg=("w_t", "speed", "height_low"))
        if c.start not in ("l-shape", "box") or (c.start == "l-shape" and c.dim != 2):
            raise ValueError(f"start: must be 'box' or (2D only) 'l-shape', got {c.start!r}")
        if c.bump_normalization not in BUMP_NORMALIZATIONS:
            raise ValueError(f"bump_normalization: must be one of {BUMP_NORMALIZATIONS}, got {c.bump_normalization!r}")


class BumpsProblem(_QuadraticBarrierCost, Problem):
    """Single integrator among Gaussian bumps (paper eqs. ``Loss_gauss``, ``gauss``, ``moving_gauss``).

    * state ``x ∈ [0,1]^D`` (D = 2, 3), control ``u = ẋ ∈ R^D``;
    * cost ``J = ∫_0^T (½|u|² + B(t, x)) dt + w_t |x(T)|²`` — the target is the origin;
    * ``B = Σ_j h_j N(x; c_j + v_j t, σ_j² I)`` with the normalized density (``bump_normalization``);
    * sampling: ``c ~ U([0.3, 0.6]^D)``, ``σ ~ U[0.05, 0.1]``, ``h ~ U[0.1, 1]``,
      ``v ~ U([-0.15, 0.15]^D)`` (moving); x0 from the paper's L-shaped region (2D stationary)
      or ``[0.9, 1]^D`` (moving and 3D);
    * defaults: ``N_t = 30``, ``T = 3`` (the paper's figures), ``w_t = 1``.
    """

    task_type = BumpsTask

    def features(self, env):
        """Token ``B̂_j = [c_j, h_j, σ_j²]`` (the paper's §Numerics), plus ``v_j`` when moving; global ``x0``."""
        return _bump_tokens(env), env["bump_mask"], env["x0"]

    def __init__(self, family_id, config: BumpsConfig):
        self.dynamics = single_integrator_dynamics(config.dim)
        super().__init__(family_id, config)

    @property
    def intrinsic_dim(self) -> int:
        per_bump = (2 * self.config.dim + 2) if self.config.moving else (self.config.dim + 2)
        return per_bump * self.config.n_bumps

    @property
    def initial_dim(self) -> int:
        return self.config.dim

    def _sample_start(self, rng):
        c = self.config
        if c.start == "box":
            return rng.uniform(0.9, 1.0, c.dim)
        # Uniform on the union of two 0.5×0.1 rectangles that overlap in [0.9,1]²: pick one by
        # area, reject half of the overlap hits so the overlap is not counted twice.
        while True:
            if rng.random() < 0.5:
                p = np.array([rng.uniform(0.5, 1.0), rng.uniform(0.9, 1.0)])
            else:
                p = np.array([rng.uniform(0.9, 1.0), rng.uniform(0.5, 1.0)])
            if not (p[0] >= 0.9 and p[1] >= 0.9) or rng.random() < 0.5:
                return p

    def sample(self, rng) -> BumpsTask:
        c = self.config
        x0 = self._sample_start(rng)
        bumps = []
        for _ in range(c.n_bumps):
            center = rng.uniform(c.center_low, c.center_high, c.dim)
            sigma = rng.uniform(c.sigma_low, c.sigma_high)
            height = rng.uniform(c.height_low, c.height_high)
            vel = tuple(rng.uniform(-c.speed, c.speed, c.dim)) if c.moving else None
            bumps.append(Bump(tuple(center), sigma, height, vel))
        return BumpsTask(tuple(x0), tuple(bumps))

    def arrays(self, tasks, max_bumps=None, max_walls=None):
        tasks = [self.check_task(t) for t in tasks]
        for i, t in enumerate(tasks):
            if t.dim != self.config.dim:
                raise ValueError(f"tasks[{i}].x0: {self.family_id} is {self.config.dim}-D, task is {t.dim}-D")
        out = {"x0": np.array([t.x0 for t in tasks]), "target": np.zeros((len(tasks), self.config.dim))}
        out.update(_pad_bumps(tasks, self.config.dim, max_bumps, self.config.moving))
        return out

    def barrier(self, t, x, env, ops):
        return _env_barrier(t, x, env, ops, self.config.dim, self.config.bump_normalization, None)

    def weights(self):
        return 1.0, 1.0, self.config.w_t
