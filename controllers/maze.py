"""The maze controllers: wall crossings of plans, maze paths for the wheeled robot, open loop and replanning.

* :func:`wall_crossing` — whether a planned path passes through a wall (the polyline of its
  Euler states enters a wall rectangle shrunk by ``tol``): a crossing is a failure whatever the
  cost says, since the sigmoid barrier only makes walls expensive;
* :func:`time_parameterize` — a single-integrator maze path (the operator's or the NLP's states)
  becomes a unicycle reference the robot can follow: the path resampled by arc length, its speed
  limited by ``v_max``, by the lateral acceleration ``a_lat`` in its turns and by ``a_max`` along
  it (forward–backward passes), headings from the tangent; the result is a
  :class:`~nomj.plan.Plan` in paper units that :class:`~nomj.sim.tracking.PlanTracker` tracks;
* :class:`MazeOpenLoop` and :class:`MazeReplanner` — the maze controllers of ``nomj episode
  --family maze5-v1/maze5-v2``: plan once from the start, or replan from the measured position
  every ``replan_every`` (paper time; the paper's Δt = 0.04) with a free-start operator (v2).

Scale: the unit square is 10 m (:mod:`nomj.units`), so a 5×5 maze has 2 m corridors, 7×7 1.43 m
and 9×9 1.11 m; the robot is 0.36 m across.
"""

from __future__ import annotations

import math

import numpy as np

from nomj.plan import Plan
from nomj.problems.paths import segment_hits_box, segments_hit_boxes

#: robot limits of the maze reference (SI): top speed, acceleration, lateral acceleration
V_MAX, A_MAX, A_LAT = 0.8, 0.6, 0.4


def wall_crossing(states, walls, tol: float = 0.002) -> int | None:
    """Index of the first segment of the path ``states[:, :2]`` that enters a wall shrunk by
    ``tol`` (paper units), or None."""
    xy = np.asarray(states, dtype=float)[:, :2]
    boxes = [w.as_tuple() if hasattr(w, "as_tuple") else tuple(w) for w in walls]
    if not boxes or len(xy) < 2:
        return None
    hits = np.flatnonzero(segments_hit_boxes(xy[:-1], xy[1:], boxes, eps=tol).any(1))
    return int(hits[0]) if len(hits) else None


def time_parameterize(
    xy,
    units,
    v0: float = 0.0,
    v_max: float = V_MAX,
    a_max: float = A_MAX,
    a_lat: float = A_LAT,
    ds: float = 0.05,
    dt: float = 0.1,
    look: float = 0.25,
) -> Plan:
    """A unicycle reference along the path ``xy`` (paper units), within the robot's limits (SI).

    Returns a Plan whose states ``(x, y, φ, v)`` are on a uniform grid of ``dt`` seconds and whose
    controls are the heading rate and acceleration between them (paper units)."""
    L = units.length
    p = np.asarray(xy, dtype=float)[:, :2] * L
    seg = np.hypot(*np.diff(p, axis=0).T)
    keep = np.concatenate([[True], seg > 1e-6])
    p = p[keep]
    if len(p) < 2:
        p = np.vstack([p, p + 1e-6])
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(p, axis=0).T))])
    n = max(2, int(math.ceil(s[-1] / ds)) + 1)
    grid = np.linspace(0.0, s[-1], n)
    q = np.stack([np.interp(grid, s, p[:, 0]), np.interp(grid, s, p[:, 1])], 1)
    h = grid[1] - grid[0]
    # heading: the chord over +-look (m), not the local tangent: the first Euler steps of a
    # 500-step single-integrator plan wiggle by millimetres, and a robot that turns to every wiggle
    # at each replan spins in place (docs/results.md, The maze reference's heading)
    k = max(1, int(round(look / h)))
    ahead, behind = q[np.minimum(np.arange(n) + k, n - 1)], q[np.maximum(np.arange(n) - k, 0)]
    d = ahead - behind
    heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    kappa = np.abs(np.gradient(heading, h))
    v = np.minimum(v_max, np.sqrt(a_lat / np.maximum(kappa, 1e-9)))
    v[0], v[-1] = min(v0, v[0]), 0.0
    for i in range(1, n):  # acceleration limit forward, deceleration limit backward
        v[i] = min(v[i], math.sqrt(v[i - 1] ** 2 + 2 * a_max * h))
    for i in range(n - 2, -1, -1):
        v[i] = min(v[i], math.sqrt(v[i + 1] ** 2 + 2 * a_max * h))
    v_mid = np.maximum(0.5 * (v[1:] + v[:-1]), 1e-3)
    t = np.concatenate([[0.0], np.cumsum(h / v_mid)])
    m = max(2, int(math.ceil(t[-1] / dt)) + 1)
    tg = np.linspace(0.0, t[-1], m)
    x, y = np.interp(tg, t, q[:, 0]), np.interp(tg, t, q[:, 1])
    phi, vel = np.interp(tg, t, heading), np.interp(tg, t, v)
    states = np.stack([x / L, y / L, phi, vel / units.speed], 1)
    dtp = float(units.to_paper_time(tg[1] - tg[0]))
    controls = np.stack([np.diff(phi) / dtp, np.diff(states[:, 3]) / dtp], 1)
    return Plan(controls=controls, states=states, horizon=dtp * (m - 1), source="maze-path")


