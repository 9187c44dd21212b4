"""The baselines a practitioner reaches for, built as an expert builds them, through the public API.

* :class:`RoutePursuit` (``route-pursuit``) — the classical stack: a global route on the known map
  (visibility graph, :func:`nomj.problems.paths.shortest_path`) re-planned around the sensed
  pedestrians, pure pursuit along it (Coulter 1992), and a repulsive potential field from sensed
  pedestrians (Khatib 1986) for what the route does not dodge.
* :class:`DWA` (``dwa``) — the Dynamic Window Approach (Fox, Burgard and Thrun 1997): every
  control step, the (v, ω) pairs reachable within one control period under the acceleration
  limits, each simulated as an arc, scored by heading toward the route, clearance and speed;
  only admissible pairs (the robot can stop before the nearest obstacle on the arc).
* :class:`MPPIPlanner` (``mppi``) — model-predictive path integral control (Williams et al. 2017)
  on the family's own cost J, evaluated batched (the problem's one cost definition), warm-started
  from the last plan, cold-started along the route around the walls; inside nomj's MPC and plan
  tracker as NLP-MPC's solver is.

Their parameters are stated in each class with why, the measurements behind them in
docs/results.md ("Baselines", and "Why the code is the way it is"); nothing was selected on the
held-out seeds 5000+ of the tables.
"""

from __future__ import annotations

import math

import numpy as np

from nomj.api.types import Action, Observation, TaskInfo
from nomj.compute import count
from nomj.plan import Plan
from nomj.problems.paths import shortest_path


def _route_length(route: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(route, axis=0).T))])


def carrot(route: np.ndarray, p: np.ndarray, lookahead: float) -> tuple[np.ndarray, float]:
    """The point ``lookahead`` along ``route`` beyond the projection of ``p`` on it, and the
    distance of ``p`` to the route."""
    a, b = route[:-1], route[1:]
    seg = b - a
    length2 = np.maximum((seg**2).sum(1), 1e-18)
    t = np.clip(((p - a) * seg).sum(1) / length2, 0.0, 1.0)
    foot = a + t[:, None] * seg
    d = np.hypot(*(foot - p).T)
    k = int(np.argmin(d))
    cum = _route_length(route)
    s = min(cum[k] + t[k] * math.sqrt(length2[k]) + lookahead, cum[-1])
    j = int(np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(route) - 2))
    u = 0.0 if cum[j + 1] == cum[j] else (s - cum[j]) / (cum[j + 1] - cum[j])
    return route[j] + u * (route[j + 1] - route[j]), float(d[k])


def _pedestrian_boxes(bumps, berth: float) -> list[tuple]:
    return [
        (b.center[0] - b.disc_radius - berth, b.center[0] + b.disc_radius + berth,
         b.center[1] - b.disc_radius - berth, b.center[1] + b.disc_radius + berth)
        for b in bumps
    ]  # fmt: skip


