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

from nomj.config import documented

import math
from dataclasses import dataclass, fields
from typing import Sequence

import casadi as ca
import numpy as np
import torch

from .barriers import BUMP_NORMALIZATIONS, gaussian_bumps, rectangle_walls
from .dynamics import UNICYCLE, Dynamics, single_integrator_dynamics
from .maze import generate_maze
from .ops import CasadiOps, TorchOps
from .tasks import (Bump, BumpsTask, DeliveryTask, LQRTask, MazeTask, Task, UnicycleTask, Wall)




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

    def validate_config(self):
        c = self.config
        _check_types(c)
        if not isinstance(c.n_steps, int) or c.n_steps < 1:
            raise ValueError(f"n_steps: must be a positive integer, got {c.n_steps!r}")
        if hasattr(c, "horizon") and not (math.isfinite(c.horizon) and c.horizon > 0):
            raise ValueError(f"horizon: must be > 0, got {c.horizon!r}")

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
            raise ValueError(f"task: {self.family_id} expects a {self.task_type.__name__}, "
                             f"got {type(task).__name__}")
        return task

    # ---- batching --------------------------------------------------------------------------
    def arrays(self, tasks: Sequence[Task], max_bumps: int | None = None,
               max_walls: int | None = None) -> dict[str, np.ndarray]:
        """Padded float64 environment batch (layout in the module docstring)."""
        raise NotImplementedError

    def tensors(self, tasks: Sequence[Task], dtype=torch.float32, device=None, **pad) -> dict:
        return {k: torch.as_tensor(v, dtype=dtype, device=device)
                for k, v in self.arrays(tasks, **pad).items()}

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

    def time_grid(self, horizon=None, n_steps: int | None = None) -> torch.Tensor:
        """Left points ``t_k = k·T/N`` (k = 0..N-1): ``(N,)``, or ``(B, N)`` for a batch of T."""
        n = n_steps or self.n_steps
        T = self.horizon_of(horizon)
        k = torch.arange(n, dtype=torch.float64 if not isinstance(T, torch.Tensor) else T.dtype,
                         device=T.device if isinstance(T, torch.Tensor) else None)
        if isinstance(T, torch.Tensor):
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
        T = self.horizon_of(horizon)
        n = u.shape[1]
        dt = T / n
        xs = self.dynamics.rollout(env["x0"], u, dt)
        t = self.time_grid(horizon, n).to(u.dtype)
        running = self.integrand(t, xs[:, :-1], u, env, TorchOps)
        dt_col = dt.reshape(-1, 1) if isinstance(dt, torch.Tensor) else dt
        J = (running * dt_col).sum(-1) + self.terminal(xs[:, -1], env, T, TorchOps)
        return (J, xs) if return_states else J

    # ---- casadi ----------------------------------------------------------------------------
    def casadi_env(self, arrays: dict[str, np.ndarray], sym=ca.SX) -> dict:
        """Symbols shaped like one task of ``arrays`` (the batch axis dropped), named by key."""
        out = {}
        for key, value in arrays.items():
            shape = value.shape[1:]
            rows = shape[0] if len(shape) >= 1 else 1
            cols = shape[1] if len(shape) == 2 else 1
            out[key] = sym.sym(key, rows, cols)
        return out

    @staticmethod
    def casadi_env_values(arrays: dict[str, np.ndarray], index: int) -> dict[str, np.ndarray]:
        """Numeric values for :meth:`casadi_env` symbols from task ``index`` of a batch."""
        out = {}
        for k, v in arrays.items():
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
        return ca.Function("J", [U, T, *[env[k] for k in keys]], [J, X],
                           ["U", "T", *keys], ["J", "X"])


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


def _sq_norm(components):
    return sum(c ** 2 for c in components)


def _env_barrier(problem, t, x, env, ops, dim: int, normalization: str, sharpness: float | None):
    """Walls + bumps: the B(t, x) of every obstacle problem."""
    pts = ops.points(x)
    total = 0.0
    if "bump_c" in env:
        centers = [ops.item(env["bump_c"], d) for d in range(dim)]
        vel = [ops.item(env["bump_v"], d) for d in range(dim)] if "bump_v" in env else None
        total = total + gaussian_bumps(pts[:dim], centers, ops.item(env["bump_sigma"]),
                                       ops.item(env["bump_h"]), ops,
                                       t=ops.time_point(t) if vel is not None else None,
                                       velocities=vel, normalization=normalization)
    if "wall" in env:
        bounds = [ops.item(env["wall"], i) for i in range(4)]
        total = total + rectangle_walls(pts, *bounds, ops.item(env["wall_w"]), sharpness, ops)
    return total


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
            ok = (isinstance(v, (tuple, list)) and len(v) == len(d) and
                  all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v))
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


# --------------------------------------------------------------------------------------------
# Gaussian bumps (paper §Gaussian Bump Barrier, eq. Loss_gauss)
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class BumpsConfig:
    """Single integrator among Gaussian bumps, stationary or moving."""

    dim: int = documented(2,
        'state dimension D (2 or 3)')
    n_bumps: int = documented(2,
        'number of Gaussian bumps N_b')
    moving: bool = documented(False,
        'bumps translate with constant velocity (eq. moving_gauss)')
    n_steps: int = documented(30,
        'Euler steps N_t (paper Table hyper: 30)')
    horizon: float = documented(3.0,
        'terminal time T (paper figures: T = 3)')
    w_t: float = documented(1.0,
        'terminal weight w_t on |x(T)|^2 (paper: w_t = 1 in the main runs)')
    center_low: float = documented(0.3,
        'bump centres ~ U([center_low, center_high]^D) (paper: [0.3, 0.6])')
    center_high: float = documented(0.6,
        'upper end of the centre box')
    sigma_low: float = documented(0.05,
        'sigma ~ U[sigma_low, sigma_high] (paper: [0.05, 0.1])')
    sigma_high: float = documented(0.1,
        'upper end of sigma')
    height_low: float = documented(0.1,
        'h ~ U[height_low, height_high] (paper: [0.1, 1])')
    height_high: float = documented(1.0,
        'upper end of h')
    speed: float = documented(0.15,
        'moving bumps: v ~ U([-speed, speed]^D) (paper: 0.15)')
    start: str = documented("l-shape",
        "x0 region: 'l-shape' = ([0.5,1]x[0.9,1]) u ([0.9,1]x[0.5,1]) (paper, 2D), 'box' = [0.9,1]^D")
    bump_normalization: str = documented("density",
        "'density' (paper eq. gauss) or 'peak' (peak-1 bumps)")




