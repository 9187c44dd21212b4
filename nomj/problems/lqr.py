"""Closed-form optimal control of the scalar LQR task of the paper's §Scaling Laws.

Problem: ``ẋ = u``, ``x(0) = x0``, minimize ``∫_0^T (q x² + r u²) dt + λ·|x(T) - ξ|``.

Derivation. For a fixed end value ``y = x(T)`` the Euler–Lagrange equation is ``r·ẍ = q·x``, so
with ``ζ = √(q/r)`` the extremal is ``x(t) = x0 cosh(ζt) + η sinh(ζt)``,
``η = (y - x0 cosh(ζT)) / sinh(ζT)``, and its cost is
``V(y) = √(qr)·((x0² + y²) cosh(ζT) - 2 x0 y) / sinh(ζT)``. Minimizing ``V(y) + λ|y - ξ|`` over y:
V is minimal at ``m = x0 / cosh(ζT)`` with ``V'(y) = 2√(qr) cosh(ζT)(y - m)/sinh(ζT)``, so the
subgradient condition gives ``y* = clip(ξ, m - B, m + B)`` with
``B = λ·tanh(ζT) / (2√(qr))``. The control is ``u*(t) = ζ(x0 sinh(ζt) + η cosh(ζt))``.

Where this departs from the paper's text, and why:

* the paper writes the terminal cost as ``λ(x(T) - ξ)²`` but gives the clamp formula, which is
  the solution for the absolute-value cost ``λ|x(T) - ξ|`` (the paper itself later speaks of
  "the absolute-value terminal term" and the ``C^{0,1}`` regularity in ξ it causes). nomj uses
  the absolute value, which makes the formula true;
* the paper has ``ζ = √(r/q)``; the Euler–Lagrange equation gives ``ζ = √(q/r)``;
* the paper has ``B = λ / (2√(qr) cosh(ζT))``; the subgradient condition above gives
  ``B = λ tanh(ζT) / (2√(qr))``.

``tests/test_lqr.py`` checks this form against random perturbations and a casadi direct solve.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nomj.config import documented

from .base import Problem, _empty, check_common
from .dynamics import single_integrator_dynamics
from .ops import CasadiOps
from .tasks import LQRTask


def closed_form(x0: float, xi: float, q: float = 1.0, r: float = 1.0, lam: float = 1.0, horizon: float = 1.0):
    """Return ``(zeta, eta, y_star)`` of the optimal solution (see module docstring)."""
    zeta = np.sqrt(q / r)
    cz, sz = np.cosh(zeta * horizon), np.sinh(zeta * horizon)
    m = x0 / cz
    half_width = lam * np.tanh(zeta * horizon) / (2.0 * np.sqrt(q * r))
    y_star = float(np.clip(xi, m - half_width, m + half_width))
    eta = (y_star - x0 * cz) / sz
    return float(zeta), float(eta), y_star


def optimal_control(
    t, x0: float, xi: float, q: float = 1.0, r: float = 1.0, lam: float = 1.0, horizon: float = 1.0
) -> np.ndarray:
    """``u*(t) = ζ(x0 sinh(ζt) + η cosh(ζt))`` at times ``t``."""
    zeta, eta, _ = closed_form(x0, xi, q, r, lam, horizon)
    t = np.asarray(t, dtype=float)
    return zeta * (x0 * np.sinh(zeta * t) + eta * np.cosh(zeta * t))


def optimal_state(
    t, x0: float, xi: float, q: float = 1.0, r: float = 1.0, lam: float = 1.0, horizon: float = 1.0
) -> np.ndarray:
    """``x*(t) = x0 cosh(ζt) + η sinh(ζt)``."""
    zeta, eta, _ = closed_form(x0, xi, q, r, lam, horizon)
    t = np.asarray(t, dtype=float)
    return x0 * np.cosh(zeta * t) + eta * np.sinh(zeta * t)


def optimal_cost(x0: float, xi: float, q: float = 1.0, r: float = 1.0, lam: float = 1.0, horizon: float = 1.0) -> float:
    """Exact optimal cost ``V(y*) + λ|y* - ξ|``."""
    zeta, _, y = closed_form(x0, xi, q, r, lam, horizon)
    cz, sz = np.cosh(zeta * horizon), np.sinh(zeta * horizon)
    v = np.sqrt(q * r) * ((x0**2 + y**2) * cz - 2.0 * x0 * y) / sz
    return float(v + lam * abs(y - xi))


# --------------------------------------------------------------------------------------------
# Scalar LQR (paper §Scaling Laws)
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class LQRConfig:
    dof: int = documented(2, "2: (xi, x0); 3: (r, xi, x0), q = 1; 4: (q, r, xi, x0) (lambda = 1 in all)")
    n_steps: int = documented(
        400,
        "Euler steps (not stated by the paper; nomj: 400, where the exact discrete optimum is within "
        "0.3 % (relative L2) of the closed form; at 100 it is 1.2 % away)",
    )
    horizon: float = documented(1.0, "terminal time T (not stated by the paper; nomj: 1)")
    xi_low: float = documented(-0.5, "xi ~ U[xi_low, xi_high] (paper: [-0.5, 1.5])")
    xi_high: float = documented(1.5, "upper end of xi")
    x0_low: float = documented(0.5, "x0 ~ U[x0_low, x0_high] (paper: [0.5, 1])")
    x0_high: float = documented(1.0, "upper end of x0")
    coef_low: float = documented(0.5, "varying q, r ~ U[coef_low, coef_high] (paper: [0.5, 1])")
    coef_high: float = documented(1.0, "upper end of q, r")

    def __post_init__(self):
        self.validate()

    def validate(self):
        """Raise ValueError naming the first bad field."""
        check_common(self)
        if self.dof not in (2, 3, 4):
            raise ValueError(f"dof: must be 2, 3 or 4, got {self.dof!r}")


class LQRProblem(Problem):
    """Scalar LQR with absolute-value terminal cost (paper §Scaling Laws; see :mod:`nomj.problems.lqr`).

    * state ``x ∈ R``, control ``u = ẋ``;
    * cost ``J = ∫_0^T (q x² + r u²) dt + λ |x(T) - ξ|`` — the paper prints ``λ(x(T) - ξ)²`` but its
      closed form (and its remark on the absolute-value term) belong to ``λ|x(T) - ξ|``;
    * DOF 2: ``ξ ~ U[-0.5, 1.5]``, ``x0 ~ U[0.5, 1]``, ``q = r = λ = 1``; DOF 3 also ``r ~ U[0.5, 1]``
      (q = 1); DOF 4 also ``q ~ U[0.5, 1]``;
    * ``T = 1`` and ``N = 400`` are nomj's choices (not stated): Euler's first-order error puts the
      exact discrete optimum 1.2 % (relative L2) from the closed form at N = 100, 0.3 % at N = 400.
    """

    task_type = LQRTask
    has_tokens = False
    terminal_slack = True

    def features(self, env):
        """No token; global ``[x0, ξ, q, r]``."""
        B = env["x0"].shape[0]
        return _empty(env["x0"], B, 0, 1), _empty(env["x0"], B, 0), env["lqr"][:, :4]

    def operator_recipe(self, architecture=None):
        """No obstacles: a 3-layer, 64-wide g1."""
        super().operator_recipe(architecture)
        return "DeepSetsOperator", dict(enc_layers=0, head_width=64, head_layers=3, time_mode="grid")

    def closed_form_controls(self, task):
        t = np.arange(self.n_steps) * self.config.horizon / self.n_steps
        return optimal_control(t, task.x0, task.xi, task.q, task.r, task.lam, self.config.horizon)[:, None]

    def slack_guess(self, task, states):
        return abs(float(states[-1, 0]) - task.xi)

    dynamics = single_integrator_dynamics(1)

    @property
    def intrinsic_dim(self) -> int:
        return self.config.dof - 1  # ξ, then r, then q; the paper's DOF is k + d

    @property
    def initial_dim(self) -> int:
        return 1

    def sample(self, rng) -> LQRTask:
        c = self.config
        xi = rng.uniform(c.xi_low, c.xi_high)
        x0 = rng.uniform(c.x0_low, c.x0_high)
        r = rng.uniform(c.coef_low, c.coef_high) if c.dof >= 3 else 1.0
        q = rng.uniform(c.coef_low, c.coef_high) if c.dof >= 4 else 1.0
        return LQRTask(x0=x0, xi=xi, q=q, r=r, lam=1.0)

    def arrays(self, tasks, max_bumps=None, max_walls=None):
        tasks = [self.check_task(t) for t in tasks]
        return {
            "x0": np.array([[t.x0] for t in tasks]),
            "target": np.array([[t.xi] for t in tasks]),
            "lqr": np.array([[t.x0, t.xi, t.q, t.r, t.lam] for t in tasks]),
        }

    def integrand(self, t, x, u, env, ops):
        _, _, q, r, _ = ops.split(env["lqr"])
        if ops is not CasadiOps:  # per-task coefficients (B,) against (B, N) trajectories
            q, r = q[..., None], r[..., None]
        return q * ops.split(x)[0] ** 2 + r * ops.split(u)[0] ** 2

    def terminal(self, x_final, env, horizon, ops):
        lam = ops.split(env["lqr"])[4]
        return lam * ops.abs(ops.split(x_final - env["target"])[0])