class RoutePursuit:
    """Route + pure pursuit + repulsion (module docstring). Lengths in paper units, speeds in m/s.

    Args:
        speed: cruise speed, m/s.
        lookahead: pure-pursuit look-ahead distance.
        clearance: the route keeps this far from the walls (the robot's radius is 0.018).
        berth: a sensed pedestrian is a square of its disc radius plus this on the route map.
        influence: the repulsive field acts within this gap (disc to disc).
        replan_s: seconds between route re-plans (and whenever the sensed pedestrians change).

    Parameters: round values reasoned from the robot and the room (0.8 m/s cruise, the maze
    controllers' speed; a 0.4 m berth; 0.3 m of wall clearance, the robot's radius and a margin),
    checked on selection seeds 4000–4029 (docs/results.md, "Baselines"), not tuned on them.
    """

    version = "2"
    tasks = ("delivery", "maze", "unicycle")

    def __init__(
        self,
        speed: float = 0.8,
        lookahead: float = 0.06,
        clearance: float = 0.03,
        berth: float = 0.04,
        influence: float = 0.06,
        replan_s: float = 0.5,
    ):
        for name, v in (("speed", speed), ("lookahead", lookahead), ("influence", influence), ("replan_s", replan_s)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name}: must be a finite number > 0, got {v!r}")
        self.speed, self.lookahead, self.clearance = float(speed), float(lookahead), float(clearance)
        self.berth, self.influence, self.replan_s = float(berth), float(influence), float(replan_s)

    def reset(self, info: TaskInfo) -> None:
        self.info = info
        self.robot_r = info.robot.radius_m / info.units.length
        self.walls = [w.as_tuple() for w in info.walls]
        self.base = shortest_path(info.x0[:2], info.target[:2], self.walls, self.clearance, bounds=(-0.5, 1.5))
        self.route, self._next, self._seen = self.base, 0.0, None

    def replan(self, p: np.ndarray, bumps) -> None:
        """The route from ``p`` around the walls and the sensed pedestrians ``bumps``."""
        inside = lambda b, q: b[0] < q[0] < b[1] and b[2] < q[1] < b[3]  # noqa: E731
        boxes = []
        for wide, tight in zip(_pedestrian_boxes(bumps, self.berth), _pedestrian_boxes(bumps, self.robot_r * 0.5)):
            # the robot inside a pedestrian's berth: route around the pedestrian's body, not through it;
            # inside even that, leave it out (it would wall the robot in)
            box = wide if not inside(wide, p) else tight
            if not inside(box, p):
                boxes.append(box)
        goal = self.info.target[:2]
        boxes = [b for b in boxes if not (b[0] < goal[0] < b[1] and b[2] < goal[1] < b[3])]
        route = shortest_path(p, goal, self.walls + boxes, self.clearance, bounds=(-0.5, 1.5))
        # no way around the pedestrians (shortest_path's straight fallback through a wall): the walls-only route
        blocked = len(route) == 2 and any(_segment_in_box(p, goal, w, self.clearance) for w in self.walls)
        self.route = shortest_path(p, goal, self.walls, self.clearance, bounds=(-0.5, 1.5)) if blocked else route

    def _visible_carrot(self, p: np.ndarray) -> np.ndarray:
        """The pursuit point, the look-ahead halved until the straight line to it clears every wall
        by the robot's radius: pure pursuit otherwise cuts the route's corners into the walls."""
        from nomj.problems.paths import segments_hit_boxes

        grown = np.array(self.walls, dtype=float).reshape(-1, 4) + self.robot_r * np.array([-1, 1, -1, 1])
        look = self.lookahead
        while True:
            target, _ = carrot(self.route, p, look)
            if look < 0.01 or not len(grown) or not segments_hit_boxes(p[None], target[None], grown).any():
                return target
            look *= 0.5

    def act(self, obs: Observation) -> Action:
        info = self.info
        p, heading = np.asarray(obs.state[:2], dtype=float), float(obs.state[2])
        seen = tuple(sorted((round(b.center[0], 2), round(b.center[1], 2)) for b in obs.bumps))
        if obs.t >= self._next or seen != self._seen:
            self.replan(p, obs.bumps)
            self._next, self._seen = obs.t + self.replan_s, seen
        target = self._visible_carrot(p)
        direction = target - p
        direction /= max(float(np.hypot(*direction)), 1e-9)
        slow = 1.0
        # the repulsive field: from the sensed pedestrians, and from the walls (else a pedestrian's push
        # drove the robot into the wall beside it: docs/results.md, Route pursuit's wall repulsion)
        near = [(np.asarray(b.center, dtype=float), b.disc_radius, True) for b in obs.bumps]
        for x0, x1, y0, y1 in self.walls:
            q = np.array([min(max(p[0], x0), x1), min(max(p[1], y0), y1)])
            near.append((q, 0.0, False))
        for c, radius, person in near:
            away = p - c
            dist = float(np.hypot(*away))
            gap = dist - radius - self.robot_r
            reach = self.influence if person else 0.5 * self.influence
            if gap < reach and dist > 1e-9:
                w = (1.0 / max(gap, 2e-3) - 1.0 / reach) * self.lookahead * 0.5
                direction = direction + w * away / dist
                if person:
                    slow = min(slow, max(gap / self.influence, 0.3))
        desired = math.atan2(direction[1], direction[0])
        err = (desired - heading + math.pi) % (2 * math.pi) - math.pi
        to_goal = float(np.hypot(*(np.asarray(obs.target[:2]) - p))) * info.units.length
        v = self.speed * slow * min(1.0, to_goal / 0.8) * max(0.0, math.cos(err)) ** 2
        omega = float(np.clip(2.5 * err, -2.5, 2.5))
        return Action(wheel_speeds=info.robot.wheel_speeds(v, omega), clip=True)


def _segment_in_box(p, q, box, grow: float) -> bool:
    from nomj.problems.paths import segment_hits_box

    x0, x1, y0, y1 = box
    return segment_hits_box(p, q, (x0 - grow, x1 + grow, y0 - grow, y1 + grow))


