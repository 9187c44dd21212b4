"""casadi NLP baselines: the same discretization and cost as training, solved by IPOPT or fatrop.

The NLP is built **once** per (problem, padding) and re-solved with parameters: the task (x0,
target, bumps, walls) is the parameter vector ``p`` of ``casadi.nlpsol``, so a new task costs no
symbolic work. It is a multiple-shooting transcription of the forward-Euler grid of the problem:
decision variables ``[x_0, u_0, (T_0), x_1, u_1, (T_1), ..., x_N, (T_N)]`` in stage order, equality
constraints ``x_0 = x0``, ``x_{k+1} = x_k + (T_k/N) f(x_k, u_k)`` and (free time) ``T_{k+1} = T_k``
in the same order. The stage-wise layout is what fatrop's structure detection needs; IPOPT does
not care. The expression graph is expanded to SX (``expand=True``).

The objective is assembled from the problem's own ``integrand`` and ``terminal`` (one definition
of the cost), stage by stage. For the LQR family the terminal ``λ|x(T) - ξ|`` is written as its
epigraph (a slack ``s ≥ ±(x_N - ξ)``), which is exact and smooth for the solver.

Default initial guess: ``u = 0`` and states held at ``x0`` (the paper's "u_guess = 0"), and
``T = 1`` for free-time problems. :meth:`NLPSolver.solve_multistart` adds random control guesses.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence

import casadi as ca
import numpy as np
import torch

from .compute import count
from .plan import Plan
from .problems import T_MIN, Problem, Task
from .problems.ops import CasadiOps

SOLVERS = ("ipopt", "fatrop")
#: Average speeds (paper units) of the route guesses of :meth:`NLPSolver.solve_multistart`, in order.
ROUTE_SPEEDS = (0.3, 0.8, 0.5, 1.2)


class NLPSolver:
    """A parametric NLP for one problem family, built once, solved per task.

    Args:
        problem: the family.
        solver: ``"ipopt"`` or ``"fatrop"``.
        max_bumps, max_walls: padding of the parameter vector; :meth:`solve` hands a task with
            more items to a wider NLP, built once per size.
        horizon_bounds: bounds on T (free-time problems; default ``(T_MIN, horizon_max)`` of the
            family's config, 20 where it has none).
        options: extra solver options (merged over nomj's defaults).
    """

    def __init__(
        self,
        problem: Problem,
        solver: str = "ipopt",
        max_bumps: int | None = None,
        max_walls: int | None = None,
        horizon_bounds=None,
        options: dict | None = None,
    ):
        if solver not in SOLVERS:
            raise ValueError(f"solver: must be one of {SOLVERS}, got {solver!r}")
        if not ca.has_nlpsol(solver):
            raise ValueError(f"solver: casadi has no {solver!r} plugin in this installation")
        self.problem, self.solver_name = problem, solver
        self.horizon_bounds = horizon_bounds or default_horizon_bounds(problem)
        template = problem.sample(np.random.default_rng(0))
        n_b = (
            max_bumps
            if max_bumps is not None
            else getattr(problem.config, "max_bumps", getattr(problem.config, "n_bumps", 0))
        )
        # walls: the family's maximum when it has one (mazes), else the sampled template's count
        self._pad = {
            "max_bumps": n_b,
            "max_walls": max_walls
            if max_walls is not None
            else getattr(problem, "max_walls", len(getattr(template, "walls", ()))),
        }
        self._options, self._larger = options or {}, {}
        self._template = problem.arrays([template], **self._pad)
        self._build(options or {})

    # ---------------------------------------------------------------------------------------
    def _build(self, options):
        p, N = self.problem, self.problem.n_steps
        nx, nu, free = p.nx, p.nu, p.free_time
        env = p.casadi_env(self._template, sym=ca.MX)
        self._keys = list(env)
        P = ca.vertcat(*[ca.vec(env[k]) for k in self._keys])
        lqr = p.terminal_slack

        w, lbw, ubw, g, lbg, ubg, equality = [], [], [], [], [], [], []
        Xs, Us, Ts = [], [], []
        T_lo, T_hi = self.horizon_bounds

        def var(name, n, lo=-np.inf, hi=np.inf):
            v = ca.MX.sym(name, n)
            w.append(v)
            lbw.extend([lo] * n)
            ubw.extend([hi] * n)
            return v

        def constrain(expr, lo=0.0, hi=0.0):
            g.append(expr)
            n = expr.shape[0]
            lbg.extend([lo] * n)
            ubg.extend([hi] * n)
            equality.extend([lo == hi] * n)

        # T is carried as an extra state (T_{k+1} = T_k) so that every stage only couples
        # neighbouring variables, the structure fatrop exploits.
        J = 0
        X = var("x_0", nx)
        constrain(X - env["x0"])
        T = var("T_0", 1, T_lo, T_hi) if free else float(p.config.horizon)
        for k in range(N):
            U = var(f"u_{k}", nu)
            Xs.append(X), Us.append(U), Ts.append(T)
            dt = T / N
            J = J + dt * p.integrand(k * dt, X, U, env, CasadiOps)
            X_next = var(f"x_{k + 1}", nx)
            T_next = var(f"T_{k + 1}", 1, T_lo, T_hi) if free else T
            constrain(X_next - p.dynamics.euler_step(X, U, dt, CasadiOps))
            if free:
                constrain(T_next - T)
            X, T = X_next, T_next
        Xs.append(X)
        if lqr:  # epigraph of λ|x_N - ξ|
            s = var("s", 1, 0.0, np.inf)
            lam = env["lqr"][4]
            e = X[0] - env["target"][0]
            constrain(s - e, 0.0, np.inf)
            constrain(s + e, 0.0, np.inf)
            J = J + lam * s
        else:
            J = J + p.terminal(X, env, T, CasadiOps)

        nlp = {"x": ca.vertcat(*w), "p": P, "f": J, "g": ca.vertcat(*g)}
        if self.solver_name == "ipopt":
            opts = {
                "expand": True,
                "print_time": False,
                "error_on_fail": False,
                "ipopt": {"print_level": 0, "sb": "yes", "max_iter": 1000, "tol": 1e-8},
            }
        else:
            opts = {
                "expand": True,
                "print_time": False,
                "error_on_fail": False,
                "structure_detection": "auto",
                "equality": equality,
                "fatrop": {"print_level": 0, "max_iter": 1000, "tol": 1e-8},
            }
        for k, v in options.items():
            if isinstance(v, dict) and isinstance(opts.get(k), dict):
                opts[k].update(v)
            else:
                opts[k] = v
        self.solver = ca.nlpsol("nlp", self.solver_name, nlp, opts)
        self._lbw, self._ubw = np.array(lbw), np.array(ubw)
        self._lbg, self._ubg = np.array(lbg), np.array(ubg)
        self._unpack = ca.Function(
            "unpack",
            [nlp["x"]],
            [ca.horzcat(*Xs).T, ca.horzcat(*Us).T, Ts[0] if free else ca.MX(float(p.config.horizon))],
        )
        self._pack = self._make_pack(free, lqr)
        self.n_vars, self.n_constraints = nlp["x"].shape[0], nlp["g"].shape[0]

    def _make_pack(self, free: bool, lqr: bool):
        """Map (states, controls, T) to the stage-ordered decision vector."""
        N = self.problem.n_steps

        def pack(states, controls, T, slack=0.0):
            parts = []
            for k in range(N):
                parts.append(states[k])
                if free:
                    parts.append([T])
                parts.append(controls[k])
            parts.append(states[N])
            if free:
                parts.append([T])
            if lqr:
                parts.append([slack])
            return np.concatenate([np.ravel(q) for q in parts])

        return pack

    # ---------------------------------------------------------------------------------------
    def parameters(self, task: Task) -> np.ndarray:
        arrays = self.problem.arrays([task], **self._pad)
        for k in self._keys:
            if arrays[k].shape != self._template[k].shape:
                raise ValueError(
                    f"task: {k} has shape {arrays[k].shape[1:]}, the NLP was built for "
                    f"{self._template[k].shape[1:]} (max_bumps/max_walls)"
                )
        vals = self.problem.casadi_env_values(arrays, 0)
        return np.concatenate([np.asarray(vals[k]).ravel(order="F") for k in self._keys])

    def initial_guess(self, task: Task, controls=None, horizon: float | None = None):
        """Decision vector from controls (default zero) rolled out by Euler from x0."""
        p, N = self.problem, self.problem.n_steps
        T = float(horizon if horizon is not None else (1.0 if p.free_time else p.config.horizon))
        u = np.zeros((N, p.nu)) if controls is None else np.asarray(controls, float).reshape(N, p.nu)
        x0 = p.arrays([task])["x0"][0]
        states = p.dynamics.rollout_numpy(x0, u, T / N) if controls is not None else np.tile(x0, (N + 1, 1))
        slack = p.slack_guess(task, states)
        return self._pack(states, u, T, slack)

    def has_route_guess(self, task: Task) -> bool:
        """Whether :meth:`route_guess` applies: a free-time unicycle task among walls (delivery), or
        a fixed-time single integrator among walls (mazes, :meth:`maze_route_guess`)."""
        if not getattr(task, "walls", ()):
            return False
        return (self.problem.free_time and self.problem.nx == 4) or (
            not self.problem.free_time and self.problem.nx == 2
        )

    def maze_route_guess(self, task: Task, clearance: float = 0.03):
        """Decision vector along the shortest route through the maze's free space (walls grown by
        ``clearance``; :func:`nomj.problems.paths.shortest_path`) at constant speed over the fixed
        horizon — the same remedy as :meth:`route_guess`: zero and random starts run straight into
        the walls, where the flat sigmoid leaves IPOPT no gradient out (docs/results.md, Maze route
        guesses)."""
        return self._pack(*maze_route_arrays(self.problem, task, clearance))

    def route_guess(
        self, task: Task, clearance: float = 0.02, speed: float = 0.5, approach: float = 0.1, berth: float = 2.5
    ):
        """Decision vector along the shortest route around the task's walls (kept ``clearance`` off
        them; :func:`nomj.problems.paths.shortest_path`) that arrives along the target heading (its
        last ``approach`` straight), at rest at both ends (a smoothstep in arc length),
        ``T = length / speed``, heading along the route, controls by finite differences.

        Why: the sigmoid wall is flat inside, so a guess whose path crosses a wall (the zero guess
        and random guesses mostly do) leaves IPOPT in a local minimum inside the wall, where its
        gradient vanishes. Measured on 20 walls-only tasks of the room (``delivery-robot-v3``,
        best of 4 zero/random starts): 10 converged through a wall at J ≈ 70, against J ≈ 15 for
        the routes around. The multiple-shooting transcription takes the states as they are; they
        need not satisfy the dynamics.
        """
        states, controls, T = route_arrays(
            self.problem, task, self.horizon_bounds, clearance=clearance, speed=speed, approach=approach, berth=berth
        )
        return self._pack(states, controls, T)

    def solve(self, task: Task, warm_start: Plan | None = None, guess=None) -> Plan:
        """Solve one task.

        Args:
            task: the instance.
            warm_start: a previous plan whose (states, controls, T) start the solver.
            guess: a raw decision vector (overrides ``warm_start``).

        Returns:
            A :class:`~nomj.plan.Plan` with cost evaluated by the problem's torch cost, solver
            status, iterations and wall time.
        """
        n_walls = max(len(getattr(task, "walls", ())), self._pad["max_walls"])
        n_bumps = max(len(getattr(task, "bumps", ())), self._pad["max_bumps"])
        if (n_walls, n_bumps) != (self._pad["max_walls"], self._pad["max_bumps"]):
            # more walls than the family's maximum, or more pedestrians than its max_bumps (a lidar's
            # estimates or NLP-MPC's remembered pedestrians can be more): a wider NLP, built once
            key = (n_walls, n_bumps)
            if key not in self._larger:
                self._larger[key] = NLPSolver(
                    self.problem, self.solver_name, n_bumps, n_walls, self.horizon_bounds, self._options
                )
            return self._larger[key].solve(task, warm_start, guess)
        params = self.parameters(task)
        if guess is None:
            if warm_start is not None:
                guess = self._pack(
                    warm_start.states,
                    warm_start.controls,
                    warm_start.horizon,
                    abs(warm_start.states[-1, 0] - getattr(task, "xi", 0.0)),
                )
            else:
                guess = self.initial_guess(task)
        from nomj.sim.guard import user_interrupted, user_interrupts

        t0 = time.perf_counter()
        with user_interrupts():
            sol = self.solver(x0=guess, p=params, lbx=self._lbw, ubx=self._ubw, lbg=self._lbg, ubg=self._ubg)
        # casadi catches a Ctrl-C inside IPOPT and returns a failed solve (NonIpopt_Exception_Thrown): the
        # user's interrupt stops the command instead of becoming a solver failure (or a cached T*)
        if user_interrupted():
            raise KeyboardInterrupt
        wall = time.perf_counter() - t0
        stats = self.solver.stats()
        X, U, T = (np.asarray(v) for v in self._unpack(sol["x"]))
        plan = Plan(
            controls=U.reshape(-1, self.problem.nu),
            states=X.reshape(-1, self.problem.nx),
            horizon=float(np.ravel(T)[0]),
            source=self.solver_name,
            status=str(stats.get("return_status", "")),
            success=bool(stats.get("success", False)),
            iterations=int(stats.get("iter_count", -1)),
            wall_s=wall,
        )
        count("nlp_solves")
        count("ipopt_iterations", max(plan.iterations, 0))
        # an iteration's work grows with the NLP's obstacles (barrier terms at every node)
        count("ipopt_iteration_obstacles", max(plan.iterations, 0) * (self._pad["max_walls"] + self._pad["max_bumps"]))
        plan.cost = evaluate_cost(self.problem, task, plan)
        return plan

    def solve_multistart(self, task: Task, k: int = 4, seed: int = 0, scale: float = 1.0) -> Plan:
        """Best of ``k`` solves: for tasks among walls, route guesses (:meth:`route_guess`) at the
        speeds :data:`ROUTE_SPEEDS` (two speeds: from one IPOPT can stand still; docs/results.md,
        Route-guess speeds), then the zero guess and random control guesses.

        Random guesses are smooth (a random walk over the grid, scaled to ``scale``) and rolled
        out from x0; the plan with the lowest cost among the converged ones is returned (the
        lowest overall if none converged). ``wall_s`` is the total over all starts.
        """
        rng = np.random.default_rng(seed)
        N, nu = self.problem.n_steps, self.problem.nu
        plans = []
        if self.has_route_guess(task) and self.problem.nx == 2:  # mazes: routes at two clearances first
            plans = []
            for c in (0.03, 0.06)[: max(k - 1, 1)]:
                try:
                    plans.append(self.solve(task, guess=self.maze_route_guess(task, clearance=c)))
                except ValueError:  # no route at this clearance
                    pass
        elif self.has_route_guess(task):  # routes at several speeds first: IPOPT is sensitive to the timing
            plans = [self.solve(task, guess=self.route_guess(task, speed=v)) for v in ROUTE_SPEEDS[: max(k - 1, 1)]]
        plans.insert(min(len(plans), 2), self.solve(task))  # the zero guess
        for _ in range(k - len(plans)):
            walk = np.cumsum(rng.normal(size=(N, nu)), 0) / np.sqrt(N)
            T = rng.uniform(0.5, 3.0) if self.problem.free_time else None
            plans.append(self.solve(task, guess=self.initial_guess(task, scale * walk, T)))
        pool = [p for p in plans if p.success] or plans
        best = min(pool, key=lambda p: p.cost)
        best.wall_s = sum(p.wall_s for p in plans)
        best.extra["starts"] = k
        best.extra["start_costs"] = [p.cost for p in plans]
        return best


def default_horizon_bounds(problem: Problem) -> tuple[float, float]:
    """Bounds on T of a free-time problem: ``(T_MIN, config.horizon_max)``."""
    return T_MIN, float(getattr(problem.config, "horizon_max", 20.0))


def route_arrays(
    problem: Problem,
    task: Task,
    horizon_bounds,
    clearance: float = 0.02,
    speed: float = 0.5,
    approach: float = 0.1,
    berth: float = 2.5,
):
    """``(states, controls, T)`` of :meth:`NLPSolver.route_guess` (its docstring says why): the
    route around the walls, re-timed, with controls by finite differences; the NLP packs them
    into its decision vector, MPPI starts from the controls."""
    from .problems.paths import shortest_path

    N = problem.n_steps
    x0 = np.asarray(task.x0, float)
    target = np.asarray(task.target, float)
    # pedestrians as squares of half-width berth·σ: the route goes around them where their bump is
    # low (IPOPT started through a bump's centre was pushed out of the room by its gradient; started
    # at 1.5σ + 0.02 it stood still rather than pass)
    obstacles = [w.as_tuple() for w in task.walls] + [
        (
            b.center[0] - berth * b.sigma,
            b.center[0] + berth * b.sigma,
            b.center[1] - berth * b.sigma,
            b.center[1] + berth * b.sigma,
        )
        for b in getattr(task, "bumps", ())
    ]
    # arrive along the target heading: through a point `approach` behind the target, when free
    behind = target[:2] - approach * np.array([np.cos(target[2]), np.sin(target[2])])
    if all(w.distance(behind) > clearance for w in task.walls):
        path = np.concatenate([shortest_path(x0[:2], behind, obstacles, clearance), target[None, :2]])
    else:
        path = shortest_path(x0[:2], target[:2], obstacles, clearance)
    seg = np.diff(path, axis=0)
    lengths = np.linalg.norm(seg, axis=1)
    total = float(lengths.sum())
    T = float(np.clip(total / speed, *horizon_bounds))
    tau = np.linspace(0.0, 1.0, N + 1)
    arc = (3 * tau**2 - 2 * tau**3) * total
    cum = np.concatenate([[0.0], np.cumsum(lengths)])
    k = np.clip(np.searchsorted(cum, arc, side="right") - 1, 0, len(lengths) - 1)
    heading = np.unwrap(np.concatenate([[x0[2]], np.arctan2(seg[k, 1], seg[k, 0])]))[1:]
    states = np.stack(
        [np.interp(arc, cum, path[:, 0]), np.interp(arc, cum, path[:, 1]), heading, np.gradient(arc, T / N)], 1
    )
    states[0] = x0
    controls = np.diff(states[:, 2:4], axis=0) / (T / N)
    return states, controls, T


def maze_route_arrays(problem: Problem, task: Task, clearance: float = 0.03):
    """``(states, controls, T)`` of :meth:`NLPSolver.maze_route_guess`."""
    from .problems.maze import resample
    from .problems.paths import shortest_path

    N, T = problem.n_steps, float(problem.config.horizon)
    x0, target = np.asarray(task.x0, float)[:2], np.asarray(task.target, float)[:2]
    states = resample(shortest_path(x0, target, [w.as_tuple() for w in task.walls], clearance), N)
    controls = np.diff(states, axis=0) / (T / N)
    return states, controls, T


def evaluate_cost(problem: Problem, task: Task, plan: Plan) -> float:
    """J of a plan under the problem's torch cost (the same number the operator is trained on)."""
    return evaluate_costs(problem, task, [plan])[0]