class BumpsProblem(_QuadraticBarrierCost, Problem):
    """Single integrator among Gaussian bumps (paper eqs. ``Loss_gauss``, ``gauss``, ``moving_gauss``).

    * state ``x ∈ [0,1]^D`` (D = 2, 3), control ``u = ẋ ∈ R^D``;
    * cost ``J = ∫_0^T (½|u|² + B(t, x)) dt + w_t |x(T)|²`` — the target is the origin;
    * ``B = Σ_j h_j N(x; c_j + v_j t, σ_j² I)`` with the normalized density (``bump_normalization``);
    * sampling: ``c ~ U([0.3, 0.6]^D)``, ``σ ~ U[0.05, 0.1]``, ``h ~ U[0.1, 1]``,
      ``v ~ U([-0.15, 0.15]^D)`` (moving); x0 from the paper's L-shaped region (2D stationary)
      or ``[0.9, 1]^D`` (moving and 3D);
    * defaults: ``N_t = 30``, ``T = 3`` (the paper's figures), ``w_t = 1``.
    """

    task_type = BumpsTask

    def __init__(self, family_id, config: BumpsConfig):
        self.dynamics = single_integrator_dynamics(config.dim)
        super().__init__(family_id, config)

    def validate_config(self):
        super().validate_config()
        c = self.config
        if c.dim not in (2, 3):
            raise ValueError(f"dim: must be 2 or 3, got {c.dim!r}")
        if not isinstance(c.n_bumps, int) or c.n_bumps < 0:
            raise ValueError(f"n_bumps: must be a non-negative integer, got {c.n_bumps!r}")
        _check_fields(c, positive=("sigma_low", "sigma_high"), nonneg=("w_t", "speed", "height_low"))
        if c.start not in ("l-shape", "box") or (c.start == "l-shape" and c.dim != 2):
            raise ValueError(f"start: must be 'box' or (2D only) 'l-shape', got {c.start!r}")
        if c.bump_normalization not in BUMP_NORMALIZATIONS:
            raise ValueError(f"bump_normalization: must be one of {BUMP_NORMALIZATIONS}, "
                             f"got {c.bump_normalization!r}")

    @property
    def intrinsic_dim(self) -> int:
        per_bump = (2 * self.config.dim + 2) if self.config.moving else (self.config.dim + 2)
        return per_bump * self.config.n_bumps

    @property
    def initial_dim(self) -> int:
        return self.config.dim

    def _sample_start(self, rng):
        c = self.config
        if c.start == "box":
            return rng.uniform(0.9, 1.0, c.dim)
        # Uniform on the union of two 0.5×0.1 rectangles that overlap in [0.9,1]²: pick one by
        # area, reject half of the overlap hits so the overlap is not counted twice.
        while True:
            if rng.random() < 0.5:
                p = np.array([rng.uniform(0.5, 1.0), rng.uniform(0.9, 1.0)])
            else:
                p = np.array([rng.uniform(0.9, 1.0), rng.uniform(0.5, 1.0)])
            if not (p[0] >= 0.9 and p[1] >= 0.9) or rng.random() < 0.5:
                return p

    def sample(self, rng) -> BumpsTask:
        c = self.config
        x0 = self._sample_start(rng)
        bumps = []
        for _ in range(c.n_bumps):
            center = rng.uniform(c.center_low, c.center_high, c.dim)
            sigma = rng.uniform(c.sigma_low, c.sigma_high)
            height = rng.uniform(c.height_low, c.height_high)
            vel = tuple(rng.uniform(-c.speed, c.speed, c.dim)) if c.moving else None
            bumps.append(Bump(tuple(center), sigma, height, vel))
        return BumpsTask(tuple(x0), tuple(bumps))

    def arrays(self, tasks, max_bumps=None, max_walls=None):
        tasks = [self.check_task(t) for t in tasks]
        for i, t in enumerate(tasks):
            if t.dim != self.config.dim:
                raise ValueError(f"tasks[{i}].x0: {self.family_id} is {self.config.dim}-D, task is {t.dim}-D")
        out = {"x0": np.array([t.x0 for t in tasks]), "target": np.zeros((len(tasks), self.config.dim))}
        out.update(_pad_bumps(tasks, self.config.dim, max_bumps, self.config.moving))
        return out

    def barrier(self, t, x, env, ops):
        return _env_barrier(self, t, x, env, ops, self.config.dim, self.config.bump_normalization, None)

    def weights(self):
        return 1.0, 1.0, self.config.w_t


