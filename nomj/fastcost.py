"""The replan's fast path for J: the delivery cost of a batch of plans in one compiled pass.

A replan with side candidates scores 2-30 plans of 80 steps under one view (7 walls, a few
pedestrians): some 10^4 numbers, which numpy evaluates through the shared definition
(:meth:`nomj.problems.base.Problem.cost` with ``NumpyOps``) in about 60 small array operations,
0.26 ms for 2 plans and 0.71 ms for 11 measured on this machine — dispatch, not arithmetic (the
casadi function of the same definition, compiled by casadi's JIT, took 0.65 ms for 11: scalar
code cannot beat numpy's vector ``tanh``; it is the number of calls). :func:`delivery_cost`
evaluates the same J — forward-Euler unicycle rollout, ``w1 |u|^2 + w2 B(t, x)`` on the left
points, ``w3 sqrt(|x(T) - x_T|^2 + eps^2) + w4 T`` — in one numba-compiled loop. A wall's four
sigmoids ``σ(z) = (1 + tanh(z/2))/2`` are evaluated as their product's closed form
``1 / ((1 + a)(1 + C_x/a)(1 + b)(1 + C_y/b))`` with ``a = exp(-λ x)·exp(λ x_left)``,
``C_x = exp(-λ (x_right - x_left))`` (and ``b``, ``C_y`` in y): two ``exp`` per point for all the
walls, none per wall, where the shared definition takes four ``tanh`` per (point, wall). The
terms are positive, so nothing cancels; equal to the ``tanh`` form to rounding (|ΔJ| ≤ 3e-12 on
J of order 10^3 in ``nomj bench latency``). This is a second implementation of
:class:`nomj.problems.delivery.DeliveryProblem`'s cost, as :mod:`nomj.fastpath` is of the
networks: tested equal to the shared definition (``tests/test_fastcost.py``: 1e-10 relative on
random plans, standing and walking pedestrians, both bump normalizations, the prediction
horizon, generated office walls; and to a barrier worked by hand), and used only where :func:`supports` says the problem is that one — a subclass that
changes the cost falls back to the shared definition. ``nomj bench latency`` prints both side by
side.
"""

from __future__ import annotations

import math

import numpy as np

#: numba's fastmath flags for the kernel (reassociation and contraction let LLVM vectorize the
#: wall loop; the test's 1e-10 holds with them)
FASTMATH = {"nsz", "arcp", "contract", "afn", "reassoc"}

import numba  # noqa: E402  (this module is imported where the fast path is used)


