"""Control problems: dynamics + cost functional + task sampler, torch and casadi from one definition.

Each problem turns a list of tasks into a padded *environment batch* (``dict`` of arrays, layout
below), evaluates the paper's discretized cost functional on torch tensors (batched,
differentiable: training and evaluation) and builds the same expression on casadi symbols (the NLP
baselines). The discretization is forward Euler with ``N = n_steps`` intervals and left-point
quadrature: ``x_{k+1} = x_k + Δt f(x_k, u_k)``, ``J ≈ Σ_k Δt L(t_k, x_k, u_k) + M(x_N)``, ``t_k = kΔt``.

Environment batch layout (``B`` tasks, ``Nb`` bumps, ``Nw`` walls, padded):

=================  ===============  ===========================================================
key                shape            meaning
=================  ===============  ===========================================================
``x0``             (B, nx)          initial state
``target``         (B, nx)          target state (zeros for the bump problems)
``bump_c``         (B, Nb, D)       bump centres at t = 0
``bump_v``         (B, Nb, D)       bump velocities (moving families only)
``bump_sigma``     (B, Nb)          standard deviations (1 for padding)
``bump_h``         (B, Nb)          heights (0 for padding)
``bump_mask``      (B, Nb)          1 real bump, 0 padding
``wall``           (B, Nw, 4)       ``[x_left, x_right, y_bottom, y_top]``
``wall_w``         (B, Nw)          1 real wall, 0 padding
``lqr``            (B, 5)           ``[x0, xi, q, r, lam]`` (LQR only)
=================  ===============  ===========================================================
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import fields
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from .barriers import gaussian_bumps, rectangle_walls

if TYPE_CHECKING:  # torch is imported where a tensor is made (nomj.problems.ops.is_tensor)
    import torch
from .dynamics import Dynamics
from .ops import CasadiOps, NumpyOps, is_tensor, ops_for
from .tasks import Task


def config_help(config) -> dict[str, str]:
    """Per-field help texts of a config dataclass (the field docs used by the CLI)."""
    return {f.name: f.metadata.get("help", "") for f in fields(config)}


# --------------------------------------------------------------------------------------------
# Base class
# --------------------------------------------------------------------------------------------
class Problem:
    """An optimal control problem family: dynamics, cost functional, task sampler.

    Subclasses define ``integrand`` (running cost), ``terminal`` (terminal cost, including the
    ``w4·T`` term of free-time problems), ``sample`` and ``arrays``.
    """

    dynamics: Dynamics
    task_type: type[Task]
    free_time: bool = False

    def __init__(self, family_id: str, config):
        self.family_id = family_id
        self.config = config
        self.validate_config()

    # ---- description -----------------------------------------------------------------------
    @property
    def nx(self) -> int:
        return self.dynamics.nx

    @property
    def nu(self) -> int:
        return self.dynamics.nu

    @property
    def n_steps(self) -> int:
        return self.config.n_steps

    @property
    def intrinsic_dim(self) -> int:
        """k: free scalars of the environment B (the paper's intrinsic dimension, e.g. (D+2)·N_b)."""
        raise NotImplementedError

    @property
    def initial_dim(self) -> int:
        """d: free scalars of the sampled initial/target state (0 when fixed)."""
        raise NotImplementedError

    # ---- what the operators and the NLP need of a family --------------------------------------
    #: whether the operator sees per-obstacle tokens (False: the global vector alone, LQR)
    has_tokens = True

    def features(self, env: dict):
        """``(tokens (B, M, F), mask (B, M), global (B, G))`` the operators consume."""
        raise NotImplementedError

    def operator_recipe(self, architecture: str | None = None) -> tuple[str, dict]:
        """The default operator of the family: its class name in :data:`nomj.operators.OPERATORS`
        and its size (the paper's Table ``hyper``: g1 and g2 with 2 layers of 200 for the bumps)."""
        if architecture is not None:
            raise ValueError(f"architecture: {self.family_id} has one operator architecture, got {architecture!r}")
        return "DeepSetsOperator", dict(enc_width=200, enc_layers=2, head_width=200, head_layers=2, time_mode="grid")

    def closed_form_controls(self, task) -> np.ndarray | None:
        """The exact optimal controls ``(N, nu)`` where the family has a closed form, else None."""
        return None

    #: environment keys only the operators read: no NLP parameter is made for them
    operator_keys: tuple[str, ...] = ()

    #: the NLP carries a slack for a non-smooth terminal term (LQR's ``λ|x_N − ξ|``)
    terminal_slack = False

    def slack_guess(self, task, states) -> float:
        """Initial value of that slack for the Euler states of an initial guess."""
        return 0.0

    def validate_config(self):
        """The config validates itself (``config.validate()``, also run at its construction)."""
        self.config.validate()

    def __repr__(self):
        return f"{type(self).__name__}({self.family_id!r}, {self.config})"

    # ---- sampling --------------------------------------------------------------------------
    def sample(self, rng: np.random.Generator) -> Task:
        raise NotImplementedError

    def sample_tasks(self, n: int, seed: int) -> list[Task]:
        """``n`` tasks from ``numpy.random.default_rng(seed)``: same seed, same tasks."""
        rng = np.random.default_rng(seed)
        return [self.sample(rng) for _ in range(n)]

    def check_task(self, task: Task) -> Task:
        if not isinstance(task, self.task_type):
            raise ValueError(f"task: {self.family_id} expects a {self.task_type.__name__}, got {type(task).__name__}")
        return task

    # ---- batching --------------------------------------------------------------------------
    def arrays(
        self, tasks: Sequence[Task], max_bumps: int | None = None, max_walls: int | None = None
    ) -> dict[str, np.ndarray]:
        """Padded float64 environment batch (layout in the module docstring)."""
        raise NotImplementedError

    def tensors(self, tasks: Sequence[Task], dtype=None, device=None, **pad) -> dict:
        """:meth:`arrays` as torch tensors (``dtype`` default float32)."""
        import torch

        dtype = torch.float32 if dtype is None else dtype
        return {k: torch.as_tensor(v, dtype=dtype, device=device) for k, v in self.arrays(tasks, **pad).items()}

    # ---- cost (shared definition) -------------------------------------------------------------
    def integrand(self, t, x, u, env, ops):
        raise NotImplementedError

    def terminal(self, x_final, env, horizon, ops):
        raise NotImplementedError

    def barrier(self, t, x, env, ops):
        """Environment function B(t, x); 0 for problems without obstacles."""
        return 0.0

    # ---- torch -----------------------------------------------------------------------------
    def horizon_of(self, horizon=None):
        if self.free_time:
            if horizon is None:
                raise ValueError(f"{self.family_id}: free-terminal-time problem needs T")
            return horizon
        return self.config.horizon

    def time_grid(self, horizon=None, n_steps: int | None = None, numpy: bool = False):
        """Left points ``t_k = k·T/N`` (k = 0..N-1): ``(N,)``, or ``(B, N)`` for a batch of T;
        a torch tensor, or with ``numpy`` (the fast path) a float64 numpy array."""
        n = n_steps or self.n_steps
        T = self.horizon_of(horizon)
        if numpy:
            k = np.arange(n, dtype=np.float64) / n
            return np.asarray(T, dtype=np.float64).reshape(-1, 1) * k if np.ndim(T) else k * T
        import torch

        k = torch.arange(
            n, dtype=torch.float64 if not is_tensor(T) else T.dtype, device=T.device if is_tensor(T) else None
        )
        if is_tensor(T):
            return T.reshape(-1, 1) * k / n
        return k * (T / n)

    def rollout(self, env: dict, u: torch.Tensor, horizon=None) -> torch.Tensor:
        """Forward-Euler states ``(B, N+1, nx)`` for controls ``u`` ``(B, N, nu)``."""
        T = self.horizon_of(horizon)
        return self.dynamics.rollout(env["x0"], u, T / u.shape[1])

    def cost(self, env: dict, u: torch.Tensor, horizon=None, return_states: bool = False):
        """Discretized cost functional J per task, ``(B,)`` (differentiable).

        Args:
            env: environment batch of tensors (:meth:`tensors`).
            u: controls ``(B, N, nu)``; N may differ from ``config.n_steps`` (convergence studies).
            horizon: terminal time ``(B,)`` for free-time problems; ignored otherwise.
            return_states: also return the Euler states.
        """
        ops = ops_for(u)  # torch (training, evaluation) or numpy (the fast path): one definition
        T = self.horizon_of(horizon)
        n = u.shape[1]
        dt = T / n
        xs = self.dynamics.rollout(env["x0"], u, dt)
        t = self.time_grid(horizon, n, numpy=ops is NumpyOps)
        t = t.astype(u.dtype) if ops is NumpyOps else t.to(u.dtype)
        running = self.integrand(t, xs[:, :-1], u, env, ops)
        dt_col = dt.reshape(-1, 1) if getattr(dt, "ndim", 0) else dt
        J = (running * dt_col).sum(-1) + self.terminal(xs[:, -1], env, T, ops)
        return (J, xs) if return_states else J

    # ---- casadi ----------------------------------------------------------------------------
    def casadi_env(self, arrays: dict[str, np.ndarray], sym=ca.SX) -> dict:
        """Symbols shaped like one task of ``arrays`` (the batch axis dropped), named by key."""
        out = {}
        for key, value in arrays.items():
            if key in self.operator_keys:
                continue
            shape = value.shape[1:]
            rows = shape[0] if len(shape) >= 1 else 1
            cols = shape[1] if len(shape) == 2 else 1
            out[key] = sym.sym(key, rows, cols)
        return out

    def casadi_env_values(self, arrays: dict[str, np.ndarray], index: int) -> dict[str, np.ndarray]:
        """Numeric values for :meth:`casadi_env` symbols from task ``index`` of a batch."""
        out = {}
        for k, v in arrays.items():
            if k in self.operator_keys:
                continue
            rows = v.shape[1] if v.ndim > 1 else 1
            cols = v.shape[2] if v.ndim > 2 else 1
            out[k] = np.asarray(v[index], dtype=float).reshape(rows, cols)
        return out

    def casadi_rollout(self, x0, U, dt):
        """Euler states ``(nx, N+1)`` from ``U`` ``(nu, N)`` (single shooting)."""
        xs = [x0]
        for k in range(U.shape[1]):
            xs.append(self.dynamics.euler_step(xs[-1], U[:, k], dt, CasadiOps))
        return ca.horzcat(*xs)

    def casadi_objective(self, X, U, env: dict, horizon=None):
        """The same discretized J as :meth:`cost` for casadi states ``X`` ``(nx, N+1)`` and ``U``."""
        n = U.shape[1]
        T = self.horizon_of(horizon)
        dt = T / n
        J = 0
        for k in range(n):
            J = J + dt * self.integrand(k * dt, X[:, k], U[:, k], env, CasadiOps)
        return J + self.terminal(X[:, n], env, T, CasadiOps)

    def casadi_cost_function(self, arrays: dict[str, np.ndarray], n_steps: int | None = None):
        """A ``casadi.Function`` ``J(U, T, *env) -> (J, X)`` by single shooting, for checks."""
        n = n_steps or self.n_steps
        env = self.casadi_env(arrays)
        U = ca.SX.sym("U", self.nu, n)
        T = ca.SX.sym("T")
        horizon = T if self.free_time else self.config.horizon
        X = self.casadi_rollout(env["x0"], U, horizon / n)
        J = self.casadi_objective(X, U, env, horizon)
        keys = list(env)
        return ca.Function("J", [U, T, *[env[k] for k in keys]], [J, X], ["U", "T", *keys], ["J", "X"])


# --------------------------------------------------------------------------------------------
# Shared pieces
# --------------------------------------------------------------------------------------------
def _pad_bumps(tasks, dim: int, max_bumps: int | None, moving: bool) -> dict[str, np.ndarray]:
    n = max([len(t.bumps) for t in tasks] + [max_bumps or 0])
    B = len(tasks)
    c = np.zeros((B, n, dim))
    v = np.zeros((B, n, dim))
    s = np.ones((B, n))
    h = np.zeros((B, n))
    m = np.zeros((B, n))
    for i, task in enumerate(tasks):
        for j, b in enumerate(task.bumps):
            c[i, j] = b.center
            if b.velocity is not None:
                v[i, j] = b.velocity
            s[i, j] = b.sigma
            h[i, j] = b.height
            m[i, j] = 1.0
    out = {"bump_c": c, "bump_sigma": s, "bump_h": h, "bump_mask": m}
    if moving:
        out["bump_v"] = v
    return out


def _pad_walls(tasks, max_walls: int | None) -> dict[str, np.ndarray]:
    n = max([len(t.walls) for t in tasks] + [max_walls or 0])
    B = len(tasks)
    w = np.zeros((B, n, 4))
    wt = np.zeros((B, n))
    for i, task in enumerate(tasks):
        for j, wall in enumerate(task.walls):
            w[i, j] = wall.as_tuple()
            wt[i, j] = 1.0
    return {"wall": w, "wall_w": wt}


# The features are written once for torch tensors and numpy arrays (the operators' numpy fast
# path, nomj.fastpath): these three helpers are all they need beyond indexing and arithmetic.
def _torch_cat(parts, axis):
    import torch

    return torch.cat(parts, axis)


def _cat(parts, axis: int):
    return _torch_cat(parts, axis) if is_tensor(parts[0]) else np.concatenate(parts, axis)


def _empty(like, *shape):
    return like.new_zeros(*shape) if is_tensor(like) else np.zeros(shape, like.dtype)


def _expand(x, *shape):
    return x.expand(*shape) if is_tensor(x) else np.broadcast_to(x, shape)


def _bump_tokens(env):
    """``[c_j, h_j, σ_j²]`` per bump, plus ``v_j`` for moving bumps."""
    parts = [env["bump_c"], env["bump_h"][..., None], env["bump_sigma"][..., None] ** 2]
    if "bump_v" in env:
        parts.append(env["bump_v"])
    return _cat(parts, -1)


def _sq_norm(components):
    return sum(c**2 for c in components)


def _env_barrier(t, x, env, ops, dim: int, normalization: str, sharpness: float | None, prediction: float = 0.0):
    """Walls + bumps: the B(t, x) of every obstacle problem."""
    pts = ops.points(x)
    total = 0.0
    if "bump_c" in env:
        centers = [ops.item(env["bump_c"], d) for d in range(dim)]
        vel = [ops.item(env["bump_v"], d) for d in range(dim)] if "bump_v" in env else None
        total = total + gaussian_bumps(
            pts[:dim],
            centers,
            ops.item(env["bump_sigma"]),
            ops.item(env["bump_h"]),
            ops,
            t=ops.time_point(t) if vel is not None else None,
            velocities=vel,
            normalization=normalization,
            prediction_horizon=prediction,
        )
    if "wall" in env:
        bounds = [ops.item(env["wall"], i) for i in range(4)]
        total = total + rectangle_walls(pts, *bounds, ops.item(env["wall_w"]), sharpness, ops)
    return total


def check_common(c) -> None:
    """The checks every family's config shares: field types, ``n_steps``, ``horizon``."""
    _check_types(c)
    if not isinstance(c.n_steps, int) or c.n_steps < 1:
        raise ValueError(f"n_steps: must be a positive integer, got {c.n_steps!r}")
    if hasattr(c, "horizon") and not (math.isfinite(c.horizon) and c.horizon > 0):
        raise ValueError(f"horizon: must be > 0, got {c.horizon!r}")
    import dataclasses

    names = {f.name for f in dataclasses.fields(c)}
    for low in sorted(n for n in names if n.endswith("_low")):  # every sampling range low <= high
        high = low[: -len("_low")] + "_high"
        lo, hi = getattr(c, low), getattr(c, high, None)
        if high in names and isinstance(lo, (int, float)) and isinstance(hi, (int, float)) and lo > hi:
            raise ValueError(f"{low}/{high}: the range is empty ({low} = {lo!r} > {high} = {hi!r})")


def _check_types(config) -> None:
    """Every field has its default's type (bool, int, float, str, a tuple of as many numbers) and
    every number is finite: ``--set max_bumps=true`` or ``--set horizon=abc`` name their field."""
    import dataclasses

    for f in dataclasses.fields(config):
        d, v = f.default, getattr(config, f.name)
        if d is dataclasses.MISSING or d is None:
            continue
        if isinstance(d, bool):
            ok, what = isinstance(v, bool), "true or false"
        elif isinstance(d, int):
            ok, what = isinstance(v, int) and not isinstance(v, bool), "an integer"
        elif isinstance(d, float):
            ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            what = "a finite number"
        elif isinstance(d, str):
            ok, what = isinstance(v, str), "a string"
        elif isinstance(d, tuple) and d and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in d):
            ok = (
                isinstance(v, (tuple, list))
                and len(v) == len(d)
                and all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v)
            )
            what = f"{len(d)} finite numbers"
        else:
            continue
        if not ok:
            raise ValueError(f"{f.name}: must be {what}, got {v!r}")