# --------------------------------------------------------------------------------------------
# Maze (paper §Maze Navigation, eq. Loss_maze)
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class MazeConfig:
    size: int = documented(5,
        'maze width = height (odd; paper: 5, 7, 9)')
    loop_factor: float = documented(0.4,
        'loop coefficient of Algorithm maze (paper: 0.4)')
    n_steps: int = documented(500,
        'Euler steps N_t (paper Table hyper: 500)')
    horizon: float = documented(1.0,
        'terminal time T (not stated by the paper; nomj: 1)')
    w_r: float = documented(1.0,
        'weight of the kinetic energy (not stated; nomj: 1)')
    w_B: float = documented(100.0,
        "weight of the wall barrier ('large'; not stated; nomj: 100)")
    w_T: float = documented(100.0,
        "weight of |x(T)|^2 ('large'; not stated; nomj: 100)")
    sharpness: float = documented(100.0,
        'sigmoid sharpness lambda of eq. wall (not stated; nomj: 100)')
    start: str = documented("corner",
        "'corner': x0 = (1, 1), target (0, 0) (the paper); 'free': x0 uniform in a free cell (jitter "
        "+-0.25 cell), target the centre of room (0, 0), and the maze closed by boundary walls (a room "
        "the robot cannot leave; nomj maze*-v2, for closed-loop replanning from anywhere)")


#: Boundary walls of the ``start='free'`` mazes: inner faces 0.005 inside the unit square (the maze
#: grid fills it), 0.4 deep outside (as the delivery room, :data:`ROOM_WALLS`).
MAZE_ROOM_WALLS = ((-0.4, 1.4, -0.4, 0.005), (-0.4, 1.4, 0.995, 1.4), (-0.4, 0.005, -0.4, 1.4),
                   (0.995, 1.4, -0.4, 1.4))




