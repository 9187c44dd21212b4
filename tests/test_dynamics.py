"""Forward Euler converges at first order to a fine RK45 reference."""

import numpy as np
import pytest
import torch
from scipy.integrate import solve_ivp

from nomj.problems import UNICYCLE, single_integrator_dynamics


def _control(t):
    return np.stack([np.sin(2.0 * t) + 0.5, 1.0 - np.cos(3.0 * t)], axis=-1)


def _reference(x0, horizon):
    def rhs(t, x):
        u = _control(np.asarray(t))
        return [x[3] * np.cos(x[2]), x[3] * np.sin(x[2]), u[0], u[1]]

    sol = solve_ivp(rhs, (0.0, horizon), x0, method="RK45", rtol=1e-12, atol=1e-12)
    return sol.y[:, -1]


def test_unicycle_euler_is_first_order():
    x0 = np.array([0.1, -0.2, 0.3, 0.5])
    horizon = 2.0
    ref = _reference(x0, horizon)
    errors = []
    for n in (50, 100, 200, 400):
        t = np.arange(n) * horizon / n
        u = torch.as_tensor(_control(t))[None]
        xs = UNICYCLE.rollout(torch.as_tensor(x0)[None], u, horizon / n)
        errors.append(np.linalg.norm(xs[0, -1].numpy() - ref))
    ratios = np.array(errors[:-1]) / np.array(errors[1:])
    assert np.all((ratios > 1.8) & (ratios < 2.2)), (errors, ratios)


def test_single_integrator_rollout_is_euler(rng):
    dyn = single_integrator_dynamics(3)
    x0 = torch.as_tensor(rng.normal(size=(4, 3)))
    u = torch.as_tensor(rng.normal(size=(4, 7, 3)))
    dt = torch.as_tensor([0.1, 0.2, 0.3, 0.4])
    xs = dyn.rollout(x0, u, dt)
    x = x0.clone()
    for k in range(7):
        x = x + dt[:, None] * u[:, k]
        assert torch.allclose(xs[:, k + 1], x, atol=1e-12)


@pytest.mark.parametrize(
    "dyn", [UNICYCLE, single_integrator_dynamics(2), single_integrator_dynamics(3)], ids=lambda d: d.name
)
def test_loop_free_rollout_is_the_euler_recursion(dyn, rng):
    x0 = torch.as_tensor(rng.normal(size=(5, dyn.nx)))
    u = torch.as_tensor(rng.normal(size=(5, 80, dyn.nu)) * 2)
    for dt in (0.03, torch.as_tensor(rng.uniform(0.01, 0.05, 5))):
        fast = dyn.rollout(x0, u, dt)
        loop = dyn.rollout_loop(x0, u, dt)
        assert fast.shape == loop.shape == (5, 81, dyn.nx)
        assert torch.max(torch.abs(fast - loop)) < 1e-12


def test_rollout_is_differentiable():
    u = torch.zeros(2, 10, 2, dtype=torch.float64, requires_grad=True)
    x0 = torch.tensor([[0.0, 0.0, np.pi / 2, 0.0]] * 2, dtype=torch.float64)
    xs = UNICYCLE.rollout(x0, u, 0.1)
    xs[:, -1, 1].sum().backward()
    # y(T) grows with early acceleration along the initial heading (sin φ = 1)
    assert u.grad[:, 0, 1].min() > 0.05