def evaluate_costs(problem: Problem, task: Task, plans: Sequence[Plan]) -> list[float]:
    """J of each plan's controls followed from the task's x0, batched (float64 torch cost)."""
    if len({len(p.controls) for p in plans}) > 1:  # different grids: one call each
        return [evaluate_costs(problem, task, [p])[0] for p in plans]
    env = problem.tensors([task], dtype=torch.float64)
    env = {k: v.expand(len(plans), *v.shape[1:]) for k, v in env.items()}
    u = torch.as_tensor(np.stack([np.asarray(p.controls, float) for p in plans]))
    T = torch.tensor([p.horizon for p in plans], dtype=torch.float64) if problem.free_time else None
    with torch.inference_mode():
        return problem.cost(env, u, T).tolist()


# --------------------------------------------------------------------------------------------
# The navigation NLP (nomj.problems.navigation): one parametric NLP, warm-started every replan
# --------------------------------------------------------------------------------------------
#: the navigation NLP's solvers: IPOPT and fatrop (interior point, exact Hessian) and casadi's SQP
#: method with qrqp (``sqp``; with ``rti`` one SQP iteration a replan, the real-time iteration)
NAV_SOLVERS = ("ipopt", "fatrop", "sqp", "rti")


_SHARED_NAV: dict[tuple, NavNLPSolver] = {}