class MazeProblem(_QuadraticBarrierCost, Problem):
    """Single integrator through a random maze (paper eq. ``Loss_maze``, Algorithm ``maze``).

    * state ``x ∈ [0,1]²``, control ``u = ẋ``; start ``x0 = (1, 1)``, target ``(0, 0)`` (paper);
    * cost ``J = w_r ∫ ½|u|² dt + w_B ∫ B(x) dt + w_T |x(T)|²``, B the sum of sigmoid walls;
    * tasks: a ``size × size`` maze (Algorithm ``maze``, loop factor 0.4) merged into rectangles;
    * the paper gives no weights, horizon or sharpness for this task: nomj uses ``w_r = 1``,
      ``w_B = w_T = 100``, ``T = 1``, ``λ = 100`` (wall transition width 0.01, a tenth of a 9×9
      cell), and ``N_t = 500`` (Table ``hyper``).
    """

    task_type = MazeTask
    dynamics = single_integrator_dynamics(2)

    def validate_config(self):
        super().validate_config()
        c = self.config
        if not isinstance(c.size, int) or c.size < 3:
            raise ValueError(f"size: must be an integer >= 3, got {c.size!r}")
        _check_fields(c, positive=("sharpness",), nonneg=("w_r", "w_B", "w_T"),
                      unit_interval=("loop_factor",))
        if c.start not in ("corner", "free"):
            raise ValueError(f"start: must be 'corner' or 'free', got {c.start!r}")

    #: the most merged wall rectangles of a maze of each size: the maximum over 20,000 seeded
    #: mazes (seed 2026) plus one; the NLP baseline pads its wall parameters to it (seed 0's maze
    #: has 12 walls at 9x9, held-out mazes up to 16)
    MAX_WALLS = {5: 5, 7: 10, 9: 17}

    @property
    def max_walls(self) -> int:
        """Wall rectangles a task of this family can have (sizes outside :data:`MAX_WALLS`: the
        bound pillars + uncarved connectors of the grid, which every merged rectangle contains)."""
        n = self.config.size
        extra = len(MAZE_ROOM_WALLS) if self.config.start == "free" else 0
        if n in self.MAX_WALLS:
            return self.MAX_WALLS[n] + extra
        rooms, pillars = ((n + 1) // 2) ** 2, ((n - 1) // 2) ** 2
        connectors = 2 * ((n + 1) // 2) * ((n - 1) // 2)
        return pillars + connectors - (rooms - 1) + extra

    @property
    def intrinsic_dim(self) -> int:
        # A maze is discrete: count the room-connecting wall cells that DFS may carve.
        n = self.config.size // 2 + 1
        return 2 * n * (n - 1)

    @property
    def initial_dim(self) -> int:
        return 0

    def sample(self, rng) -> MazeTask:
        c = self.config
        maze = generate_maze(c.size, c.size, rng, loop_factor=c.loop_factor)
        if c.start == "corner":
            return MazeTask((1.0, 1.0), (0.0, 0.0), tuple(maze.walls()), maze.grid_strings())
        grid = maze.grid_strings()  # rows bottom-up, '0' free
        free = [(x, y) for y, row in enumerate(grid) for x, ch in enumerate(row) if ch == "0" and (x, y) != (0, 0)]
        cx, cy = free[int(rng.integers(len(free)))]
        jx, jy = rng.uniform(-0.25, 0.25, 2)
        n = c.size
        x0 = ((cx + 0.5 + jx) / n, (cy + 0.5 + jy) / n)
        walls = tuple(maze.walls()) + tuple(Wall(*w) for w in MAZE_ROOM_WALLS)
        return MazeTask(x0, (0.5 / n, 0.5 / n), walls, grid)

    def arrays(self, tasks, max_bumps=None, max_walls=None):
        tasks = [self.check_task(t) for t in tasks]
        out = {"x0": np.array([t.x0 for t in tasks]), "target": np.array([t.target for t in tasks])}
        out.update(_pad_walls(tasks, max_walls))
        return out

    def barrier(self, t, x, env, ops):
        return _env_barrier(self, t, x, env, ops, 2, "density", self.config.sharpness)

    def weights(self):
        return self.config.w_r, self.config.w_B, self.config.w_T


# --------------------------------------------------------------------------------------------
# Unicycle (paper §Unicycle, eq. car)
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class UnicycleConfig:
    n_bumps: int = documented(2,
        'number of Gaussian bumps (not stated by the paper; nomj: 2)')
    n_steps: int = documented(30,
        'Euler steps N_t (paper Table hyper: 30)')
    horizon: float = documented(1.0,
        'terminal time T (not stated by the paper; nomj: 1)')
    w_r: float = documented(1.0,
        'weight of the control energy (paper: 1)')
    w_B: float = documented(50.0,
        'weight of the bump barrier (paper: 50)')
    w_t: float = documented(200.0,
        'weight of |x(T) - x_T|^2 (paper: 200)')
    x0: tuple[float, float, float, float] = documented((0.0, 0.0, math.pi / 2, 0.0),
        'initial state (x, y, phi, v) (paper: (0, 0, pi/2, 0))')
    target_low: float = documented(0.9,
        '(x_T, y_T) ~ U([target_low, target_high]^2) (paper: [0.9, 1])')
    target_high: float = documented(1.0,
        'upper end of the target box')
    center_low: float = documented(0.3,
        'bump centres ~ U([center_low, center_high]^2) (not stated; nomj: [0.3, 0.6])')
    center_high: float = documented(0.6,
        'upper end of the centre box')
    sigma_low: float = documented(0.05,
        'sigma ~ U[sigma_low, sigma_high] (as the bump families: [0.05, 0.1])')
    sigma_high: float = documented(0.1,
        'upper end of sigma')
    height_low: float = documented(0.1,
        'h ~ U[height_low, height_high] (as the bump families: [0.1, 1])')
    height_high: float = documented(1.0,
        'upper end of h')
    bump_normalization: str = documented("density",
        "'density' (paper eq. gauss) or 'peak'")




class UnicycleProblem(_QuadraticBarrierCost, Problem):
    """Unicycle steering to a sampled pose among Gaussian bumps (paper eq. ``car``, eq. ``uni_dyn``).

    * state ``(x, y, φ, v)``, control ``(u, a) = (φ̇, v̇)``;
    * cost ``J = w_r ∫ ½|u|² dt + w_B ∫ B(x) dt + w_t |x(T) - x_T|²`` over all four state
      components, ``w_r = 1``, ``w_B = 50``, ``w_t = 200`` (paper);
    * ``x0 = (0, 0, π/2, 0)``; ``(x_T, y_T) ~ U([0.9, 1]²)``, ``φ_T ~ U[-π, π]``, ``v_T = 0`` (paper);
    * the paper states neither the horizon nor the bump distribution of this task: nomj uses
      ``T = 1`` and two bumps drawn as in the 2D bump family (``c ~ U([0.3, 0.6]²)``,
      ``σ ~ U[0.05, 0.1]``, ``h ~ U[0.1, 1]``), which sit across the straight path to the target.
    """

    task_type = UnicycleTask
    dynamics = UNICYCLE

    def validate_config(self):
        super().validate_config()
        c = self.config
        if not isinstance(c.n_bumps, int) or c.n_bumps < 0:
            raise ValueError(f"n_bumps: must be a non-negative integer, got {c.n_bumps!r}")
        if len(c.x0) != 4 or not all(math.isfinite(v) for v in c.x0):
            raise ValueError(f"x0: expected 4 finite numbers, got {c.x0!r}")
        _check_fields(c, positive=("sigma_low", "sigma_high"), nonneg=("w_r", "w_B", "w_t"))
        if c.bump_normalization not in BUMP_NORMALIZATIONS:
            raise ValueError(f"bump_normalization: must be one of {BUMP_NORMALIZATIONS}")

    @property
    def intrinsic_dim(self) -> int:
        return 4 * self.config.n_bumps

    @property
    def initial_dim(self) -> int:
        return 3  # target (x_T, y_T, φ_T)

    def sample(self, rng) -> UnicycleTask:
        c = self.config
        xy = rng.uniform(c.target_low, c.target_high, 2)
        phi = rng.uniform(-math.pi, math.pi)
        bumps = tuple(Bump(tuple(rng.uniform(c.center_low, c.center_high, 2)),
                           rng.uniform(c.sigma_low, c.sigma_high),
                           rng.uniform(c.height_low, c.height_high)) for _ in range(c.n_bumps))
        return UnicycleTask(tuple(c.x0), (xy[0], xy[1], phi, 0.0), bumps)

    def arrays(self, tasks, max_bumps=None, max_walls=None):
        tasks = [self.check_task(t) for t in tasks]
        out = {"x0": np.array([t.x0 for t in tasks]), "target": np.array([t.target for t in tasks])}
        out.update(_pad_bumps(tasks, 2, max_bumps, moving=False))
        return out

    def barrier(self, t, x, env, ops):
        return _env_barrier(self, t, x, env, ops, 2, self.config.bump_normalization, None)

    def weights(self):
        return self.config.w_r, self.config.w_B, self.config.w_t


# --------------------------------------------------------------------------------------------
# Free-terminal-time delivery (paper §MPC, eq. free_time_loss, Appendix D)
# --------------------------------------------------------------------------------------------
#: Appendix D's three fixed walls, read as [x_left, x_right, y_bottom, y_top].
DELIVERY_WALLS = ((0.1, 0.25, 0.4, 0.43), (0.5, 0.7, 0.67, 0.7), (0.6, 0.63, 0.2, 0.3))
#: Thickness of the room's boundary walls inside the unit square, paper units (0.2 m).
ROOM_WALL_THICKNESS = 0.02
#: How far the boundary walls reach outside the unit square (4 m): the room is cut out of a solid.
ROOM_WALL_OUTSIDE = 0.4
#: The room (issue 9): four boundary walls whose inner faces lie ``ROOM_WALL_THICKNESS`` inside the
#: unit square, so that the paper's domain is a room a robot cannot leave (free interior
#: ``[0.02, 0.98]²``). They reach ``ROOM_WALL_OUTSIDE`` beyond it: the sigmoid barrier is flat and
#: vanishes behind a wall, and behind thin (0.02 and 0.12) walls IPOPT found plans that left the
#: room through them, to fix the terminal heading outside or driven out by a pedestrian's bump
#: (measured on ``delivery-robot-v3``); no plan crosses 0.5 of wall.
_lo, _hi = -ROOM_WALL_OUTSIDE, 1.0 + ROOM_WALL_OUTSIDE
ROOM_WALLS = ((_lo, _hi, _lo, ROOM_WALL_THICKNESS), (_lo, _hi, 1.0 - ROOM_WALL_THICKNESS, _hi),
              (_lo, ROOM_WALL_THICKNESS, _lo, _hi), (1.0 - ROOM_WALL_THICKNESS, _hi, _lo, _hi))


@dataclass(frozen=True)
class DeliveryConfig:
    n_steps: int = documented(80,
        'Euler steps N_t (paper App. D: 80)')
    w1: float = documented(1.0,
        'weight of ∫|u|^2 (paper: 1)')
    w2: float = documented(400.0,
        'weight of ∫B (paper: 400)')
    w3: float = documented(200.0,
        'weight of ||x(T) - x_T|| (paper: 200)')
    w4: float = documented(2.0,
        'weight of T (paper: 2)')
    walls: tuple = documented(DELIVERY_WALLS,
        'known walls [x_left, x_right, y_bottom, y_top] (paper App. D: three walls)')
    max_bumps: int = documented(2,
        'number of pedestrians ~ U{0..max_bumps} (paper: up to 2)')
    sigma: float = documented(0.02,
        'pedestrian bump std (paper: 0.02)')
    center_low: float = documented(0.25,
        'pedestrian centres ~ U([center_low, center_high]^2) (paper: [0.25, 0.8])')
    center_high: float = documented(0.8,
        'upper end of the centre box')
    wall_clearance: float = documented(3.0,
        'a pedestrian overlaps a wall (and is resampled) when its centre is within wall_clearance*sigma of it (the paper does not define overlap; nomj: 3 sigma)')
    sharpness: float = documented(100.0,
        'sigmoid sharpness lambda of the walls (not stated; nomj: 100)')
    bump_normalization: str = documented("density",
        "'density' (paper eq. gauss, peak 1/(2 pi sigma^2) ≈ 398) or 'peak' (peak 1)")
    start_low: tuple[float, float] = documented((0.0, 0.0),
        'start (x, y) ~ U(start_low, start_high) (not stated; nomj: [0, 0.1]^2), v0 = 0')
    start_high: tuple[float, float] = documented((0.1, 0.1),
        'upper corner of the start box')
    goal_low: tuple[float, float] = documented((0.9, 0.9),
        'target (x, y) ~ U(goal_low, goal_high) (not stated; nomj: [0.9, 1]^2), v_T = 0')
    goal_high: tuple[float, float] = documented((1.0, 1.0),
        'upper corner of the target box')
    bump_height: float = documented(1.0, "pedestrian bump height h (paper: 1)")
    near_start: float = documented(0.0, "probability that a pedestrian is placed near the start, "
                                   "||c - x0||_inf <= near_start_radius (outside its 1.5 sigma disc) instead of "
                                   "U([center_low, center_high]^2): the situation MPC replans in, where a "
                                   "pedestrian is visible only when it is near (0 = the paper's placement)")
    near_start_radius: float = documented(0.15, "half-width of the box around the start for near-start pedestrians "
                                          "(the sensing range R)")
    near_start_placement: str = documented("box", "near-start pedestrians: 'box' (uniform in the box around the "
                                           "start) or 'ahead' (on the straight line to the target, U[1.5 sigma, "
                                           "near_start_radius] from the start, offset sideways by U[-path_offset, "
                                           "path_offset]; the full reference path costs ~1 ms a task, too slow for "
                                           "training batches)")
    start_region: str = documented("box",
        "'box': start (x, y) ~ U(start_low, start_high); 'free': uniform over the unit square away "
        "from walls and pedestrians (start_clearance), headings U[-pi, pi] — the states an MPC "
        "controller replans from; 'mixed': each task draws 'box' or 'free' with probability 1/2")
    start_speed_high: float = documented(0.0, "start speed v0 ~ U[0, start_speed_high] (default 0: at rest)")
    start_clearance: float = documented(0.03, "'free' starts keep this distance from walls and pedestrian centres")
    heading_low: float = documented(0.0,
        'start and target headings ~ U[heading_low, heading_high] (nomj: [0, pi/2])')
    heading_high: float = documented(math.pi / 2,
        'upper end of the headings')
    norm_eps: float = documented(1e-3,
        "||e|| is evaluated as sqrt(|e|^2 + eps^2): differentiable at e = 0, and IPOPT converges "
        "(with eps = 1e-6 it stalls at its iteration limit on most tasks); changes J by at most w3*eps = 0.2")
    min_bumps: int = documented(0, "number of pedestrians ~ U{min_bumps..max_bumps} (paper: 0)")
    pedestrian_placement: str = documented("box",
        "'box': centres ~ U([center_low, center_high]^2) (the paper); 'path': on the way — at an arc-length "
        "fraction U[path_fraction_low, path_fraction_high] of the shortest path from start to target among "
        "the walls grown by path_clearance (nomj.problems.paths), offset sideways by U[-path_offset, path_offset]")
    path_clearance: float = documented(0.06, "'path' placement: the reference path keeps this distance from every wall "
                                       "(the robot radius plus a planner's berth, 0.6 m)")
    path_offset: float = documented(0.03, "'path' placement: largest sideways offset of a pedestrian from the reference "
                                    "path (0.3 m: the pedestrian's disc still covers the path)")
    path_fraction_low: float = documented(0.2, "'path' placement: pedestrians stand beyond this fraction of the path")
    path_fraction_high: float = documented(0.85, "'path' placement: ... and before this one")
    hidden_radius: float = documented(0.0, "pedestrians keep ||c - x0||_inf > hidden_radius (with the sensing range "
                                      "R = 0.15 below it, no pedestrian is visible from the start; 0 = no constraint)")
    target_clearance: float = documented(0.0, "pedestrians keep this distance from the target position (0 = none)")
    horizon_max: float = documented(20.0, "upper bound of T in the NLP baselines. The Euler grid (N steps) sees the "
                                    "walls only at its nodes: with T large, one step of length v T/N jumps a wall at no "
                                    "barrier cost, and IPOPT found such plans (T = 13, through a wall; delivery-robot-v3)")
    free_low: float = documented(0.0, "'free' starts: (x, y) ~ U([free_low, free_high]^2) away from obstacles")
    free_high: float = documented(1.0, "upper end of the 'free' start square")




class DeliveryProblem(Problem):
    """Free-terminal-time unicycle delivery (paper eq. ``free_time_loss``, Appendix D).

    * state ``(x, y, φ, v)``, control ``(u, a)``, and the terminal time ``T > 0`` is a decision
      variable (``Δt = T/N``, ``N = 80``);
    * cost ``J = w1 ∫|u|² dt + w2 ∫B dt + w3 ‖x(T) - x_T‖ + w4 T`` with ``w1 = 1``, ``w2 = 400``,
      ``w3 = 200``, ``w4 = 2`` (paper). Note the paper writes ``|u|²`` without the ½ of eq. ``car``
      and a non-squared norm over the full state; nomj keeps both, smoothing the norm as
      ``√(|e|² + ε²)`` with ε = 1e-3: the exact norm has a kink at the target where the optimum
      sits, and IPOPT hit its iteration limit on 5 of 6 sampled tasks with ε = 1e-6 but converged on
      all of them with ε = 1e-3 (the smoothing changes J by at most ``w3·ε = 0.2``);
    * B: the three fixed walls of Appendix D (sigmoid, λ = 100) plus up to two pedestrians,
      ``c ~ U([0.25, 0.8]²)``, ``σ = 0.02``, resampled while within 3σ of a wall;
      ``bump_normalization`` selects the paper's density or a peak-1 bump (see issue 5);
    * start and target are not stated by the paper: nomj draws the start in ``[0, 0.1]²`` and the
      target in ``[0.9, 1]²``, headings ``U[0, π/2]``, zero speeds;
    * the room families (``delivery-v2``, ``delivery-onpath-v1``, ``delivery-robot-v3``) add the
      four boundary walls :data:`ROOM_WALLS` and move start and target inside the room;
      ``pedestrian_placement = 'path'`` stands pedestrians on the walls-only shortest route
      (:meth:`reference_path`), where the robot meets them.
    """

    task_type = DeliveryTask
    dynamics = UNICYCLE
    free_time = True

    def validate_config(self):
        super().validate_config()
        c = self.config
        for i, w in enumerate(c.walls):
            Wall(*w).validated(f"walls[{i}]")
        if not isinstance(c.max_bumps, int) or c.max_bumps < 0:
            raise ValueError(f"max_bumps: must be a non-negative integer, got {c.max_bumps!r}")
        _check_fields(c, positive=("sigma", "sharpness", "norm_eps", "bump_height", "near_start_radius", "horizon_max"),
                      nonneg=("w1", "w2", "w3", "w4", "wall_clearance", "near_start"))
        if c.bump_normalization not in BUMP_NORMALIZATIONS:
            raise ValueError(f"bump_normalization: must be one of {BUMP_NORMALIZATIONS}, "
                             f"got {c.bump_normalization!r}")
        if c.start_region not in ("box", "free", "mixed"):
            raise ValueError(f"start_region: must be 'box', 'free' or 'mixed', got {c.start_region!r}")
        if c.near_start_placement not in ("box", "ahead"):
            raise ValueError(f"near_start_placement: must be 'box' or 'ahead', got {c.near_start_placement!r}")
        if c.pedestrian_placement not in ("box", "path"):
            raise ValueError(f"pedestrian_placement: must be 'box' or 'path', got {c.pedestrian_placement!r}")
        if not isinstance(c.min_bumps, int) or isinstance(c.min_bumps, bool) or not 0 <= c.min_bumps <= c.max_bumps:
            raise ValueError(f"min_bumps: must be an integer in [0, max_bumps = {c.max_bumps}], got {c.min_bumps!r}")
        _check_fields(c, nonneg=("path_clearance", "path_offset", "hidden_radius", "target_clearance"),
                      unit_interval=("path_fraction_low", "path_fraction_high", "free_low", "free_high"))
        if not c.path_fraction_low <= c.path_fraction_high:
            raise ValueError(f"path_fraction_low: must be <= path_fraction_high = {c.path_fraction_high}, "
                             f"got {c.path_fraction_low}")
        if not c.free_low < c.free_high:
            raise ValueError(f"free_low: must be < free_high = {c.free_high}, got {c.free_low}")
        _check_fields(c, unit_interval=("near_start",))
        for lo, hi in (("start_low", "start_high"), ("goal_low", "goal_high")):
            a, b = getattr(c, lo), getattr(c, hi)
            if not all(0 <= x <= 1 for x in (*a, *b)):
                raise ValueError(f"{lo}/{hi}: must lie in the unit square [0, 1]^2, got {a} / {b}")
            if not all(x <= y for x, y in zip(a, b)):
                raise ValueError(f"{lo}: must be <= {hi} = {b} componentwise, got {a}")

    @property
    def intrinsic_dim(self) -> int:
        # 2 per pedestrian centre (σ and h are fixed; the walls are fixed)
        return 2 * self.config.max_bumps

    @property
    def initial_dim(self) -> int:
        return 6  # start (x, y, φ) and target (x, y, φ)

    @property
    def walls(self) -> tuple[Wall, ...]:
        return tuple(Wall(*w) for w in self.config.walls)

    def overlaps_wall(self, center) -> bool:
        limit = self.config.wall_clearance * self.config.sigma
        return any(w.distance(center) < limit for w in self.walls)

    def sample(self, rng) -> DeliveryTask:
        c = self.config
        goal = rng.uniform(c.goal_low, c.goal_high)
        target = (goal[0], goal[1], rng.uniform(c.heading_low, c.heading_high), 0.0)
        if c.pedestrian_placement == "path":
            return self._sample_on_path(rng, target)
        if c.near_start > 0:  # the start first, then pedestrians that may stand near it
            x0 = self._sample_start(rng, ())
            start = np.asarray(x0[:2])
            bumps = []
            heading = (goal - start) / max(float(np.hypot(*(goal - start))), 1e-9)
            for _ in range(int(rng.integers(c.min_bumps, c.max_bumps + 1))):
                near = rng.uniform() < c.near_start
                for attempt in range(10_000):
                    if near and c.near_start_placement == "ahead" and attempt < 200:  # on the way (else: box)
                        d = rng.uniform(1.5 * c.sigma, c.near_start_radius)
                        center = start + d * heading + rng.uniform(-c.path_offset, c.path_offset) * np.array(
                            [-heading[1], heading[0]])
                        ok = bool(np.all((center >= 0) & (center <= 1))) and np.hypot(*(center - goal)) > 1.5 * c.sigma
                    elif near:
                        center = start + rng.uniform(-c.near_start_radius, c.near_start_radius, 2)
                        ok = bool(np.all((center >= 0) & (center <= 1)))
                    else:
                        center = rng.uniform(c.center_low, c.center_high, 2)
                        ok = True
                    if ok and not self.overlaps_wall(center) and np.hypot(*(center - start)) > 1.5 * c.sigma:
                        break
                else:
                    raise RuntimeError("delivery sampler: no pedestrian position clear of the walls and the start")
                bumps.append(Bump(tuple(center), c.sigma, c.bump_height))
            return DeliveryTask(x0, target, self.walls, tuple(bumps))
        bumps = []
        for _ in range(int(rng.integers(c.min_bumps, c.max_bumps + 1))):
            for _attempt in range(10_000):
                center = rng.uniform(c.center_low, c.center_high, 2)
                if not self.overlaps_wall(center):
                    break
            else:
                raise RuntimeError("delivery sampler: no pedestrian position clear of the walls")
            bumps.append(Bump(tuple(center), c.sigma, c.bump_height))
        return DeliveryTask(self._sample_start(rng, bumps), target, self.walls, tuple(bumps))

    def reference_path(self, x0, target) -> np.ndarray:
        """The walls-only route from ``x0`` to ``target`` that ``'path'`` placement puts pedestrians on:
        the shortest path among the walls grown by ``path_clearance`` (:mod:`nomj.problems.paths`)."""
        from .paths import shortest_path
        return shortest_path(x0[:2], target[:2], self.walls, self.config.path_clearance)

    def _sample_on_path(self, rng, target) -> DeliveryTask:
        """Pedestrians on the way (``pedestrian_placement = 'path'``): each on the reference path, hidden
        from the start, clear of the walls, the target and each other. A start whose path offers no
        such place (it runs along walls) is drawn again."""
        from .paths import point_at_fraction
        c = self.config
        goal = np.asarray(target[:2])
        for _task_attempt in range(1000):
            x0 = self._sample_start(rng, ())
            start = np.asarray(x0[:2])
            path = self.reference_path(start, goal)
            bumps: list[Bump] = []
            for _ in range(int(rng.integers(c.min_bumps, c.max_bumps + 1))):
                for _attempt in range(200):
                    point, tangent = point_at_fraction(path, rng.uniform(c.path_fraction_low, c.path_fraction_high))
                    center = point + rng.uniform(-c.path_offset, c.path_offset) * np.array([-tangent[1], tangent[0]])
                    ok = (bool(np.all((center >= 0) & (center <= 1))) and not self.overlaps_wall(center)
                          and np.max(np.abs(center - start)) > c.hidden_radius
                          and np.hypot(*(center - goal)) > c.target_clearance
                          and all(np.hypot(*(center - np.asarray(b.center))) > 4 * c.sigma for b in bumps))
                    if ok:
                        bumps.append(Bump(tuple(float(v) for v in center), c.sigma, c.bump_height))
                        break
                else:
                    break  # this path has no room for the pedestrian: draw another start
            else:
                return DeliveryTask(x0, target, self.walls, tuple(bumps))
        raise RuntimeError("delivery sampler: no start whose path has room for its pedestrians (clear of the walls, "
                           "the start and the target); relax wall_clearance, hidden_radius or target_clearance")

    def _sample_start(self, rng, bumps) -> tuple:
        c = self.config
        region = c.start_region
        if region == "mixed":
            region = "free" if rng.uniform() < 0.5 else "box"
        if region == "free":
            for _attempt in range(10_000):
                start = rng.uniform(c.free_low, c.free_high, 2)
                clear = all(w.distance(start) >= c.start_clearance for w in self.walls) and all(
                    np.hypot(*(start - np.asarray(b.center))) >= c.start_clearance + 2 * c.sigma for b in bumps)
                if clear:
                    break
            heading = rng.uniform(-math.pi, math.pi)
        else:
            start = rng.uniform(c.start_low, c.start_high)
            heading = rng.uniform(c.heading_low, c.heading_high)
        speed = rng.uniform(0.0, c.start_speed_high) if c.start_speed_high > 0 else 0.0
        return (start[0], start[1], heading, speed)

    def arrays(self, tasks, max_bumps=None, max_walls=None):
        tasks = [self.check_task(t) for t in tasks]
        out = {"x0": np.array([t.x0 for t in tasks]), "target": np.array([t.target for t in tasks])}
        out.update(_pad_walls(tasks, max_walls))
        out.update(_pad_bumps(tasks, 2, max_bumps if max_bumps is not None else self.config.max_bumps,
                              moving=any(b.velocity is not None for t in tasks for b in t.bumps)))
        return out

    def barrier(self, t, x, env, ops):
        return _env_barrier(self, t, x, env, ops, 2, self.config.bump_normalization, self.config.sharpness)

    def integrand(self, t, x, u, env, ops):
        c = self.config
        return c.w1 * _sq_norm(ops.split(u)) + c.w2 * self.barrier(t, x, env, ops)

    def terminal(self, x_final, env, horizon, ops):
        c = self.config
        dist = ops.sqrt(_sq_norm(ops.split(x_final - env["target"])) + c.norm_eps ** 2)
        return c.w3 * dist + c.w4 * horizon


# --------------------------------------------------------------------------------------------
# Scalar LQR (paper §Scaling Laws)
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class LQRConfig:
    dof: int = documented(2,
        '2: (xi, x0); 3: (r, xi, x0), q = 1; 4: (q, r, xi, x0) (lambda = 1 in all)')
    n_steps: int = documented(400,
        'Euler steps (not stated by the paper; nomj: 400, where the exact discrete optimum is within '
        '0.3 % (relative L2) of the closed form; at 100 it is 1.2 % away)')
    horizon: float = documented(1.0,
        'terminal time T (not stated by the paper; nomj: 1)')
    xi_low: float = documented(-0.5,
        'xi ~ U[xi_low, xi_high] (paper: [-0.5, 1.5])')
    xi_high: float = documented(1.5,
        'upper end of xi')
    x0_low: float = documented(0.5,
        'x0 ~ U[x0_low, x0_high] (paper: [0.5, 1])')
    x0_high: float = documented(1.0,
        'upper end of x0')
    coef_low: float = documented(0.5,
        'varying q, r ~ U[coef_low, coef_high] (paper: [0.5, 1])')
    coef_high: float = documented(1.0,
        'upper end of q, r')




class LQRProblem(Problem):
    """Scalar LQR with absolute-value terminal cost (paper §Scaling Laws; see :mod:`nomj.problems.lqr`).

    * state ``x ∈ R``, control ``u = ẋ``;
    * cost ``J = ∫_0^T (q x² + r u²) dt + λ |x(T) - ξ|`` — the paper prints ``λ(x(T) - ξ)²`` but its
      closed form (and its remark on the absolute-value term) belong to ``λ|x(T) - ξ|``;
    * DOF 2: ``ξ ~ U[-0.5, 1.5]``, ``x0 ~ U[0.5, 1]``, ``q = r = λ = 1``; DOF 3 also ``r ~ U[0.5, 1]``
      (q = 1); DOF 4 also ``q ~ U[0.5, 1]``;
    * ``T = 1`` and ``N = 400`` are nomj's choices (not stated): Euler's first-order error puts the
      exact discrete optimum 1.2 % (relative L2) from the closed form at N = 100, 0.3 % at N = 400.
    """

    task_type = LQRTask
    dynamics = single_integrator_dynamics(1)

    def validate_config(self):
        super().validate_config()
        if self.config.dof not in (2, 3, 4):
            raise ValueError(f"dof: must be 2, 3 or 4, got {self.config.dof!r}")

    @property
    def intrinsic_dim(self) -> int:
        return self.config.dof - 1  # ξ, then r, then q; the paper's DOF is k + d

    @property
    def initial_dim(self) -> int:
        return 1

    def sample(self, rng) -> LQRTask:
        c = self.config
        xi = rng.uniform(c.xi_low, c.xi_high)
        x0 = rng.uniform(c.x0_low, c.x0_high)
        r = rng.uniform(c.coef_low, c.coef_high) if c.dof >= 3 else 1.0
        q = rng.uniform(c.coef_low, c.coef_high) if c.dof >= 4 else 1.0
        return LQRTask(x0=x0, xi=xi, q=q, r=r, lam=1.0)

    def arrays(self, tasks, max_bumps=None, max_walls=None):
        tasks = [self.check_task(t) for t in tasks]
        return {"x0": np.array([[t.x0] for t in tasks]), "target": np.array([[t.xi] for t in tasks]),
                "lqr": np.array([[t.x0, t.xi, t.q, t.r, t.lam] for t in tasks])}

    def integrand(self, t, x, u, env, ops):
        _, _, q, r, _ = ops.split(env["lqr"])
        if ops is TorchOps:  # per-task coefficients (B,) against (B, N) trajectories
            q, r = q.unsqueeze(-1), r.unsqueeze(-1)
        return q * ops.split(x)[0] ** 2 + r * ops.split(u)[0] ** 2

    def terminal(self, x_final, env, horizon, ops):
        lam = ops.split(env["lqr"])[4]
        return lam * ops.abs(ops.split(x_final - env["target"])[0])