def to_target(states, target) -> np.ndarray:
    """The plan's path with the target appended: a fixed-time plan ends near the target, not on it
    (``w_T |x(T) - x_T|²`` is a soft terminal cost; ~0.05 paper units = 0.5 m for the shipped
    maze operator, more than δ = 0.3 m), so the robot drives the last short stretch straight."""
    xy = np.asarray(states, dtype=float)[:, :2]
    return np.vstack([xy, np.asarray(target, dtype=float)[None, :2]])


def _timed(xy, source: str, units, v0: float = 0.0) -> Plan:
    """The reference the robot tracks along the path ``xy`` (:func:`time_parameterize`), marked with
    the planner that made the path."""
    plan = time_parameterize(xy, units, v0=v0)
    plan.source = f"maze-path:{source}"
    return plan


def length(xy) -> float:
    return float(np.hypot(*np.diff(np.asarray(xy)[:, :2], axis=0).T).sum())


def remaining(route, pos) -> np.ndarray:
    """The part of a route after its point nearest to ``pos``, starting at ``pos``."""
    route = np.asarray(route)[:, :2]
    k = int(np.argmin(np.hypot(*(route - np.asarray(pos)[:2]).T)))
    return np.vstack([np.asarray(pos)[None, :2], route[min(k + 1, len(route) - 1) :]])


def path_limits(plan: Plan, units) -> tuple[float, float]:
    """Largest speed (m/s) and acceleration (m/s², along the path) of a reference."""
    v = plan.states[:, 3] * units.speed
    dt = float(units.to_si_time(plan.dt))
    return float(np.abs(v).max()), float(np.abs(np.diff(v) / dt).max())


class MazeOpenLoop:
    """Plan the maze path once from the task's start, time-parameterize it, track it."""

    name = "open-loop"

    def __init__(self, planner, units, task_view=None):
        self.planner, self.units = planner, units
        self.view = task_view or (lambda task: task)

    def reset(self, info):
        from nomj.sim.tracking import PlanTracker

        task = self.task = getattr(info, "task", info)  # a TaskInfo, or a bare task
        self.path = self.planner(self.view(task))
        self.plan = _timed(to_target(self.path.states, task.target), self.path.source, self.units)
        self.tracker = PlanTracker(self.plan, self.units)
        self._new = True
        self.crossings = int(wall_crossing(self.path.states, task.walls) is not None)

    def act(self, obs):
        from nomj.api.types import Action

        wheels, info = self.tracker.command(obs.t, obs.state_si)
        new, self._new = self._new, False
        # the episode records the reference the robot tracks (the path re-timed within its limits), so
        # that its plan gap is the tracking error: the path's own clock (T = 1) is not the robot's
        return Action(wheels, self.plan if new else None, new, {"ref": info["ref"].tolist()}, clip=True)