@numba.njit(cache=True, fastmath=FASTMATH)
def _kernel(x0, u, dt, T, target, walls, wall_w, bc, bv, bs, bh, moving, tau, density, p):
    w1, w2, w3, w4, lam, eps = p[0], p[1], p[2], p[3], p[4], p[5]
    B, N = u.shape[0], u.shape[1]
    W, M = walls.shape[0], bc.shape[0]
    # per wall: exp(lam x_left), exp(lam y_bottom), and Cx = exp(-lam (x_right - x_left)), Cy
    kx, ky = np.exp(lam * walls[:, 0]), np.exp(lam * walls[:, 2])
    cx_, cy_ = np.exp(-lam * (walls[:, 1] - walls[:, 0])), np.exp(-lam * (walls[:, 3] - walls[:, 2]))
    J = np.empty(B)
    xs = np.empty((B, N + 1, 4))
    for b in range(B):
        x, y, phi, v = x0[b, 0], x0[b, 1], x0[b, 2], x0[b, 3]
        h = dt[b]
        run = 0.0
        for k in range(N):
            xs[b, k, 0], xs[b, k, 1], xs[b, k, 2], xs[b, k, 3] = x, y, phi, v
            s, a = u[b, k, 0], u[b, k, 1]
            t = k * h
            shift = (tau * math.tanh(t / tau) if tau > 0.0 else t) if moving else 0.0
            barrier = 0.0
            for j in range(M):
                if bh[j] == 0.0:
                    continue
                cx, cy = bc[j, 0], bc[j, 1]
                if moving:
                    cx += bv[j, 0] * shift
                    cy += bv[j, 1] * shift
                var = bs[j] * bs[j]
                val = bh[j] * math.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (2.0 * var))
                if density:
                    val /= 2.0 * math.pi * var
                barrier += val
            ex, ey = math.exp(-lam * x), math.exp(-lam * y)
            for j in range(W):
                if wall_w[j] == 0.0:
                    continue
                # the four sigmoids' product = 1 / ((1 + qa)(1 + Cx/qa)(1 + qb)(1 + Cy/qb))
                qa = ex * kx[j]  # exp(-lam (x - x_left))
                qb = ey * ky[j]  # exp(-lam (y - y_bottom))
                fx = 1.0 + qa + cx_[j] / qa + cx_[j]
                fy = 1.0 + qb + cy_[j] / qb + cy_[j]
                barrier += wall_w[j] / (fx * fy)
            run += (w1 * (s * s + a * a) + w2 * barrier) * h
            x, y, phi, v = x + h * v * math.cos(phi), y + h * v * math.sin(phi), phi + h * s, v + h * a
        xs[b, N, 0], xs[b, N, 1], xs[b, N, 2], xs[b, N, 3] = x, y, phi, v
        d = (x - target[0]) ** 2 + (y - target[1]) ** 2 + (phi - target[2]) ** 2 + (v - target[3]) ** 2
        J[b] = run + w3 * math.sqrt(d + eps * eps) + w4 * T[b]
    return J, xs


@numba.njit(cache=True)
def _unicycle_rollout(x0, u, dt):
    n = u.shape[0]
    xs = np.empty((n + 1, 4))
    x, y, phi, v = x0[0], x0[1], x0[2], x0[3]
    for k in range(n):
        xs[k, 0], xs[k, 1], xs[k, 2], xs[k, 3] = x, y, phi, v
        x, y, phi, v = x + dt * v * math.cos(phi), y + dt * v * math.sin(phi), phi + dt * u[k, 0], v + dt * u[k, 1]
    xs[n, 0], xs[n, 1], xs[n, 2], xs[n, 3] = x, y, phi, v
    return xs


def unicycle_rollout(x0, u, dt: float) -> np.ndarray:
    """The forward-Euler unicycle states ``(N + 1, 4)`` of one plan ``u`` ``(N, 2)`` from ``x0``: the
    recursion of :func:`nomj.problems.dynamics.unicycle_euler_rollout` in one compiled loop (its
    numpy form is ~15 small array operations, 50 µs for 80 steps; tested equal to 1e-12)."""
    return _unicycle_rollout(_f64(np.asarray(x0, dtype=np.float64).reshape(4)), _f64(u), float(dt))


#: the largest |coordinate| and width of a wall (nomj.problems.tasks.WALL_BOUNDS: [-0.5, 1.5])
MAX_WALL_COORDINATE = 2.0


def supports(problem) -> bool:
    """Whether :func:`delivery_cost` computes ``problem``'s J: a :class:`DeliveryProblem` whose cost
    and dynamics are the class's own (a subclass that overrides them is not), with a wall sharpness
    λ for which the closed form's exponentials cannot overflow (λ < 350)."""
    from .problems.delivery import DeliveryProblem
    from .problems.dynamics import UNICYCLE

    cls = type(problem)
    return (
        isinstance(problem, DeliveryProblem)
        and all(getattr(cls, m) is getattr(DeliveryProblem, m) for m in ("integrand", "terminal", "barrier", "cost"))
        and problem.dynamics is UNICYCLE
        # exp(λ·x_left) and exp(-λ·width) stay finite and nonzero for walls inside WALL_BOUNDS
        and problem.config.sharpness * MAX_WALL_COORDINATE < 700.0
    )


