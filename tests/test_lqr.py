"""The corrected LQR closed form against perturbations and a casadi direct solve."""

import casadi as ca
import numpy as np
import pytest
import torch

from nomj.problems import make
from nomj.problems.lqr import closed_form, optimal_control, optimal_cost

# (x0, xi, q, r, lam): xi inside the clamp, above it, below it, and a DOF-4-like instance
CASES = [(0.8, 0.4, 1.0, 1.0, 1.0), (0.6, 1.5, 1.0, 1.0, 1.0), (0.9, -0.5, 1.0, 0.6, 1.0), (0.7, 1.2, 0.7, 0.55, 1.0)]


def _clamp_state(x0, xi, q, r, lam, T=1.0):
    zeta, _, y = closed_form(x0, xi, q, r, lam, T)
    m = x0 / np.cosh(zeta * T)
    half = lam * np.tanh(zeta * T) / (2 * np.sqrt(q * r))
    return "inside" if m - half < xi < m + half else "clamped"


def test_cases_cover_both_regimes():
    assert {_clamp_state(*c) for c in CASES} == {"inside", "clamped"}


def _fine_cost(u, x0, xi, q, r, lam, T=1.0):
    problem = make("lqr4", horizon=T)
    env = {"x0": torch.tensor([[x0]]), "target": torch.tensor([[xi]]), "lqr": torch.tensor([[x0, xi, q, r, lam]])}
    return float(problem.cost({k: v.double() for k, v in env.items()}, torch.as_tensor(u)[None, :, None]))


@pytest.mark.parametrize("case", CASES)
def test_closed_form_beats_every_small_perturbation(case, rng):
    n = 4000
    t = np.arange(n) / n
    u_star = optimal_control(t, *case)
    j_star = _fine_cost(u_star, *case)
    assert j_star == pytest.approx(optimal_cost(*case), abs=2e-3)  # Euler at N = 4000
    for _ in range(20):
        a = rng.normal(size=4)
        phi = a[0] + a[1] * np.sin(np.pi * t) + a[2] * np.cos(2 * np.pi * t) + a[3] * t
        assert _fine_cost(u_star + 0.05 * phi, *case) > j_star


def _direct_solve(case, n, T=1.0):
    x0, xi, q, r, lam = case
    opti = ca.Opti()
    X, U, s = opti.variable(n + 1), opti.variable(n), opti.variable()
    dt = T / n
    opti.subject_to(X[0] == x0)
    opti.subject_to(X[1:] == X[:-1] + dt * U)
    opti.subject_to(s >= X[n] - xi)  # s = |x(T) - ξ| exactly, without a kink for IPOPT
    opti.subject_to(s >= xi - X[n])
    opti.minimize(dt * ca.sumsqr(np.sqrt(q) * X[:-1]) + dt * r * ca.sumsqr(U) + lam * s)
    opti.solver("ipopt", {"print_time": False}, {"print_level": 0, "tol": 1e-12, "sb": "yes"})
    sol = opti.solve()
    return np.asarray(sol.value(U)).ravel()


@pytest.mark.parametrize("case", CASES)
def test_direct_solve_converges_to_the_closed_form(case):
    errors = []
    for n in (50, 100, 200, 400):
        t = np.arange(n) / n
        errors.append(np.max(np.abs(_direct_solve(case, n) - optimal_control(t, *case))))
    assert errors[-1] < 5e-3
    assert all(b < 0.7 * a for a, b in zip(errors, errors[1:])), errors


def test_paper_formula_is_wrong_and_ours_is_right():
    """The paper's ζ = √(r/q) and B = λ/(2√(qr)cosh ζT) give a higher cost than the corrected form."""
    x0, xi, q, r, lam, T = 0.9, 1.4, 1.0, 0.5, 1.0, 1.0
    n = 4000
    t = np.arange(n) / n
    zeta_p = np.sqrt(r / q)
    m = x0 / np.cosh(zeta_p * T)
    half = lam / (2 * np.sqrt(q * r) * np.cosh(zeta_p * T))
    y = np.clip(xi, m - half, m + half)
    eta = (y - x0 * np.cosh(zeta_p * T)) / np.sinh(zeta_p * T)
    u_paper = zeta_p * (x0 * np.sinh(zeta_p * t) + eta * np.cosh(zeta_p * t))
    case = (x0, xi, q, r, lam)
    assert _fine_cost(optimal_control(t, *case), *case) < _fine_cost(u_paper, *case) - 1e-2


@pytest.mark.parametrize("case", CASES)
def test_the_closed_form_state_integrates_its_control(case):
    """x*(t) of the closed form is the integral of u*(t) from x0 (ẋ = u), and ends at the y* the
    cost is evaluated at: a wrong ζ, η or clamp breaks one of the two."""
    from nomj.problems.lqr import optimal_state

    t = np.linspace(0.0, 1.0, 4001)
    x = optimal_state(t, *case)
    u = optimal_control(t, *case)
    integral = case[0] + np.concatenate([[0.0], np.cumsum((u[1:] + u[:-1]) / 2 * np.diff(t))])
    assert np.max(np.abs(x - integral)) < 1e-6
    assert x[-1] == pytest.approx(closed_form(*case, 1.0)[2], abs=1e-9)
