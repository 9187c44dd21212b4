"""Environment functions: normalization, wall shape, numerical stability."""

import casadi as ca
import numpy as np
import pytest
import torch

from nomj.problems.barriers import gaussian_bumps, rectangle_walls, stable_sigmoid
from nomj.problems.ops import CasadiOps, TorchOps

T = TorchOps


def _bump(points, c, s, h=1.0, normalization="density"):
    pts = torch.as_tensor(points)[None]
    dim = pts.shape[-1]
    cc = torch.as_tensor([c])[None]
    return gaussian_bumps(
        T.points(pts),
        [T.item(cc, d) for d in range(dim)],
        T.item(torch.tensor([[s]])),
        T.item(torch.tensor([[h]])),
        T,
        normalization=normalization,
    )[0].numpy()


def test_gaussian_density_integrates_to_one_2d():
    n = 801
    g = np.linspace(0, 1, n)
    X, Y = np.meshgrid(g, g, indexing="ij")
    vals = _bump(np.stack([X.ravel(), Y.ravel()], 1), (0.45, 0.55), 0.07).reshape(n, n)
    integral = np.trapezoid(np.trapezoid(vals, g, axis=1), g)
    assert abs(integral - 1.0) < 1e-4


def test_gaussian_density_integrates_to_one_3d():
    n = 161
    g = np.linspace(0, 1, n)
    X, Y, Z = np.meshgrid(g, g, g, indexing="ij")
    vals = _bump(np.stack([X.ravel(), Y.ravel(), Z.ravel()], 1), (0.5, 0.5, 0.5), 0.08).reshape(n, n, n)
    integral = np.trapezoid(np.trapezoid(np.trapezoid(vals, g, axis=2), g, axis=1), g)
    assert abs(integral - 1.0) < 1e-3


def test_peak_normalization_has_height_h_at_centre():
    assert _bump(np.array([[0.3, 0.4]]), (0.3, 0.4), 0.02, h=0.7, normalization="peak")[0] == pytest.approx(0.7)
    assert _bump(np.array([[0.3, 0.4]]), (0.3, 0.4), 0.02, normalization="density")[0] == pytest.approx(
        1 / (2 * np.pi * 0.02**2)
    )


def _walls(points, rect, lam=100.0):
    pts = torch.as_tensor(points)[None]
    r = torch.as_tensor([rect])[None]
    return rectangle_walls(T.points(pts), *[T.item(r, i) for i in range(4)], T.item(torch.ones(1, 1)), lam, T)[0]


def test_wall_is_one_inside_and_zero_away():
    rect = (0.2, 0.6, 0.3, 0.5)
    inside = np.array([[0.4, 0.4], [0.25, 0.35], [0.55, 0.45]])
    away = np.array([[0.1, 0.4], [0.7, 0.4], [0.4, 0.2], [0.4, 0.6], [0.9, 0.9]])
    assert _walls(inside, rect).min() > 0.98
    assert _walls(away, rect).max() < 1e-4
    # half on an edge, quarter at a corner
    assert float(_walls(np.array([[0.2, 0.4]]), rect)[0]) == pytest.approx(0.5, abs=1e-4)
    assert float(_walls(np.array([[0.2, 0.3]]), rect)[0]) == pytest.approx(0.25, abs=1e-4)


def test_sigmoid_is_stable_where_the_naive_form_overflows():
    z = torch.tensor([-1e4, -800.0, 0.0, 800.0, 1e4], dtype=torch.float64, requires_grad=True)
    s = stable_sigmoid(z)
    s.sum().backward()
    assert torch.all(torch.isfinite(s)) and torch.all(torch.isfinite(z.grad))
    assert s[0] == 0.0 and s[-1] == 1.0 and s[2] == 0.5
    # casadi: the gradient IPOPT sees is finite far outside a sharp wall
    x = ca.SX.sym("x", 2)
    expr = rectangle_walls(CasadiOps.points(x), 0.2, 0.6, 0.3, 0.5, 1.0, 1000.0, CasadiOps)
    grad = ca.Function("g", [x], [ca.gradient(expr, x), ca.hessian(expr, x)[0]])
    g, H = grad([-5.0, 7.0])
    assert np.all(np.isfinite(np.asarray(g))) and np.all(np.isfinite(np.asarray(H)))