def delivery_cost(problem, arrays: dict, u: np.ndarray, horizon) -> tuple[np.ndarray, np.ndarray]:
    """``(J (B,), states (B, N+1, 4))`` of the plans ``u`` ``(B, N, 2)`` (float64) under the one task
    of ``arrays`` (:meth:`Problem.arrays` of one task), from its ``x0``; ``horizon`` ``(B,)`` for the
    free-time problem (else the config's). The same numbers as ``problem.cost`` (module docstring)."""
    c = problem.config
    u = _f64(u)
    B = u.shape[0]
    T = np.empty(B)
    T[:] = problem.horizon_of(horizon)
    x0 = np.repeat(_f64(arrays["x0"][:1]), B, 0)
    walls, wall_w = (_f64(arrays["wall"][0]), _f64(arrays["wall_w"][0])) if "wall" in arrays else (_NO_WALLS, _NONE)
    if "bump_c" in arrays:
        bc, bs, bh = _f64(arrays["bump_c"][0]), _f64(arrays["bump_sigma"][0]), _f64(arrays["bump_h"][0])
    else:
        bc, bs, bh = _NO_BUMPS, _NONE, _NONE
    moving = "bump_v" in arrays
    bv = _f64(arrays["bump_v"][0]) if moving else np.zeros_like(bc)
    params = np.array([c.w1, c.w2, c.w3, c.w4, c.sharpness, c.norm_eps])
    target = _f64(arrays["target"][0])
    density = c.bump_normalization == "density"
    return _kernel(
        x0,
        u,
        T / u.shape[1],
        T,
        target,
        walls,
        wall_w,
        bc,
        bv,
        bs,
        bh,
        moving,
        float(c.prediction_horizon),
        density,
        params,
    )


_NO_WALLS, _NO_BUMPS, _NONE = np.zeros((0, 4)), np.zeros((0, 2)), np.zeros(0)


def _f64(a) -> np.ndarray:
    """A C-contiguous, writable float64 array (numba compiles read-only arrays as another type)."""
    return np.require(a, np.float64, ("C", "W"))


def warm() -> None:
    """Load (or compile, the first time on a machine) the kernels, so that no replan pays for it."""
    unicycle_rollout(np.zeros(4), np.zeros((1, 2)), 0.1)
    z2, z1 = np.zeros((1, 4)), np.zeros(1)
    _kernel(
        z2,
        np.zeros((1, 1, 2)),
        np.ones(1),
        np.ones(1),
        np.zeros(4),
        z2,
        z1,
        np.zeros((1, 2)),
        np.zeros((1, 2)),
        z1 + 1,
        z1,
        False,
        0.0,
        True,
        np.ones(6),
    )


# ---- the unicycle's plan, task to states, in one compiled call -------------------------------
@numba.njit(cache=True)
def _dense(h, W, b, relu):
    """``relu(h @ W + b)`` (float32) as a loop: at batch 1 a matrix-vector product in a compiled
    loop beats BLAS's and onnxruntime's per-call set-up (module docstring of CompiledUnicyclePlan)."""
    out = b.copy()
    for i in range(W.shape[0]):
        xi = h[i]
        if xi != 0.0:
            for j in range(W.shape[1]):
                out[j] += xi * W[i, j]
    if relu:
        for j in range(out.shape[0]):
            if out[j] < 0.0:
                out[j] = 0.0
    return out