def shared_nav_solver(problem, solver: str = "ipopt", max_iter: int = 50, slot: int = 0) -> NavNLPSolver:
    """The process's one :class:`NavNLPSolver` of ``problem``'s family and config, ``solver`` and
    ``max_iter``, every bucket built (:meth:`NavNLPSolver.build_all`): an episode's controller is built
    per episode, and its NLPs once per process (a solve keeps no state between calls: its initial
    point, parameters and bounds are its arguments). ``slot`` names another instance of the same NLPs:
    a casadi solver may not be called from two threads at once (it crashed), so a solve run beside
    another runs on its own (``nav-nlp-mpc``'s second start, slot 1)."""
    key = (problem.family_id, repr(problem.config), solver, int(max_iter), int(slot))
    if key not in _SHARED_NAV:
        _SHARED_NAV[key] = NavNLPSolver(problem, solver, max_iter).build_all()
    return _SHARED_NAV[key]


class NavNLPSolver:
    """The navigation problem's NLP, built once and re-solved with the task as parameters.

    Multiple shooting on the problem's Euler grid (decision variables ``[x_0, u_0, x_1, ..., x_N]``
    in stage order, ``x_0 = x0`` and the Euler steps as equalities, the control bounds
    ``|ω| ≤ omega_max``, ``|a| ≤ accel_max`` as simple bounds), the objective the problem's
    :meth:`~nomj.problems.navigation.NavigationProblem.casadi_objective` (the same J the operator is
    trained on). Every barrier is a penalty of J, so the NLP and the operator minimize one number.

    Args:
        problem: the navigation family.
        solver: one of :data:`NAV_SOLVERS`.
        max_iter: iteration limit (a replan's budget; ``rti`` is one iteration by definition).
        options: extra nlpsol options, merged over nomj's.
    """

    def __init__(self, problem, solver: str = "ipopt", max_iter: int = 50, options: dict | None = None):
        if solver not in NAV_SOLVERS:
            raise ValueError(f"solver: must be one of {NAV_SOLVERS}, got {solver!r}")
        self.problem, self.solver_name, self.max_iter = problem, solver, int(max_iter)
        self._options = dict(options or {})
        c = problem.config
        #: the NLP's slot sizes: (walls, pedestrians) buckets up to the window's, one NLP each, built when
        #: first needed (an empty slot is a zero-weight term: the J of a task is the same in every bucket
        #: that holds it, and the smallest one evaluates fewer terms: 16 wall slots took 0.76 ms an IPOPT
        #: iteration with 12 pedestrians, 4 took 0.59)
        self.buckets = tuple(tuple(sorted({min(b, top) for b in (4, 8, top)})) for top in (c.max_walls, c.max_peds))
        self._built: dict[tuple[int, int], dict] = {}
        first = self._build(c.max_walls, c.max_peds)
        self._lbw, self._ubw = first["lbw"], first["ubw"]  # the same in every bucket (they bound x and u)

    def build_all(self) -> NavNLPSolver:
        """Build every bucket's NLP now (each is otherwise built when a task first needs it: a build
        inside an episode is a replan that takes ~0.1 s longer)."""
        for n_walls in self.buckets[0]:
            for n_peds in self.buckets[1]:
                self._build(n_walls, n_peds)
        return self

    def _bucket(self, task) -> tuple[int, int]:
        n_walls, n_peds = len(task.boxes), len(task.bumps)
        walls, peds = self.buckets
        w, p = next((b for b in walls if b >= n_walls), None), next((b for b in peds if b >= n_peds), None)
        if w is None or p is None:
            raise ValueError(
                f"task: {n_walls} walls and {n_peds} pedestrians; the NLP takes at most {walls[-1]} and {peds[-1]} "
                "(local_instance keeps the nearest)"
            )
        return w, p

    def _build(self, n_walls: int, n_peds: int) -> dict:
        """The NLP for tasks of at most ``n_walls`` walls and ``n_peds`` pedestrians (built once)."""
        key = (n_walls, n_peds)
        if key in self._built:
            return self._built[key]
        c = self.problem.config
        sized = type(self.problem)(
            self.problem.family_id,
            dataclasses.replace(c, max_walls=n_walls, max_peds=n_peds, ped_low=min(c.ped_low, n_peds)),
        )
        N, nx, nu = sized.n_steps, sized.nx, sized.nu
        template = sized.arrays([sized.sample(np.random.default_rng(0))])
        env = sized.casadi_env(template, sym=ca.SX)
        keys = list(env)
        P = ca.vertcat(*[ca.vec(env[k]) for k in keys])
        X = ca.SX.sym("X", nx, N + 1)
        U = ca.SX.sym("U", nu, N)
        g = [X[:, 0] - env["x0"]]
        for k in range(N):
            g.append(X[:, k + 1] - sized.dynamics.euler_step(X[:, k], U[:, k], c.dt, CasadiOps))
        J = sized.casadi_objective(X, U, env)
        w = ca.vertcat(*[ca.vertcat(X[:, k], U[:, k]) for k in range(N)], X[:, N])
        nlp = {"x": w, "p": P, "f": J, "g": ca.vertcat(*g)}
        lo_u, hi_u = np.array([-c.omega_max, -c.accel_max]), np.array([c.omega_max, c.accel_max])
        lbw = np.concatenate([np.concatenate([np.full(nx, -np.inf), lo_u]) for _ in range(N)] + [np.full(nx, -np.inf)])
        ubw = -lbw
        ubw[np.isinf(lbw)] = np.inf
        for k in range(N):
            ubw[k * (nx + nu) + nx : k * (nx + nu) + nx + nu] = hi_u
        ng = nlp["g"].shape[0]
        base = {"print_time": False, "error_on_fail": False}
        solver = self.solver_name
        if solver == "ipopt":
            opts = {
                **base,
                "ipopt": {
                    "print_level": 0,
                    "sb": "yes",
                    "max_iter": self.max_iter,
                    "tol": 1e-6,
                    "acceptable_tol": 1e-4,
                    "acceptable_iter": 3,
                    "mu_init": 1e-2,
                    "warm_start_init_point": "yes",
                    "hessian_approximation": "exact",
                },
            }
            name = "ipopt"
        elif solver == "fatrop":
            opts = {
                **base,
                "structure_detection": "auto",
                "equality": [True] * ng,
                "fatrop": {"print_level": 0, "max_iter": self.max_iter, "tol": 1e-6, "mu_init": 1e-2},
            }
            name = "fatrop"
        else:
            opts = {
                **base,
                "qpsol": "qrqp",
                "qpsol_options": {"print_iter": False, "print_header": False, "error_on_fail": False},
                "print_header": False,
                "print_iteration": False,
                "print_status": False,
                "max_iter": 1 if solver == "rti" else self.max_iter,
                "tol_pr": 1e-6,
                "tol_du": 1e-4,
                "convexify_strategy": "regularize",
            }
            name = "sqpmethod"
        for k, v in self._options.items():
            if isinstance(v, dict) and isinstance(opts.get(k), dict):
                opts[k].update(v)
            else:
                opts[k] = v
        built = {
            "problem": sized,
            "keys": keys,
            "template": template,
            "solver": ca.nlpsol(f"nav_{n_walls}_{n_peds}", name, nlp, opts),
            "unpack": ca.Function("unpack", [w], [X.T, U.T]),
            "lbw": lbw,
            "ubw": ubw,
        }
        self._built[key] = built
        return built

    def parameters(self, task) -> np.ndarray:
        """The NLP's parameter vector of ``task`` (for the NLP of its slot bucket)."""
        return self._parameters(task, self._build(*self._bucket(task)))

    #: the arrays whose second axis is a wall slot, a pedestrian slot (an NLP's bucket keeps the first ones)
    _WALL_KEYS, _PED_KEYS = ("box", "box_w"), ("ped_c", "ped_v", "ped_r", "ped_w")

    def _parameters(self, task, built) -> np.ndarray:
        sized = built["problem"]
        # the problem's own batch (kept for the replan: the candidates' costs read it too), its padded
        # slots cut to the bucket's (the padding is at the end)
        arrays = self.problem.arrays([task])
        n_walls, n_peds = sized.config.max_walls, sized.config.max_peds
        for k in self._WALL_KEYS:
            arrays[k] = arrays[k][:, :n_walls]
        for k in self._PED_KEYS:
            arrays[k] = arrays[k][:, :n_peds]
        for k in built["keys"]:
            if arrays[k].shape != built["template"][k].shape:
                raise ValueError(
                    f"task: {k} has shape {arrays[k].shape[1:]}, the NLP takes {built['template'][k].shape[1:]}"
                )
        vals = sized.casadi_env_values(arrays, 0)
        return np.concatenate([np.asarray(vals[k]).ravel(order="F") for k in built["keys"]])

    def pack(self, states, controls) -> np.ndarray:
        states, controls = np.asarray(states, float), np.asarray(controls, float)
        return np.concatenate([np.concatenate([states[k], controls[k]]) for k in range(len(controls))] + [states[-1]])

    def guess(self, task, controls=None) -> np.ndarray:
        """A decision vector: ``controls`` (default the cheapest of :func:`route_guesses`) rolled out from x0."""
        if controls is None:
            options = route_guesses(self.problem, task)
            controls = options[int(np.argmin(self.problem.costs(task, options)))]
        u = np.asarray(controls, float)
        return self.pack(self.problem.rollout_plan(task, u), u)

    def solve_from(self, task, controls, counted: bool = True) -> Plan:
        """Solve one replan from ``controls`` ``(N, 2)`` (rolled out from the task's ``x0``). ``counted=False``:
        its work is not counted (a solve on another thread: its caller counts it, :meth:`count`)."""
        return self._solve(task, self.guess(task, controls), counted)

    def solve(self, task, warm_start: Plan | None = None) -> Plan:
        """Solve one replan: from ``warm_start`` (a plan in the task's frame, the previous plan shifted)
        or from the cheapest route guess."""
        if warm_start is not None:
            x_init = self.pack(warm_start.states, warm_start.controls)
            x_init[:4] = task.x0  # the shifted plan starts where the robot is
        else:
            x_init = self.guess(task)
        return self._solve(task, x_init)

    def _solve(self, task, x_init, counted: bool = True) -> Plan:
        built = self._build(*self._bucket(task))
        p = self._parameters(task, built)
        from nomj.sim.guard import user_interrupted, user_interrupts

        t0 = time.perf_counter()
        with user_interrupts():
            sol = built["solver"](x0=x_init, p=p, lbx=self._lbw, ubx=self._ubw, lbg=0.0, ubg=0.0)
        if user_interrupted():
            raise KeyboardInterrupt
        wall = time.perf_counter() - t0
        stats = built["solver"].stats()
        X, U = (np.asarray(v) for v in built["unpack"](sol["x"]))
        iters = int(stats.get("iter_count", -1))
        status = str(stats.get("return_status", ""))
        ok = bool(stats.get("success", False)) or status in (
            "Solved_To_Acceptable_Level",
            "Maximum_Iterations_Exceeded",
        )
        if self.solver_name == "rti":
            ok = True  # one iteration is the method: the plan is the iterate
        # the plan follows the controls: its states are their rollout (a truncated solve's iterate may
        # not yet satisfy the dynamics it was solving for)
        U = np.clip(U, self._lbw[4:6], self._ubw[4:6])
        states = self.problem.rollout_plan(task, U)
        plan = Plan(
            controls=U,
            states=states,
            horizon=self.problem.config.horizon,
            source=self.solver_name,
            status=status,
            success=ok and bool(np.all(np.isfinite(U))),
            iterations=iters,
            wall_s=wall,
        )
        plan.cost = float(self.problem.costs(task, [U])[0])
        if counted:
            self.count(task, plan)
        return plan

    @staticmethod
    def count(task, plan: Plan) -> None:
        """Count a solve's work for ``--compute modelled`` (:func:`nomj.compute.count`; the meter is the
        process's, so a solve on another thread is counted by the thread that waits for it)."""
        iters = max(int(plan.iterations), 0)
        count("nlp_solves")
        count("ipopt_iterations", iters)
        count("ipopt_iteration_obstacles", iters * (len(task.boxes) + len(task.bumps)))


# the route's pursuit lives with the problem it guesses for (nomj.problems.navigation): its prior and
# candidates, and the NLP's cold starts
from .problems.navigation import GUESS_OFFSETS, route_controls, route_guesses  # noqa: E402,F401
