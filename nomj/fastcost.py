"""The replan's compiled fast paths: J, the plans, the shift and the tracker's set-up in numba.

Each is a second implementation of a shared definition, tested equal to it (``tests/test_fastcost.py``)
and used only where its ``supports`` says the problem (and operator) are the ones it reproduces:

* :func:`delivery_cost` — the delivery cost J of a batch of plans (below);
* :class:`CompiledUnicyclePlan` — the unicycle operator's plan from a task;
* :class:`CompiledDeliveryPlan` — the delivery operator's plans for a view and its variants, and
  their J: NO-MPC's replan from its views to scored plans in one call;
* :func:`shift_arrays` and :func:`tracker_arrays` — the previous plan's shifted tail and the
  tracker's SI arrays, numpy's ``interp`` and the :class:`~nomj.units.Units` conversions to the last bit.

``nomj bench latency`` prints each beside the path it replaces.

**J.** A replan with side candidates scores 2-30 plans of 80 steps under one view (7 walls, a few
pedestrians): some 10^4 numbers, which numpy evaluates through the shared definition
(:meth:`nomj.problems.base.Problem.cost` with ``NumpyOps``) in about 60 small array operations,
whose time is dispatch, not arithmetic (casadi's JIT of the same definition is no faster: it is the
number of calls; docs/results.md, The delivery cost compiled). :func:`delivery_cost`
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
#: a padded pedestrian slot of :meth:`CompiledDeliveryPlan._pack` (σ = 1 as ``problem.arrays`` pads)
_NO_PEDESTRIAN = (0.0, 0.0, 1.0, 0.0, 0.0, 0.0)


def _f64(a) -> np.ndarray:
    """A C-contiguous, writable float64 array (numba compiles read-only arrays as another type):
    ``a`` itself when it is one (checked by its flags: ``np.require`` costs ~5 µs a call)."""
    if type(a) is np.ndarray and a.dtype == np.float64:
        flags = a.flags
        if flags.c_contiguous and flags.writeable:
            return a
    return np.require(a, np.float64, ("C", "W"))


def warm() -> None:
    """Load (or compile, the first time on a machine) the kernels, so that no replan pays for it."""
    unicycle_rollout(np.zeros(4), np.zeros((1, 2)), 0.1)
    shift_arrays(np.zeros((2, 4)), np.zeros((1, 2)), 0.1, 0.0, 0.1)
    _tracker_arrays(np.zeros((2, 4)), np.zeros((1, 2)), 0.1, 1.0, 1.0, 1.0, 1.0)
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


def numpy_net(operator):
    """The float32 numpy twin of a DeepSets grid operator (:class:`nomj.fastpath.NumpyDeepSets`): the
    twin itself, built from the torch module, or None for any other operator."""
    from .fastpath import NumpyDeepSets

    if isinstance(operator, NumpyDeepSets):
        return operator
    try:
        return NumpyDeepSets(operator)
    except ValueError:
        return None


# ---- the unicycle's plan, task to states, in one compiled call -------------------------------
@numba.njit(cache=True)
def _dense_rows(H, W, b, relu):
    """``relu(H @ W + b)`` (float32, ``H`` (R, in)) as loops: each row of ``W`` is read once for all
    ``R`` rows of ``H`` (a replan's candidates), the inner loop an axpy the compiler vectorizes."""
    R, n_out = H.shape[0], W.shape[1]
    out = np.empty((R, n_out), np.float32)
    for r in range(R):
        for j in range(n_out):
            out[r, j] = b[j]
    for i in range(W.shape[0]):
        for r in range(R):
            x = H[r, i]
            if x != 0.0:
                for j in range(n_out):
                    out[r, j] += x * W[i, j]
    if relu:
        for r in range(R):
            for j in range(n_out):
                if out[r, j] < 0.0:
                    out[r, j] = 0.0
    return out


@numba.njit(cache=True)
def _unicycle_plan(task, enc_w, enc_b, head_w, head_b, out_scale, n_steps, dt):
    """DeepSets on the unicycle's features (tokens ``[c_x, c_y, h, σ²]``, global ``[x0, target]``, in
    float32 as ``numpy_features`` casts them), the controls ``out_scale · out`` and their Euler states;
    ``task``: ``[x0 (4), target (4), (c_x, c_y, σ, h) per pedestrian]`` in one array."""
    x0, target = task[:4].copy(), task[4:8]
    bumps = task[8:].reshape(-1, 4)
    m = bumps.shape[0]
    h = np.empty((max(m, 1), 4), np.float32)
    for k in range(m):
        h[k, 0], h[k, 1], h[k, 2] = np.float32(bumps[k, 0]), np.float32(bumps[k, 1]), np.float32(bumps[k, 3])
        s = np.float32(bumps[k, 2])
        h[k, 3] = s * s
    for layer in range(len(enc_w)):  # every pedestrian's token at once: each weight read once
        h = _dense_rows(h, enc_w[layer], enc_b[layer], True)
    width = h.shape[1]
    g = np.zeros((1, 8 + width), np.float32)
    for k in range(4):
        g[0, k], g[0, 4 + k] = np.float32(x0[k]), np.float32(target[k])
    if m > 0:
        for k in range(m):  # in order, as the mean over the tokens sums them
            for j in range(width):
                g[0, 8 + j] += h[k, j]
        for j in range(width):
            g[0, 8 + j] /= np.float32(m)
    last = len(head_w) - 1
    for layer in range(len(head_w)):
        g = _dense_rows(g, head_w[layer], head_b[layer], layer < last)
    u = np.empty((n_steps, 2))
    scale = np.float32(out_scale)
    for k in range(n_steps):
        u[k, 0], u[k, 1] = np.float64(scale * g[0, 2 * k]), np.float64(scale * g[0, 2 * k + 1])
    return u, _unicycle_rollout(x0, u, dt)


class CompiledUnicyclePlan:
    """The unicycle operator's plan from a task — features, the DeepSets network (float32, the same
    weights) and the Euler states — in one compiled call: a second implementation of
    ``numpy_features`` + :class:`nomj.fastpath.NumpyDeepSets` + :func:`unicycle_rollout` (tested equal
    to float32 rounding). At batch 1 the network is a few matrix-vector products; onnxruntime and
    numpy pay more around them (set-up per call, the task's arrays and features in Python) than for
    them (about 3x; docs/results.md, The unicycle's plan in one compiled call).

    :meth:`supports` takes what this twin reproduces: :class:`~nomj.problems.unicycle.UnicycleProblem`
    with its own features and arrays, a fixed-horizon DeepSets grid operator with an encoder, no
    control bound, no time scaling."""

    def __init__(self, problem, operator):
        if not self.supports(problem, operator):
            raise ValueError("operator: the compiled unicycle plan takes a unicycle DeepSets grid operator")
        net = numpy_net(operator)
        self.enc_w, self.enc_b = tuple(w for w, _ in net.g2), tuple(b for _, b in net.g2)
        self.head_w, self.head_b = tuple(w for w, _ in net.g1), tuple(b for _, b in net.g1)
        self.out_scale, self.n_steps = float(net.out_scale), int(net.n_steps)
        self.horizon = float(problem.config.horizon)
        # compile (or load the cached kernels) now, so that no plan pays for it
        _unicycle_plan(np.zeros(12), self.enc_w, self.enc_b, self.head_w, self.head_b, 1.0, 1, 0.1)

    @staticmethod
    def supports(problem, operator) -> bool:
        """``operator``: the torch module or its numpy twin (:class:`nomj.fastpath.NumpyDeepSets`)."""
        from .problems.unicycle import UnicycleProblem

        cls = type(problem)
        if not (
            isinstance(problem, UnicycleProblem)
            and all(getattr(cls, m) is getattr(UnicycleProblem, m) for m in ("features", "arrays"))
        ):
            return False
        net = numpy_net(operator)
        return (
            net is not None
            and net.g2 is not None
            and not (net.free_time or net.u_bound or net.time_scaled)
            and net.nu == 2
        )

    def __call__(self, task) -> tuple[np.ndarray, np.ndarray]:
        """``(u (N, 2), states (N + 1, 4))``, float64, of the one ``task``."""
        flat = [*task.x0, *task.target]
        for b in task.bumps:
            flat += (*b.center, b.sigma, b.height)
        return _unicycle_plan(
            np.array(flat, dtype=np.float64),
            self.enc_w,
            self.enc_b,
            self.head_w,
            self.head_b,
            self.out_scale,
            self.n_steps,
            self.horizon / self.n_steps,
        )


# ---- the delivery operator's plans for one or more views, in one compiled call ------------------
@numba.njit(cache=True)
def _delivery_plans(
    x0s, targets, walls, wall_n, bc, bs, bv, bump_n, velocity_tokens, enc_w, enc_b, head_w, head_b, flags, n_steps
):
    """The DeepSets operator's ``(u (B, N, 2) float64, T (B,) float64)`` for ``B`` views: Appendix D's
    tokens (``DeliveryProblem.features``, in float32 as ``numpy_features`` casts the arrays) of each
    view's ``wall_n[b]`` walls ``[x_l, x_r, y_b, y_t]`` and ``bump_n[b]`` pedestrians (centres ``bc``,
    σ ``bs``, velocities ``bv``), the encoder, the mean over each view's tokens, the head, then ``softplus`` T, the
    ``tanh`` bound and the time scaling as :class:`nomj.fastpath.NumpyDeepSets` takes them.
    ``flags``: ``[out_scale, t_min, u_bound, free_time, time_scaled]``."""
    f32 = np.float32
    B = x0s.shape[0]
    geom = 6 if velocity_tokens else 4
    n_tok = 0
    for b in range(B):
        n_tok += wall_n[b] + bump_n[b]
    tok = np.zeros((max(n_tok, 1), geom + 8), np.float32)
    two, four = f32(2.0), f32(4.0)
    row = 0
    for b in range(B):
        for j in range(wall_n[b] + bump_n[b]):
            if j < wall_n[b]:
                xl, xr = f32(walls[b, j, 0]), f32(walls[b, j, 1])
                yb, yt = f32(walls[b, j, 2]), f32(walls[b, j, 3])
                tok[row, 0], tok[row, 1], tok[row, 2], tok[row, 3] = (xl + xr) / two, (yb + yt) / two, xr - xl, yt - yb
            else:
                k = j - wall_n[b]
                s4 = four * f32(bs[b, k])
                tok[row, 0], tok[row, 1], tok[row, 2], tok[row, 3] = f32(bc[b, k, 0]), f32(bc[b, k, 1]), s4, s4
                if velocity_tokens:
                    tok[row, 4], tok[row, 5] = f32(bv[b, k, 0]), f32(bv[b, k, 1])
            for k in range(4):
                tok[row, geom + k] = f32(x0s[b, k])
                tok[row, geom + 4 + k] = f32(targets[b, k])
            row += 1
    h = tok
    for layer in range(len(enc_w)):
        h = _dense_rows(h, enc_w[layer], enc_b[layer], True)
    width = h.shape[1]
    g = np.zeros((B, 8 + width), np.float32)
    row = 0
    for b in range(B):
        for k in range(4):
            g[b, k], g[b, 4 + k] = f32(x0s[b, k]), f32(targets[b, k])
        n = wall_n[b] + bump_n[b]
        for r in range(n):  # in token order, as numpy sums the masked tokens
            for j in range(width):
                g[b, 8 + j] += h[row + r, j]
        den = max(f32(n), f32(1.0))
        for j in range(width):
            g[b, 8 + j] /= den
        row += n
    last = len(head_w) - 1
    for layer in range(len(head_w)):
        g = _dense_rows(g, head_w[layer], head_b[layer], layer < last)
    out_scale, t_min, u_bound = f32(flags[0]), f32(flags[1]), f32(flags[2])
    free_time, time_scaled = flags[3] != 0.0, flags[4] != 0.0
    u = np.empty((B, n_steps, 2))
    T = np.zeros(B)
    for b in range(B):
        Tb = f32(1.0)
        if free_time:
            z = g[b, 2 * n_steps] + f32(1.0)
            Tb = f32(max(z, f32(0.0)) + np.log1p(np.exp(-abs(z)))) + t_min  # softplus
            T[b] = Tb
        for k in range(n_steps):
            a0, a1 = out_scale * g[b, 2 * k], out_scale * g[b, 2 * k + 1]
            if u_bound != 0.0:
                a0, a1 = u_bound * np.tanh(a0 / u_bound), u_bound * np.tanh(a1 / u_bound)
            if time_scaled:
                a0, a1 = a0 / Tb, a1 / (Tb * Tb)
            u[b, k, 0], u[b, k, 1] = np.float64(a0), np.float64(a1)
    return u, T


@numba.njit(cache=True)
def _delivery_replan(
    x0s,
    targets,
    walls,
    wall_n,
    bumps,
    bump_n,
    velocity_tokens,
    enc_w,
    enc_b,
    head_w,
    head_b,
    flags,
    n_steps,
    others_u,
    others_T,
    horizon,
    moving,
    tau,
    density,
    p,
    score,
):
    """The operator's plans for the ``B`` views (:func:`_delivery_plans`; ``bumps`` ``(B, M, 6)``:
    ``[c_x, c_y, σ, h, v_x, v_y]``), then J and the states of those plans and of ``others_u``
    (horizons ``others_T``) under the first view (:func:`_kernel`, on that view's own walls and
    pedestrians): ``(u_all (B + K, N, 2), T_all, J, states)``; ``horizon`` is every plan's T for a
    fixed-time operator (``flags[3] == 0``). Without ``score``, J is NaN (the states alone)."""
    bc, bs = bumps[:, :, 0:2].copy(), bumps[:, :, 2].copy()
    bv = bumps[:, :, 4:6].copy()
    u, T = _delivery_plans(
        x0s, targets, walls, wall_n, bc, bs, bv, bump_n, velocity_tokens, enc_w, enc_b, head_w, head_b, flags, n_steps
    )
    B, K = u.shape[0], others_u.shape[0]
    u_all = np.empty((B + K, n_steps, 2))
    u_all[:B] = u
    u_all[B:] = others_u
    T_all = np.empty(B + K)
    if flags[3] != 0.0:
        T_all[:B] = T
        T_all[B:] = others_T
    else:
        T_all[:] = horizon
    x0 = np.empty((B + K, 4))
    for r in range(B + K):
        x0[r] = x0s[0]
    if not score:
        xs = np.empty((B + K, n_steps + 1, 4))
        for r in range(B + K):
            xs[r] = _unicycle_rollout(x0s[0], u_all[r], T_all[r] / n_steps)
        return u_all, T_all, np.full(B + K, np.nan), xs
    nw, nb = wall_n[0], bump_n[0]
    J, xs = _kernel(
        x0,
        u_all,
        T_all / n_steps,
        T_all,
        targets[0],
        walls[0, :nw],
        np.ones(nw),
        bc[0, :nb],
        bv[0, :nb],
        bs[0, :nb],
        bumps[0, :nb, 3].copy(),
        moving,
        tau,
        density,
        p,
    )
    return u_all, T_all, J, xs


class CompiledDeliveryPlan:
    """The delivery operator's plans for a view and its variants — tokens, the DeepSets network
    (float32, the same weights), the controls — and J and the states of those plans and of others
    (the previous plan's tail) under the first view, in one compiled call: the replan of
    :class:`~nomj.controllers.mpc.NOMPC` from its views to scored plans. A second implementation of
    ``numpy_features`` + :class:`nomj.fastpath.NumpyDeepSets` + :func:`delivery_cost` (tested: the
    plans equal to float32 rounding, J to :func:`delivery_cost`'s last bit for the same controls).

    At batch 1 the network is a few matrix-vector products of 0.9 MB of weights; onnxruntime and
    numpy spend more around them (a session's per-call set-up; the task's arrays padded, the
    features built and J's inputs assembled in ~80 small array operations) than in them
    (``nomj bench latency`` prints both paths).

    :meth:`supports`: a problem :func:`supports` (the class's own cost) with the class's own
    features, arrays and task check, and a DeepSets grid operator with an encoder and two controls."""

    def __init__(self, problem, operator):
        if not self.supports(problem, operator):
            raise ValueError("operator: the compiled delivery plan takes a delivery DeepSets grid operator")
        net = numpy_net(operator)
        self.problem = problem
        self.enc_w, self.enc_b = tuple(w for w, _ in net.g2), tuple(b for _, b in net.g2)
        self.head_w, self.head_b = tuple(w for w, _ in net.g1), tuple(b for _, b in net.g1)
        self.flags = np.array(
            [net.out_scale, net.t_min, net.u_bound, float(net.free_time), float(net.time_scaled)], np.float64
        )
        self.n_steps, self.free_time = int(net.n_steps), bool(net.free_time)
        self.velocity_tokens = bool(problem.config.moving_pedestrians)
        c = problem.config
        self.params = np.array([c.w1, c.w2, c.w3, c.w4, c.sharpness, c.norm_eps])
        self.tau, self.density = float(c.prediction_horizon), c.bump_normalization == "density"
        self.horizon = float(c.horizon) if not self.free_time else 0.0
        self.max_bumps = int(c.max_bumps)
        self._walls: tuple = ((), np.zeros((1, 0, 4)))  # the last walls tuple seen and its array
        # compile (or load the cached kernels) now, so that no replan pays for it
        warm()
        task = problem.sample_tasks(1, seed=0)[0]
        self.replan([task], [])
        self.plan(task)

    @staticmethod
    def supports(problem, operator) -> bool:
        """``operator``: the torch module or its numpy twin (:class:`nomj.fastpath.NumpyDeepSets`)."""
        from .problems.delivery import DeliveryProblem

        cls = type(problem)
        if not (
            supports(problem)
            and all(getattr(cls, m) is getattr(DeliveryProblem, m) for m in ("features", "arrays", "check_task"))
        ):
            return False
        net = numpy_net(operator)
        return (
            net is not None
            and net.g2 is not None
            and net.nu == 2
            and net.g2[0][0].shape[0] == (14 if problem.config.moving_pedestrians else 12)
            and net.g1[0][0].shape[0] == 8 + net.g2[0][0].shape[1]
        )

    def _wall_array(self, walls: tuple) -> np.ndarray:
        """``(1, W, 4)`` of a walls tuple; the last one is kept (a replan's views share the episode's
        grown walls, one tuple object: ``nomj.sim.scene._grown_walls`` is cached)."""
        if walls is not self._walls[0]:
            self._walls = (walls, np.array([w.as_tuple() for w in walls], np.float64).reshape(1, -1, 4))
        return self._walls[1]

    def _pack(self, tasks):
        """``((x0s (B, 4), targets (B, 4), walls (B, W, 4), wall_n (B,), bumps (B, M, 6), bump_n (B,)),
        slots, walking)`` of the tasks (checked as the problem's), padded; a pedestrian's row
        ``[c_x, c_y, σ, h, v_x, v_y]``; ``slots``: the obstacle slots of the padded batch
        ``problem.arrays`` would have made (walls plus pedestrian slots, at least ``max_bumps``), what
        the work meter counts; ``walking``: whether a pedestrian of the first task has a velocity."""
        check = self.problem.check_task
        first = check(tasks[0]).walls
        if all(check(t).walls is first for t in tasks):  # a view and its variants: one walls tuple
            walls = self._wall_array(first)
            wall_n = [walls.shape[1]] * len(tasks)
            if len(tasks) > 1:
                walls = np.repeat(walls, len(tasks), 0)
        else:
            arrays = [self._wall_array(t.walls)[0] for t in tasks]
            wall_n = [len(a) for a in arrays]
            walls = np.zeros((len(tasks), max(max(wall_n), 1), 4))
            for i, a in enumerate(arrays):
                walls[i, : len(a)] = a
        bump_n = [len(t.bumps) for t in tasks]
        M = max(max(bump_n), 1)
        rows = []
        for t in tasks:
            rows += [
                (*b.center, b.sigma, b.height, *(b.velocity if b.velocity is not None else (0.0, 0.0))) for b in t.bumps
            ]
            rows += [_NO_PEDESTRIAN] * (M - len(t.bumps))
        x0s = np.array([t.x0 for t in tasks], np.float64)
        targets = np.array([t.target for t in tasks], np.float64)
        bumps = np.array(rows, np.float64).reshape(len(tasks), M, 6)
        packed = (x0s, targets, walls, np.array(wall_n, np.int64), bumps, np.array(bump_n, np.int64))
        # the obstacle slots of the padded batch problem.arrays would have made (walls, then pedestrian
        # slots, at least max_bumps): what the work meter counts; whether the first view has walkers
        slots = max(wall_n) + max(max(bump_n), self.max_bumps)
        return packed, slots, any(r[4] or r[5] for r in rows[:M])

    def plan(self, task):
        """``(u (N, 2), T or None, states (N + 1, 4), slots)``: the operator's plan for ``task`` alone
        and its Euler states (no J)."""
        u_all, T_all, _, xs, slots = self.replan([task], [], score=False)
        return u_all[0], (float(T_all[0]) if T_all is not None else None), xs[0], slots

    def replan(self, tasks, others, score: bool = True):
        """``(u_all (B + K, N, 2), T_all (B + K,) or None, J (B + K,), states (B + K, N + 1, 4), slots)``:
        the operator's plans for ``tasks`` then ``others``' (plans on the same grid), J under
        ``tasks[0]`` (without ``score``: NaN, the states alone); ``slots``: the obstacle slots of the
        padded batch ``problem.arrays`` would have made (walls plus pedestrian slots, at least
        ``max_bumps``), what the work meter counts."""
        packed, slots, walking = self._pack(tasks)
        n = self.n_steps
        if others:
            others_u = np.array([p.controls for p in others], np.float64).reshape(len(others), n, 2)
            others_T = np.array([p.horizon for p in others], np.float64)
        else:
            others_u, others_T = np.zeros((0, n, 2)), np.zeros(0)
        # a walker's prediction: with none walking, the moving form adds zeros (the same J)
        moving = bool(self.problem.config.moving_pedestrians or walking)
        u_all, T_all, J, xs = _delivery_replan(
            *packed,
            self.velocity_tokens,
            self.enc_w,
            self.enc_b,
            self.head_w,
            self.head_b,
            self.flags,
            n,
            others_u,
            others_T,
            self.horizon,
            moving,
            self.tau,
            self.density,
            self.params,
            score,
        )
        return u_all, (T_all if self.free_time else None), J, xs, slots


@numba.njit(cache=True)
def _shift(states, controls, dt, elapsed, horizon):
    """The shifted plan's states and controls; each state column as ``np.interp(t_new, k·dt,
    states[:, c])`` computes it (numpy's ``arr_interp``: the interval ``xp[j] <= t < xp[j+1]``, the
    value at an exact knot or past the ends, the slope form and its NaN fallbacks), so the same floats."""
    n, m = controls.shape[0], states.shape[1]
    last = states.shape[0] - 1
    xp = np.empty(last + 1)
    for k in range(last + 1):
        xp[k] = k * dt
    new_states = np.empty((n + 1, m))
    new_controls = np.empty((n, controls.shape[1]))
    for k in range(n + 1):
        t = elapsed + k * horizon / n
        if t < xp[0] or t >= xp[last]:  # numpy: the end values (t == xp[-1] is the last knot's value)
            j = 0 if t < xp[0] else last
            for c in range(m):
                new_states[k, c] = states[j, c]
        else:
            j = min(int(t / dt), last - 1)  # the grid is uniform: a guess, then the exact interval
            while j > 0 and xp[j] > t:
                j -= 1
            while j < last - 1 and xp[j + 1] <= t:
                j += 1
            for c in range(m):
                if xp[j] == t:
                    new_states[k, c] = states[j, c]
                    continue
                slope = (states[j + 1, c] - states[j, c]) / (xp[j + 1] - xp[j])
                r = slope * (t - xp[j]) + states[j, c]
                if r != r:
                    r = slope * (t - xp[j + 1]) + states[j + 1, c]
                    if r != r and states[j, c] == states[j + 1, c]:
                        r = states[j, c]
                new_states[k, c] = r
        if k < n:
            i = min(int(t / dt), n - 1)
            for c in range(controls.shape[1]):
                new_controls[k, c] = controls[i, c]
    return new_states, new_controls


def shift_arrays(states, controls, dt: float, elapsed: float, horizon: float):
    """The states and controls of :func:`nomj.controllers.mpc.shift_plan`: the plan's states
    (on the grid ``k·dt``) interpolated at ``elapsed + k·horizon/N`` and the controls held there, in
    one compiled loop — numpy's ``interp`` step for step (tested equal to the last bit; the numpy
    form is four ``interp`` calls and a gather, ~30-80 µs a replan)."""
    return _shift(_f64(states), _f64(controls), float(dt), float(elapsed), float(horizon))


@numba.njit(cache=True)
def _tracker_arrays(states, controls, dt, length, speed, time, time2):
    n, m = states.shape[0], states.shape[1]
    states_si = np.empty((n, m))
    for k in range(n):
        states_si[k, 0], states_si[k, 1] = states[k, 0] * length, states[k, 1] * length
        states_si[k, 2], states_si[k, 3] = states[k, 2] * 1.0, states[k, 3] * speed
    controls_si = np.empty((controls.shape[0], 2))
    for k in range(controls.shape[0]):
        controls_si[k, 0], controls_si[k, 1] = controls[k, 0] * 1.0 / time, controls[k, 1] * length / time2
    times_si = np.empty(n)
    for k in range(n):
        times_si[k] = k * dt * time
    smooth = True
    for k in range(n - 1):
        if not abs(states_si[k + 1, 2] - states_si[k, 2]) < math.pi:
            smooth = False
    return states_si, controls_si, times_si, smooth


def tracker_arrays(plan, units):
    """A unicycle plan's states, controls and times in SI (:class:`nomj.units.Units`' conversions:
    the same products and quotients) and whether its headings are continuous (no step of π or more):
    :class:`nomj.sim.tracking.PlanTracker`'s set-up in one compiled loop (tested equal to the numpy
    conversions; ~12 small array operations a replan)."""
    return _tracker_arrays(
        _f64(plan.states), _f64(plan.controls), float(plan.dt), units.length, units.speed, units.time, units.time**2
    )