class MazeReplanner(MazeOpenLoop):
    """Closed loop: every ``replan_every`` (paper time) re-plan from the measured position with a
    free-start maze operator, re-time from the current speed, track the new reference. Counts the
    followed plans that cross a wall (``crossings``). With a ``fallback`` planner (controller
    ``no-mpc+nlp``), an operator plan that crosses a wall is re-solved by the NLP started on the
    shortest route through the maze (:meth:`~nomj.solvers.NLPSolver.maze_route_guess`), and the
    NLP's plan is used when it crosses none (``fallbacks`` counts the calls)."""

    name = "no-mpc"

    #: within this distance of the target (paper units, 1.2 m), with a straight line of sight that
    #: clears every wall by the robot's radius, drive straight at it instead of replanning: the
    #: maze operators' fixed-time plans from near the goal loop back and forth before arriving
    #: (docs/results.md, The maze replanner's terminal radius)
    terminal_radius = 0.12

    #: keep the remaining route unless the new plan's path is shorter by more than this fraction:
    #: re-planned from each new position, the shipped operator switched between routes and the robot
    #: dithered (docs/results.md, The maze replanner's route switching)
    switch_margin = 0.05

    def __init__(
        self, planner, units, replan_every: float = 0.04, task_view=None, fallback=None, keep_better: bool = True
    ):
        super().__init__(planner, units, task_view)
        self.replan_every, self.fallback, self.keep_better = replan_every, fallback, keep_better

    def _line_of_sight(self, p, q) -> bool:
        from nomj.sim.scene import ROBOT_RADIUS

        r = ROBOT_RADIUS / self.units.length
        return not any(segment_hits_box(p, q, w.as_tuple(), eps=-r) for w in self.task.walls)

    def reset(self, info):
        self.task = getattr(info, "task", info)  # a TaskInfo, or a bare task
        self.tracker, self.next_replan, self.crossings, self.replans, self.fallbacks = None, 0.0, 0, 0, 0
        self.kept, self._route = 0, None

    def act(self, obs):
        import dataclasses

        from nomj.api.types import Action
        from nomj.sim.tracking import PlanTracker

        replanned = new_plan = False  # asked the planner / follows a new reference
        if self.tracker is None or obs.t >= self.next_replan - 1e-9:
            pos = np.array([float(obs.state[0]), float(obs.state[1])])
            goal = np.asarray(self.task.target, dtype=float)[:2]
            if np.hypot(*(goal - pos)) < self.terminal_radius and self._line_of_sight(pos, goal):
                path = Plan(controls=np.zeros((1, 2)), states=np.stack([pos, goal]), horizon=1.0, source="straight")
            else:
                here = self.view(dataclasses.replace(self.task, x0=tuple(pos)))
                path = self.planner(here)
                if self.fallback is not None and wall_crossing(path.states, self.task.walls) is not None:
                    solver = getattr(self.fallback, "solver", None)  # the NLP from a route through the maze
                    safer = solver.solve_multistart(here, k=2) if solver is not None else self.fallback(here)
                    self.fallbacks += 1
                    if wall_crossing(safer.states, self.task.walls) is None:
                        path = safer
            xy = to_target(path.states, self.task.target)
            keep = False
            if self.keep_better and getattr(self, "_route", None) is not None and path.source != "straight":
                rest = remaining(self._route, pos)
                # a clear remaining route is kept unless the new one is clear too and shorter by the
                # margin: a new plan through a wall never replaces a clear route, however short it is
                keep = wall_crossing(rest, self.task.walls) is None and (
                    wall_crossing(xy, self.task.walls) is not None
                    or length(rest) <= (1.0 + self.switch_margin) * length(xy)
                )
            if keep:
                # the route kept is followed on its own timing: re-timed from the measured position
                # and speed at every replan, its reference restarted beside the robot each 0.8 s, and
                # a robot facing away from the route never turned onto it (docs/results.md, The maze
                # replanner's kept route)
                self.kept += 1
            else:
                self.crossings += int(wall_crossing(xy, self.task.walls) is not None)
                self._route = xy
                v0 = max(0.0, float(obs.state_si[3]))
                self.plan = _timed(xy, path.source, self.units, v0=v0)
                self.tracker = PlanTracker(self.plan, self.units, t0=obs.t)
                self.path, new_plan = path, True
            replanned = True
            self.replans += 1
            self.next_replan = obs.t + float(self.units.to_si_time(self.replan_every))
        wheels, info = self.tracker.command(obs.t, obs.state_si)
        return Action(wheels, self.plan if new_plan else None, replanned, {"ref": info["ref"].tolist()}, clip=True)