class DWA:
    """The Dynamic Window Approach (Fox, Burgard and Thrun 1997), on nomj's robot.

    Every control step: the window of (v, ω) reachable from the current command within one
    control period (``accel``, ``alpha``), within the velocity limits (``v_max``, ``omega_max``),
    sampled on a grid; each pair is simulated as an arc for ``horizon`` s; pairs whose arc comes
    closer than ``safety`` to a wall or a sensed pedestrian are removed, as are those that could
    not stop before the nearest obstacle on the arc (admissible velocities); the rest are scored
    ``heading · h + distance · d + velocity · v`` (each normalized over the window, as in the
    paper), heading measured toward a carrot on the route around the known walls (the global
    planner that DWA is run under in practice). The limits must lie within the robot's
    (:class:`nomj.api.RobotLimits`: checked at reset).

    Parameters: the paper's weighting scheme with values from common practice (heading 0.6,
    distance 0.2, velocity 0.2; 2 s arcs), velocity limits well inside the robot's, checked on
    selection seeds 4000–4029 (docs/results.md, "Baselines"), not tuned on them. DWA's known
    weakness shows there: a pedestrian straight ahead can hold it in a local minimum.
    """

    version = "1"
    tasks = ("delivery", "maze", "unicycle")

    def __init__(
        self,
        v_max: float = 0.9,
        omega_max: float = 2.0,
        accel: float = 1.5,
        alpha: float = 6.0,
        horizon: float = 2.0,
        weights: tuple = (0.6, 0.2, 0.2),
        safety: float = 0.01,
        lookahead: float = 0.12,
        samples: tuple = (9, 21),
    ):
        self.v_max, self.omega_max, self.accel, self.alpha = float(v_max), float(omega_max), float(accel), float(alpha)
        self.horizon, self.weights, self.safety, self.lookahead = (
            float(horizon),
            tuple(weights),
            float(safety),
            float(lookahead),
        )
        self.samples = tuple(int(n) for n in samples)
        if len(self.weights) != 3 or len(self.samples) != 2 or min(self.samples) < 2:
            raise ValueError("weights: 3 numbers (heading, distance, velocity); samples: 2 integers >= 2")

    def reset(self, info: TaskInfo) -> None:
        r = info.robot
        for name, v, top in (
            ("v_max", self.v_max, r.speed_max),
            ("omega_max", self.omega_max, r.turn_rate_max),
            ("accel", self.accel, r.accel_max),
        ):
            if not 0 < v <= top:
                raise ValueError(f"{name}: must lie in (0, {top:.3g}], the robot's limit; got {v!r}")
        self.info = info
        L = info.units.length
        self.walls = np.array([w.as_tuple() for w in info.walls], dtype=float).reshape(-1, 4) * L  # SI
        self.router = RoutePursuit()  # the global planner: the route around walls and sensed pedestrians
        self.router.reset(info)
        self._next, self._seen = 0.0, None
        self.v, self.omega = 0.0, 0.0
        self.commands: list[tuple[float, float]] = []  # (v, ω) commanded each step, for the record

    def act(self, obs: Observation) -> Action:
        info, dt = self.info, self.info.control_dt
        L = info.units.length
        x, y, th = (float(v) for v in obs.state_si[:3])
        nv, nw = self.samples
        vs = np.linspace(max(0.0, self.v - self.accel * dt), min(self.v_max, self.v + self.accel * dt), nv)
        ws = np.linspace(
            max(-self.omega_max, self.omega - self.alpha * dt), min(self.omega_max, self.omega + self.alpha * dt), nw
        )
        V, W = (a.ravel() for a in np.meshgrid(vs, ws, indexing="ij"))
        count("arcs", len(V))
        steps = int(round(self.horizon / 0.1))
        t = np.arange(1, steps + 1) * 0.1
        heading = th + W[:, None] * t  # (K, S)
        # exact arcs (straight where ω ≈ 0)
        safe_w = np.where(np.abs(W) < 1e-6, 1.0, W)[:, None]
        px = np.where(
            np.abs(W)[:, None] < 1e-6,
            x + V[:, None] * t * math.cos(th),
            x + V[:, None] / safe_w * (np.sin(heading) - math.sin(th)),
        )
        py = np.where(
            np.abs(W)[:, None] < 1e-6,
            y + V[:, None] * t * math.sin(th),
            y - V[:, None] / safe_w * (np.cos(heading) - math.cos(th)),
        )
        r = info.robot.radius_m
        gap = np.full(px.shape, np.inf)
        if len(self.walls):
            b = self.walls
            dx = np.maximum(np.maximum(b[None, None, :, 0] - px[..., None], 0), px[..., None] - b[None, None, :, 1])
            dy = np.maximum(np.maximum(b[None, None, :, 2] - py[..., None], 0), py[..., None] - b[None, None, :, 3])
            gap = np.minimum(gap, np.hypot(dx, dy).min(-1) - r)
        for bump in obs.bumps:
            c = np.asarray(bump.center) * L
            gap = np.minimum(gap, np.hypot(px - c[0], py - c[1]) - bump.disc_radius * L - r)
        first_hit = np.where((gap < self.safety).any(1), (gap < self.safety).argmax(1), steps)
        travel = V * np.where(first_hit < steps, t[np.minimum(first_hit, steps - 1)], self.horizon)
        clearance = gap.min(1)
        admissible = (clearance >= self.safety) | (V <= np.sqrt(2 * self.accel * np.maximum(travel - 0.05, 0.0)))
        admissible &= clearance > 0
        seen = tuple(sorted((round(b.center[0], 2), round(b.center[1], 2)) for b in obs.bumps))
        if obs.t >= self._next or seen != self._seen:
            self.router.replan(np.asarray(obs.state[:2], dtype=float), obs.bumps)
            self._next, self._seen = obs.t + self.router.replan_s, seen
        goal, _ = carrot(self.router.route * L, np.array([x, y]), self.lookahead * L)
        end_heading = np.arctan2(goal[1] - py[:, -1], goal[0] - px[:, -1])
        err = np.abs((end_heading - heading[:, -1] + np.pi) % (2 * np.pi) - np.pi)
        dist_goal = math.hypot(*(np.asarray(obs.target[:2]) * L - (x, y)))
        score_h = 1.0 - err / np.pi
        score_d = np.minimum(clearance, 1.0)
        score_v = V / self.v_max * min(1.0, dist_goal / 1.0)
        parts = []
        for s in (score_h, score_d, score_v):
            span = np.ptp(s[admissible]) if admissible.any() else 0.0
            parts.append((s - s[admissible].min()) / span if admissible.any() and span > 1e-12 else np.zeros_like(s))
        total = sum(w * p for w, p in zip(self.weights, parts))
        if admissible.any():
            k = int(np.argmax(np.where(admissible, total, -np.inf)))
            v, omega = float(V[k]), float(W[k])
        else:  # nothing admissible: brake as hard as the window allows, turn toward the route
            v, omega = float(vs[0]), float(ws[np.argmax(np.abs(ws))])
        self.v, self.omega = v, omega
        self.commands.append((v, omega))
        return Action(wheel_speeds=info.robot.wheel_speeds(v, omega))


