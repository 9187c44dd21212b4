"""Environment functions B(t, x): Gaussian-mixture bumps and sigmoid rectangle walls.

All functions take state *points* and item parameters laid out as described in
:mod:`nomj.problems.ops`, so that the same code is evaluated on torch batches and on casadi
symbols. Padding items carry zero height (bumps) or zero weight (walls) and contribute exactly 0.
"""

from __future__ import annotations

from .ops import TorchOps

#: Bump normalizations. ``"density"`` is the paper's normalized isotropic Gaussian density
#: ``h·(2πσ²)^(-D/2)·exp(-|x-c|²/(2σ²))`` (eq. ``gauss``); ``"peak"`` is the peak-1 bump
#: ``h·exp(-|x-c|²/(2σ²))``, on the same scale as the sigmoid walls.
BUMP_NORMALIZATIONS = ("density", "peak")


def stable_sigmoid(z, ops=TorchOps):
    """Logistic sigmoid ``1/(1+exp(-z))`` written as ``(1 + tanh(z/2))/2``.

    The naive form overflows ``exp(-z)`` for very negative ``z`` (λ·distance reaches several
    hundred for sharp walls), which turns IPOPT's gradients into NaN. ``tanh`` saturates
    to ±1 without overflow and its derivative ``1 - tanh²`` underflows cleanly to 0.
    """
    return 0.5 * (1.0 + ops.tanh(0.5 * z))


def gaussian_bumps(
    points,
    centers,
    sigmas,
    heights,
    ops=TorchOps,
    t=None,
    velocities=None,
    normalization: str = "density",
    prediction_horizon: float = 0.0,
):
    """Gaussian mixture ``Σ_j h_j N(x; c_j(t), σ_j² I)`` (paper eqs. ``gauss``, ``moving_gauss``).

    Args:
        points: list of D state-position components (``ops.points`` layout).
        centers: list of D centre components ``c_j`` (``ops.item`` layout). For moving bumps
            these are the centres at ``t = 0``.
        sigmas: isotropic standard deviations ``σ_j`` (item layout, > 0 also for padding).
        heights: heights ``h_j`` (item layout; 0 for padding items).
        ops: backend.
        t: time point (``ops.time_point`` layout); needed with ``velocities``.
        velocities: list of D velocity components ``v_j``: ``c_j(t) = c_j + v_j·t``.
        normalization: ``"density"`` (paper) or ``"peak"``; see :data:`BUMP_NORMALIZATIONS`.
        prediction_horizon: τ > 0 saturates the constant-velocity prediction smoothly,
            ``c_j(t) = c_j + v_j·τ·tanh(t/τ)`` (≈ ``c_j + v_j·t`` for t ≪ τ, at most ``v_j·τ`` away):
            a departure from eq. ``moving_gauss`` for pedestrians whose velocity is an estimate
            that holds for seconds, not for a whole plan (0 = the paper's unbounded line).

    Returns:
        B at each point, reduced over items.
    """
    if normalization not in BUMP_NORMALIZATIONS:
        raise ValueError(f"bump_normalization must be one of {BUMP_NORMALIZATIONS}, got {normalization!r}")
    dim = len(points)
    sq = 0.0
    for d in range(dim):
        if velocities is None:
            c = centers[d]
        elif prediction_horizon > 0:
            c = centers[d] + velocities[d] * (prediction_horizon * ops.tanh(t / prediction_horizon))
        else:
            c = centers[d] + velocities[d] * t
        sq = sq + (points[d] - c) ** 2
    var = sigmas**2
    value = heights * ops.exp(-sq / (2.0 * var))
    if normalization == "density":
        value = value / (2.0 * ops.pi * var) ** (dim / 2.0)
    return ops.sum_items(value)


def rectangle_walls(points, x_left, x_right, y_bottom, y_top, weights, sharpness: float, ops=TorchOps):
    """Sum of sigmoid rectangle barriers (paper eq. ``wall``).

    ``B_j(x) = σ(λ(x - a_j))·σ(λ(b_j - x))·σ(λ(y - c_j))·σ(λ(d_j - y))`` with the rectangle
    tuple read as ``[a, b, c, d] = [x-left, x-right, y-bottom, y-top]`` (paper §Maze). Only the
    first two state components (the position in the plane) enter.

    Args:
        points: list of state components; components 0 and 1 are x and y.
        x_left, x_right, y_bottom, y_top: wall bounds (item layout).
        weights: 1 for real walls, 0 for padding (item layout).
        sharpness: λ.
        ops: backend.
    """
    x, y = points[0], points[1]
    lam = sharpness
    value = (
        stable_sigmoid(lam * (x - x_left), ops)
        * stable_sigmoid(lam * (x_right - x), ops)
        * stable_sigmoid(lam * (y - y_bottom), ops)
        * stable_sigmoid(lam * (y_top - y), ops)
    )
    return ops.sum_items(weights * value)
