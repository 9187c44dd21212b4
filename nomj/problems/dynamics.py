"""Continuous-time dynamics ``ẋ = f(x, u)`` and their forward-Euler discretization.

Each right-hand side is written once against :mod:`nomj.problems.ops` and serves torch
(batched, differentiable), casadi (symbolic, for the NLP) and the MuJoCo tracker (which calls
the torch/numpy path to predict reference states).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .ops import CasadiOps, TorchOps, is_tensor, ops_for

if TYPE_CHECKING:  # torch is imported where a tensor is made (nomj.problems.ops.is_tensor)
    import torch


def single_integrator(x, u, ops=None):
    """Single integrator ``ẋ = u`` (paper eq. ``dynamics_gauss``), any dimension D."""
    return u


def unicycle(x, u, ops=None):
    """Enhanced unicycle (paper eq. ``uni_dyn``; LaValle 2006, §13.2.4).

    State ``x = (x, y, φ, v)``: position, heading from the x-axis, forward speed.
    Control ``u = (u, a)``: steering rate ``φ̇`` and acceleration ``v̇``.
    """
    ops = ops or ops_for(x)
    _, _, phi, v = ops.split(x)
    steer, accel = ops.split(u)
    return ops.stack([v * ops.cos(phi), v * ops.sin(phi), steer, accel])


def single_integrator_euler_rollout(x0, u, dt):
    """Forward-Euler rollout of ``ẋ = u``: a cumulative sum (the same recursion, no Python loop);
    torch or numpy."""
    ops = ops_for(u)
    dt_u = dt[..., None] if getattr(dt, "ndim", 0) == 2 else dt
    return ops.cat([x0[:, None], x0[:, None] + ops.cumsum(dt_u * u, 1)], 1)


def unicycle_euler_rollout(x0, u, dt):
    """Forward-Euler rollout of :func:`unicycle` without a Python loop (torch, batched).

    In the unicycle, φ and v do not depend on the position, so the Euler recursion
    ``φ_{k+1} = φ_k + dt u_k``, ``v_{k+1} = v_k + dt a_k``, ``p_{k+1} = p_k + dt v_k (cos φ_k, sin φ_k)``
    is a pair of cumulative sums followed by a third. The result is the same recursion (tested
    against the step-by-step loop to 1e-12), at a fraction of the cost for N = 80 steps.
    """
    ops = ops_for(u)
    dt = dt if getattr(dt, "ndim", 0) == 0 else dt.reshape(-1, 1)
    phi0, v0 = x0[:, 2:3], x0[:, 3:4]
    steer, accel = u[..., 0], u[..., 1]
    phi = ops.cat([phi0, phi0 + ops.cumsum(dt * steer, 1)], 1)  # (B, N+1)
    v = ops.cat([v0, v0 + ops.cumsum(dt * accel, 1)], 1)
    dx = dt * v[:, :-1] * ops.cos(phi[:, :-1])
    dy = dt * v[:, :-1] * ops.sin(phi[:, :-1])
    x = ops.cat([x0[:, 0:1], x0[:, 0:1] + ops.cumsum(dx, 1)], 1)
    y = ops.cat([x0[:, 1:2], x0[:, 1:2] + ops.cumsum(dy, 1)], 1)
    return ops.stack([x, y, phi, v])


@dataclass(frozen=True)
class Dynamics:
    """A named right-hand side with its state and control dimensions."""

    name: str
    nx: int
    nu: int
    rhs: Callable
    #: optional loop-free evaluation of the same Euler recursion (x0, u, dt) -> states
    fast_rollout: Callable | None = None

    def __call__(self, x, u, ops=None):
        return self.rhs(x, u, ops)

    def euler_step(self, x, u, dt, ops=None):
        """One forward-Euler step ``x + dt·f(x, u)``."""
        return x + dt * self.rhs(x, u, ops)

    def rollout(self, x0: torch.Tensor, u: torch.Tensor, dt) -> torch.Tensor:
        """Forward-Euler rollout in torch.

        Args:
            x0: initial states ``(B, nx)``.
            u: controls ``(B, N, nu)``, piecewise constant on the N intervals.
            dt: step, a float or a ``(B,)`` tensor (free-terminal-time problems, dt = T/N).

        Returns:
            States ``(B, N + 1, nx)`` at the grid points ``t_k = k·dt``.
        """
        if getattr(dt, "ndim", 0) > 0:
            dt = dt.reshape(-1, 1)
        if self.fast_rollout is not None:
            return self.fast_rollout(x0, u, dt)
        return self.rollout_loop(x0, u, dt)

    def rollout_loop(self, x0: torch.Tensor, u: torch.Tensor, dt) -> torch.Tensor:
        """The step-by-step Euler recursion (the reference every faster rollout is tested against)."""
        import torch

        if is_tensor(dt) and dt.ndim > 0:
            dt = dt.reshape(-1, 1)
        xs = [x0]
        x = x0
        for k in range(u.shape[1]):
            x = x + dt * self.rhs(x, u[:, k], TorchOps)
            xs.append(x)
        return torch.stack(xs, dim=1)

    def rollout_numpy(self, x0, u, dt) -> np.ndarray:
        """Forward-Euler rollout of one plan in float64 numpy: ``(N, nu)`` -> ``(N + 1, nx)``."""
        if self.fast_rollout is not None:  # written for torch and numpy alike
            return self.fast_rollout(np.asarray(x0, float)[None], np.asarray(u, float)[None], float(dt))[0]
        import torch

        with torch.no_grad():
            xs = self.rollout(
                torch.as_tensor(np.asarray(x0, float))[None], torch.as_tensor(np.asarray(u, float))[None], float(dt)
            )
        return xs[0].numpy()

    def casadi(self, x, u):
        """Symbolic right-hand side for casadi column vectors."""
        return self.rhs(x, u, CasadiOps)


SINGLE_INTEGRATOR_2D = Dynamics("single-integrator-2d", 2, 2, single_integrator, single_integrator_euler_rollout)
SINGLE_INTEGRATOR_3D = Dynamics("single-integrator-3d", 3, 3, single_integrator, single_integrator_euler_rollout)
SINGLE_INTEGRATOR_1D = Dynamics("single-integrator-1d", 1, 1, single_integrator, single_integrator_euler_rollout)
UNICYCLE = Dynamics("unicycle", 4, 2, unicycle, unicycle_euler_rollout)


def single_integrator_dynamics(dim: int) -> Dynamics:
    return {1: SINGLE_INTEGRATOR_1D, 2: SINGLE_INTEGRATOR_2D, 3: SINGLE_INTEGRATOR_3D}[dim]