class MPPIPlanner:
    """MPPI (Williams et al. 2017) on a problem's own cost J: ``planner(task, warm_start=None) -> Plan``.

    The nominal plan (warm start: the previous plan, shifted by the MPC; cold: the controls that
    follow the route around the walls, the NLP's route guess) is perturbed ``samples`` times by
    temporally smoothed Gaussian noise on the controls (and, for free-time problems, on log T);
    all are rolled out and scored in one batched call of the problem's cost; the nominal moves
    to the exponentially weighted mean (temperature ``lam`` × the spread of the costs) and the
    best plan seen is returned. ``iterations`` per call (``cold_iterations`` without a warm start).

    Parameters: ``noise`` 4 (paper units) of the few tried, none clearly better; the route guess's
    corners cost most of its J (a heading jump is a control spike), and neither smoothing the guess
    nor tracking the route in the model helped (docs/results.md, MPPI's noise and route guess).
    """

    def __init__(
        self,
        problem,
        samples: int = 256,
        iterations: int = 3,
        cold_iterations: int = 60,
        noise: float = 4.0,
        log_t_noise: float = 0.1,
        smooth: int = 8,
        lam: float = 0.05,
        remember: bool = False,
        seed: int = 0,
    ):
        import torch

        self.problem, self.samples, self.iterations, self.cold_iterations = (
            problem,
            samples,
            iterations,
            cold_iterations,
        )
        self.noise, self.log_t_noise, self.smooth, self.lam = noise, log_t_noise, smooth, lam
        #: warm-start each call from the last plan when the caller passes none (the maze replanner):
        #: a cold start there costs 60 iterations (docs/results.md, MPPI's warm start in the mazes)
        self.remember, self._last = remember, None
        self.rng = np.random.default_rng(seed)
        self.torch = torch

    def _guess(self, task) -> tuple[np.ndarray, float]:
        """The NLP's route guess (controls along the route around the walls), with no NLP built."""
        from nomj.solvers import default_horizon_bounds, maze_route_arrays, route_arrays

        p = self.problem
        try:
            if p.free_time:
                _, controls, T = route_arrays(p, task, default_horizon_bounds(p))
            else:
                _, controls, T = maze_route_arrays(p, task)
        except ValueError:
            controls, T = np.zeros((p.n_steps, p.nu)), float(getattr(p.config, "horizon", 1.0))
        controls = np.asarray(controls, float)
        return controls, float(T)

    #: the crash cost (MPPI's usual hard-constraint surrogate): per step of a rollout inside a
    #: pedestrian's disc of the view (grown by the planner's berth) or a grown wall, this much per unit
    #: of penetration. J's own barriers are soft: with them alone, plans passed through pedestrians
    #: (docs/results.md, MPPI's crash cost)
    crash_weight = 1e4

    def _costs(self, env, U, T, task=None):
        torch = self.torch
        with torch.inference_mode():
            u = torch.as_tensor(U)
            Tt = torch.as_tensor(T) if self.problem.free_time else None
            J, xs = self.problem.cost(env, u, Tt, return_states=True)
            J = J.numpy()
        if task is None or not (getattr(task, "bumps", ()) or getattr(task, "walls", ())):
            return J
        xy = xs.numpy()[:, :, :2]
        crash = np.zeros(len(J))
        for b in getattr(task, "bumps", ()):
            d = np.hypot(xy[..., 0] - b.center[0], xy[..., 1] - b.center[1])
            crash += np.maximum(b.disc_radius - d, 0.0).sum(1)
        for w in getattr(task, "walls", ()):
            inside = np.minimum.reduce(
                [xy[..., 0] - w.x_left, w.x_right - xy[..., 0], xy[..., 1] - w.y_bottom, w.y_top - xy[..., 1]]
            )
            crash += np.maximum(inside, 0.0).sum(1)
        return J + self.crash_weight * crash

    def __call__(self, task, warm_start: Plan | None = None) -> Plan:
        import time

        torch = self.torch
        t0 = time.perf_counter()
        problem = self.problem
        N, nu = problem.n_steps, problem.nu
        if warm_start is None and self.remember and self._last is not None:
            warm_start = self._last
        if warm_start is not None and len(warm_start.controls) == N:
            U, T, iters = np.asarray(warm_start.controls, float), float(warm_start.horizon), self.iterations
        else:
            (U, T), iters = self._guess(task), self.cold_iterations
        env1 = problem.tensors([task], dtype=torch.float64)
        K = self.samples
        env = {k: v.expand(K + 1, *v.shape[1:]) for k, v in env1.items()}
        kernel = np.ones(self.smooth) / self.smooth
        best_U, best_T, best_J = U.copy(), T, math.inf
        from nomj.solvers import default_horizon_bounds

        lo, hi = default_horizon_bounds(problem)
        for it in range(iters):
            sigma = self.noise * max(0.9**it, 0.1)  # annealed: wide first, then local
            eps = self.rng.normal(0.0, sigma, (K, N + self.smooth - 1, nu))
            eps = np.stack([np.stack([np.convolve(e[:, j], kernel, "valid") for j in range(nu)], 1) for e in eps])
            eps *= math.sqrt(self.smooth)  # keep the per-step standard deviation at `noise`
            Us = np.concatenate([U[None], U[None] + eps])
            Ts = np.full(K + 1, T)
            if problem.free_time:
                Ts[1:] = np.clip(T * np.exp(self.rng.normal(0.0, self.log_t_noise, K)), lo, hi)
            J = self._costs(env, Us, Ts, task)
            count("rollout_steps", len(Us) * N)
            J = np.where(np.isfinite(J), J, np.inf)
            k = int(np.argmin(J))
            if J[k] < best_J:
                best_J, best_U, best_T = float(J[k]), Us[k].copy(), float(Ts[k])
            spread = max(float(np.median(J[np.isfinite(J)]) - J[k]), 1e-9)
            w = np.exp(-(J - J[k]) / (self.lam * spread))
            w /= w.sum()
            U = (w[:, None, None] * Us).sum(0)
            T = float(np.exp((w * np.log(Ts)).sum())) if problem.free_time else T
        J_mean = float(self._costs({k: v[:1] for k, v in env.items()}, U[None], np.array([T]), task)[0])
        if J_mean < best_J:
            best_J, best_U, best_T = J_mean, U, T
        with torch.inference_mode():
            xs = problem.rollout(
                env1,
                torch.as_tensor(best_U[None]),
                torch.tensor([best_T], dtype=torch.float64) if problem.free_time else None,
            )
        states = np.asarray(xs[0].numpy() if hasattr(xs, "numpy") else xs[0])
        plan = Plan(
            controls=best_U, states=states, horizon=best_T, cost=best_J, source="mppi", wall_s=time.perf_counter() - t0
        )
        self._last = plan
        return plan