@numba.njit(cache=True)
def _unicycle_plan(x0, target, bumps, enc_w, enc_b, head_w, head_b, out_scale, n_steps, dt):
    """DeepSets on the unicycle's features (tokens ``[c_x, c_y, h, σ²]``, global ``[x0, target]``, in
    float32 as ``numpy_features`` casts them), the controls ``out_scale · out`` and their Euler states."""
    width = enc_w[len(enc_w) - 1].shape[1]
    pooled = np.zeros(width, np.float32)
    m = bumps.shape[0]
    for k in range(m):
        h = np.empty(4, np.float32)
        h[0], h[1], h[2] = np.float32(bumps[k, 0]), np.float32(bumps[k, 1]), np.float32(bumps[k, 3])
        s = np.float32(bumps[k, 2])
        h[3] = s * s
        for layer in range(len(enc_w)):
            h = _dense(h, enc_w[layer], enc_b[layer], True)
        pooled += h
    if m > 0:
        pooled /= np.float32(m)
    g = np.empty(8 + width, np.float32)
    for k in range(4):
        g[k], g[4 + k] = np.float32(x0[k]), np.float32(target[k])
    g[8:] = pooled
    last = len(head_w) - 1
    for layer in range(len(head_w)):
        g = _dense(g, head_w[layer], head_b[layer], layer < last)
    u = np.empty((n_steps, 2))
    scale = np.float32(out_scale)
    for k in range(n_steps):
        u[k, 0], u[k, 1] = np.float64(scale * g[2 * k]), np.float64(scale * g[2 * k + 1])
    return u, _unicycle_rollout(x0, u, dt)


class CompiledUnicyclePlan:
    """The unicycle operator's plan from a task — features, the DeepSets network (float32, the same
    weights) and the Euler states — in one compiled call: a second implementation of
    ``numpy_features`` + :class:`nomj.fastpath.NumpyDeepSets` + :func:`unicycle_rollout` (tested equal
    to float32 rounding). At batch 1 the network is a few matrix-vector products; onnxruntime and
    numpy pay more around them (set-up per call, the task's arrays and features in Python) than for
    them: measured 72 against 220 µs for the shipped network, task to ``Plan``, 50 tasks in sequence.

    :meth:`supports` takes what this twin reproduces: :class:`~nomj.problems.unicycle.UnicycleProblem`
    with its own features and arrays, a fixed-horizon DeepSets grid operator with an encoder, no
    control bound, no time scaling."""

    def __init__(self, problem, operator):
        from .fastpath import NumpyDeepSets

        if not self.supports(problem, operator):
            raise ValueError("operator: the compiled unicycle plan takes a unicycle DeepSets grid operator")
        net = NumpyDeepSets(operator)
        self.enc_w, self.enc_b = numba.typed.List([w for w, _ in net.g2]), numba.typed.List([b for _, b in net.g2])
        self.head_w, self.head_b = numba.typed.List([w for w, _ in net.g1]), numba.typed.List([b for _, b in net.g1])
        self.out_scale, self.n_steps = float(net.out_scale), int(net.n_steps)
        self.horizon = float(problem.config.horizon)
        # compile (or load the cached kernels) now, so that no plan pays for it
        _unicycle_plan(
            np.zeros(4), np.zeros(4), np.zeros((1, 4)), self.enc_w, self.enc_b, self.head_w, self.head_b, 1.0, 1, 0.1
        )

    @staticmethod
    def supports(problem, operator) -> bool:
        from .operators import DeepSetsOperator
        from .problems.unicycle import UnicycleProblem

        cls = type(problem)
        return (
            isinstance(problem, UnicycleProblem)
            and all(getattr(cls, m) is getattr(UnicycleProblem, m) for m in ("features", "arrays"))
            and isinstance(operator, DeepSetsOperator)
            and operator.time_mode == "grid"
            and operator.use_encoder
            and not (operator.free_time or operator.u_bound or operator.time_scaled)
            and operator.nu == 2
        )

    def __call__(self, task) -> tuple[np.ndarray, np.ndarray]:
        """``(u (N, 2), states (N + 1, 4))``, float64, of the one ``task``."""
        bumps = np.array([(b.center[0], b.center[1], b.sigma, b.height) for b in task.bumps], dtype=np.float64)
        return _unicycle_plan(
            np.array(task.x0, dtype=np.float64),
            np.array(task.target, dtype=np.float64),
            bumps.reshape(-1, 4),
            self.enc_w,
            self.enc_b,
            self.head_w,
            self.head_b,
            self.out_scale,
            self.n_steps,
            self.horizon / self.n_steps,
        )
