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

import numpy as np


def closed_form(x0: float, xi: float, q: float = 1.0, r: float = 1.0, lam: float = 1.0,
                horizon: float = 1.0):
    """Return ``(zeta, eta, y_star)`` of the optimal solution (see module docstring)."""
    zeta = np.sqrt(q / r)
    cz, sz = np.cosh(zeta * horizon), np.sinh(zeta * horizon)
    m = x0 / cz
    half_width = lam * np.tanh(zeta * horizon) / (2.0 * np.sqrt(q * r))
    y_star = float(np.clip(xi, m - half_width, m + half_width))
    eta = (y_star - x0 * cz) / sz
    return float(zeta), float(eta), y_star


def optimal_control(t, x0: float, xi: float, q: float = 1.0, r: float = 1.0, lam: float = 1.0,
                    horizon: float = 1.0) -> np.ndarray:
    """``u*(t) = ζ(x0 sinh(ζt) + η cosh(ζt))`` at times ``t``."""
    zeta, eta, _ = closed_form(x0, xi, q, r, lam, horizon)
    t = np.asarray(t, dtype=float)
    return zeta * (x0 * np.sinh(zeta * t) + eta * np.cosh(zeta * t))


def optimal_state(t, x0: float, xi: float, q: float = 1.0, r: float = 1.0, lam: float = 1.0,
                  horizon: float = 1.0) -> np.ndarray:
    """``x*(t) = x0 cosh(ζt) + η sinh(ζt)``."""
    zeta, eta, _ = closed_form(x0, xi, q, r, lam, horizon)
    t = np.asarray(t, dtype=float)
    return x0 * np.cosh(zeta * t) + eta * np.sinh(zeta * t)


def optimal_cost(x0: float, xi: float, q: float = 1.0, r: float = 1.0, lam: float = 1.0,
                 horizon: float = 1.0) -> float:
    """Exact optimal cost ``V(y*) + λ|y* - ξ|``."""
    zeta, _, y = closed_form(x0, xi, q, r, lam, horizon)
    cz, sz = np.cosh(zeta * horizon), np.sinh(zeta * horizon)
    v = np.sqrt(q * r) * ((x0 ** 2 + y ** 2) * cz - 2.0 * x0 * y) / sz
    return float(v + lam * abs(y - xi))
