"""torch and casadi evaluate the same definitions: dynamics, barriers and costs agree."""

import casadi as ca
import numpy as np
import pytest
import torch

from nomj.problems import FAMILIES, UNICYCLE, make, single_integrator_dynamics
from nomj.problems.barriers import gaussian_bumps, rectangle_walls
from nomj.problems.ops import CasadiOps, TorchOps


@pytest.mark.parametrize(
    "dyn", [UNICYCLE, single_integrator_dynamics(2), single_integrator_dynamics(3)], ids=lambda d: d.name
)
def test_dynamics_torch_matches_casadi(dyn, rng):
    xs = rng.normal(size=(50, dyn.nx)) * 3
    us = rng.normal(size=(50, dyn.nu)) * 3
    f_torch = dyn(torch.as_tensor(xs), torch.as_tensor(us)).numpy()
    x, u = ca.SX.sym("x", dyn.nx), ca.SX.sym("u", dyn.nu)
    f = ca.Function("f", [x, u], [dyn.casadi(x, u)])
    f_ca = np.array([np.asarray(f(xs[i], us[i])).ravel() for i in range(50)])
    assert np.max(np.abs(f_torch - f_ca)) < 1e-10
    # and the unicycle is the paper's eq. uni_dyn
    if dyn is UNICYCLE:
        expected = np.stack([xs[:, 3] * np.cos(xs[:, 2]), xs[:, 3] * np.sin(xs[:, 2]), us[:, 0], us[:, 1]], 1)
        assert np.max(np.abs(f_torch - expected)) < 1e-12


@pytest.mark.parametrize("normalization", ["density", "peak"])
@pytest.mark.parametrize("dim", [2, 3])
def test_gaussian_bumps_torch_matches_casadi(dim, normalization, rng):
    nb = 3
    c, v = rng.uniform(0, 1, (nb, dim)), rng.uniform(-0.2, 0.2, (nb, dim))
    s, h = rng.uniform(0.05, 0.1, nb), rng.uniform(0.1, 1, nb)
    pts = rng.uniform(0, 1, (40, dim))
    t = rng.uniform(0, 3, 40)
    T = TorchOps
    bt = gaussian_bumps(
        T.points(torch.as_tensor(pts)[None]),
        [T.item(torch.as_tensor(c)[None], d) for d in range(dim)],
        T.item(torch.as_tensor(s)[None]),
        T.item(torch.as_tensor(h)[None]),
        T,
        t=T.time_point(torch.as_tensor(t)[None]),
        velocities=[T.item(torch.as_tensor(v)[None], d) for d in range(dim)],
        normalization=normalization,
    )[0].numpy()
    x, ts = ca.SX.sym("x", dim), ca.SX.sym("t")
    C = CasadiOps
    expr = gaussian_bumps(
        C.points(x),
        [ca.DM(c[:, d]) for d in range(dim)],
        ca.DM(s),
        ca.DM(h),
        C,
        t=ts,
        velocities=[ca.DM(v[:, d]) for d in range(dim)],
        normalization=normalization,
    )
    f = ca.Function("b", [x, ts], [expr])
    bc = np.array([float(f(pts[i], t[i])) for i in range(40)])
    assert np.max(np.abs(bt - bc)) < 1e-10 * max(1.0, np.max(np.abs(bc)))
    # an independent numpy evaluation of the paper's formula
    ref = np.zeros(40)
    for j in range(nb):
        sq = ((pts - (c[j] + v[j] * t[:, None])) ** 2).sum(1)
        norm = (2 * np.pi * s[j] ** 2) ** (dim / 2) if normalization == "density" else 1.0
        ref += h[j] * np.exp(-sq / (2 * s[j] ** 2)) / norm
    assert np.max(np.abs(bt - ref)) < 1e-10 * max(1.0, ref.max())


def test_walls_torch_matches_casadi(rng):
    walls = np.array([[0.1, 0.25, 0.4, 0.43], [0.5, 0.7, 0.67, 0.7], [0.6, 0.63, 0.2, 0.3]])
    pts = rng.uniform(-0.2, 1.2, (200, 2))
    T = TorchOps
    wt = torch.as_tensor(walls)[None]
    bt = rectangle_walls(
        T.points(torch.as_tensor(pts)[None]),
        *[T.item(wt, i) for i in range(4)],
        T.item(torch.ones(1, 3, dtype=torch.float64)),
        100.0,
        T,
    )[0].numpy()
    x = ca.SX.sym("x", 2)
    expr = rectangle_walls(
        CasadiOps.points(x), *[ca.DM(walls[:, i]) for i in range(4)], ca.DM.ones(3), 100.0, CasadiOps
    )
    f = ca.Function("w", [x], [expr])
    bc = np.array([float(f(p)) for p in pts])
    assert np.max(np.abs(bt - bc)) < 1e-10
    sig = lambda z: 1 / (1 + np.exp(-z))  # noqa: E731 - the textbook form, fine in this range
    ref = sum(
        sig(100 * (pts[:, 0] - a))
        * sig(100 * (b - pts[:, 0]))
        * sig(100 * (pts[:, 1] - c))
        * sig(100 * (d - pts[:, 1]))
        for a, b, c, d in walls
    )
    assert np.max(np.abs(bt - ref)) < 1e-10


@pytest.mark.parametrize("family", sorted(FAMILIES))
def test_cost_torch_matches_casadi(family, rng):
    problem = make(family)
    tasks = problem.sample_tasks(3, seed=7)
    arrays = problem.arrays(tasks)
    env = {k: torch.as_tensor(v, dtype=torch.float64) for k, v in arrays.items()}
    n = min(problem.n_steps, 60)  # the cost accepts any grid; keep the symbolic graph small
    u = torch.as_tensor(rng.normal(size=(3, n, problem.nu)))
    T = torch.as_tensor(rng.uniform(0.5, 2.0, 3)) if problem.free_time else None
    J = problem.cost(env, u, T)
    f = problem.casadi_cost_function(arrays, n_steps=n)
    for i in range(3):
        out = f(U=u[i].numpy().T, T=float(T[i]) if T is not None else 0.0, **problem.casadi_env_values(arrays, i))
        assert abs(float(out["J"]) - float(J[i])) <= 1e-8 * max(1.0, abs(float(J[i])))
        states = problem.rollout(env, u, T)[i].numpy().T
        assert np.max(np.abs(np.asarray(out["X"]) - states)) < 1e-10