def _check_fields(config, positive=(), nonneg=(), unit_interval=()):
    for name in positive:
        v = getattr(config, name)
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ValueError(f"{name}: must be > 0, got {v!r}")
    for name in nonneg:
        v = getattr(config, name)
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
            raise ValueError(f"{name}: must be >= 0, got {v!r}")
    for name in unit_interval:
        v = getattr(config, name)
        if not (isinstance(v, (int, float)) and 0 <= v <= 1):
            raise ValueError(f"{name}: must lie in [0, 1], got {v!r}")


class _QuadraticBarrierCost:
    """``J = w_r ∫ ½|u|² dt + w_B ∫ B(t, x) dt + w_T |x(T) − x_target|²``.

    The one definition behind eqs. ``Loss_gauss`` (``w_r = w_B = 1``, ``w_T = w_t``, target 0),
    ``Loss_maze`` and ``car``; subclasses name their weights in :meth:`weights`.
    """

    def weights(self) -> tuple[float, float, float]:
        raise NotImplementedError

    def integrand(self, t, x, u, env, ops):
        w_r, w_B, _ = self.weights()
        return w_r * 0.5 * _sq_norm(ops.split(u)) + w_B * self.barrier(t, x, env, ops)

    def terminal(self, x_final, env, horizon, ops):
        return self.weights()[2] * _sq_norm(ops.split(x_final - env["target"]))
