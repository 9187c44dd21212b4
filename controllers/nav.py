"""Navigation MPC: a receding-horizon local problem on a global route, NLP or operator inside.

Every ``replan_s`` the controller poses :mod:`nomj.problems.navigation`'s local problem — the route
ahead, the walls near the robot and the pedestrians it senses (velocities estimated from their
tracks, :class:`~nomj.controllers.mpc.PedestrianTracks`), in its own frame — and asks its planner
for the horizon's controls. The global route is the walls-only shortest path on the known map
(:func:`nomj.problems.paths.shortest_path`, kept ``route_clearance`` from the walls), re-planned
from the robot every ``route_replan_s`` or when the robot is ``route_tolerance`` off it; people are
the local problem's business. The plan the controller follows is the cheapest, under the
problem's cost J, of the planner's plan, the previous plan shifted by the elapsed time, pure
pursuits of the route and of the route shifted to either side (:func:`nomj.problems.navigation.route_guesses`) and
a brake to rest (the standard shifted-candidate argument: a replan never makes the followed plan worse
under the current view), tracked by nomj's plan tracker.

* :class:`NavMPC` — any planner ``planner(task, warm_start=None) -> Plan`` of the local problem (a
  user's, through :func:`nomj.api.nav_mpc`);
* the builtins ``nav-nlp-mpc`` (the NLP, :class:`nomj.solvers.NavNLPSolver`, warm-started from the
  shifted plan) and ``nav-no-mpc`` (the operator trained on the same J, :class:`NavOperatorPlanner`).
"""

from __future__ import annotations

import math

import numpy as np

from nomj.api.types import Action, Observation, TaskInfo
from nomj.plan import Plan
from nomj.problems.navigation import NavConfig, NavigationProblem, local_instance, plan_to_map, route_window
from nomj.sim.tracking import PlanTracker, TrackingGains
from nomj.units import DEFAULT_UNITS, Units

#: the navigation family every navigation MPC plans in (nomj.problems.registry)
NAV_FAMILY = "nav-v1"


def nav_problem(family: str = NAV_FAMILY) -> NavigationProblem:
    from nomj.problems import make

    return make(family)


class NavMPC:
    """Receding-horizon navigation with a planner of the local problem (module docstring).

    Args:
        planner: ``planner(task: NavTask, warm_start: Plan | None) -> Plan`` (or ``planner(task)``) in the
            task's frame and units (robot frame, SI; controls ``(N, 2)`` of ``(ω, a)``). Its ``problem`` attribute, when
            it has one, scores the candidates; else the family's.
        units: the paper-to-SI mapping.
        replan_s: seconds between replans.
        v_ref: the speed reference, m/s.
        route_clearance: the global route's berth from the walls, paper units (0.35 m).
        route_replan_s: seconds between route re-plans.
        route_tolerance: a robot this far off the route (paper units) gets a new one at once.
        candidates: follow the cheapest of the plan, the shifted plan and a brake (else the plan).
        gains: tracking gains.
    """

    name = "nav-mpc"

    def __init__(
        self,
        planner,
        units: Units = DEFAULT_UNITS,
        replan_s: float = 0.1,
        v_ref: float = 1.2,
        route_clearance: float = 0.035,
        route_replan_s: float = 1.0,
        route_tolerance: float = 0.05,
        candidates: bool = True,
        gains: TrackingGains = TrackingGains(),
    ):
        for name, v in (("replan_s", replan_s), ("v_ref", v_ref), ("route_replan_s", route_replan_s)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name}: must be a finite number > 0, got {v!r}")
        if not callable(planner):
            raise ValueError(
                f"planner: must be callable as planner(task, warm_start=None), got {type(planner).__name__}"
            )
        self.planner, self.units = planner, units
        self._warm = _takes_warm_start(planner)
        self.problem = getattr(planner, "problem", None) or nav_problem()
        self.config: NavConfig = self.problem.config
        self.replan_s, self.v_ref = float(replan_s), float(v_ref)
        self.route_clearance, self.route_replan_s = float(route_clearance), float(route_replan_s)
        self.route_tolerance, self.candidates, self.gains = float(route_tolerance), bool(candidates), gains

    def reset(self, info: TaskInfo) -> None:
        self.info = info
        self.walls = [w.as_tuple() for w in info.walls]
        self.target = np.asarray(info.target[:2], dtype=float)
        self.tracks = NavTracks(info.units)
        self.tracks.smoothing = self.track_smoothing
        self.units = info.units
        self.route, self._route_t = None, -math.inf
        self.plan: Plan | None = None
        self.tracker: PlanTracker | None = None
        self._u = None  # the followed plan's controls, SI
        self._t0 = 0.0
        self._next = 0.0
        self.kept = self.brakes = self.failures = 0
        self._progress: list = []
        self.berth = self.config.ped_margin

    # ---- the route ---------------------------------------------------------------------------
    def _update_route(self, t: float, p: np.ndarray) -> None:
        from nomj.problems.paths import shortest_path

        stale = self.route is None or t - self._route_t >= self.route_replan_s
        # near the target the route starts from the robot at every replan: a route of a second ago,
        # passed beside, led the plans past the target on its straight extension (its contouring error
        # measured from a line the robot had left), and the robot orbited the success radius
        stale = stale or math.hypot(*(self.target - p)) * self.units.length < self.approach_within
        if not stale:
            a, b = self.route[:-1], self.route[1:]
            seg = b - a
            l2 = np.maximum((seg**2).sum(1), 1e-18)
            s = np.clip(((p - a) * seg).sum(1) / l2, 0.0, 1.0)
            off = float(np.min(np.hypot(*(a + s[:, None] * seg - p).T)))
            stale = off > self.route_tolerance
        if stale:
            self.route = shortest_path(p, self.target, self.walls, self.route_clearance, bounds=(-0.5, 1.5))
            self._route_t = t

    # ---- candidates ----------------------------------------------------------------------------
    def _brake(self, task) -> np.ndarray:
        c = self.config
        u = np.zeros((c.n_steps, 2))
        v = float(task.x0[3])
        for k in range(c.n_steps):
            a = -np.sign(v) * min(c.accel_max, abs(v) / c.dt)
            u[k, 1] = a
            v += a * c.dt
        return u

    def _replan(self, obs: Observation, bumps) -> dict:
        c = self.config
        p = np.asarray(obs.state[:2], dtype=float)
        self._update_route(obs.t, p)
        shifted, u_prev = None, (0.0, 0.0)
        if self._u is not None:
            m = int(round((obs.t - self._t0) / c.dt))
            u_prev = tuple(self._u[min(max(m - 1, 0), c.n_steps - 1)])
            m = min(m, c.n_steps)
            shifted = np.concatenate([self._u[m:], np.zeros((m, 2))])
        L, T = self.units.length, self.units.time
        state = np.array(obs.state, dtype=float)
        if self.tracker is not None:  # the speed is the servo's state: plan from the one commanded
            v_plan = self.tracker.reference(obs.t)[0][3] / self.units.speed
            if abs(v_plan - state[3]) * self.units.speed < self.speed_trust:
                state[3] = v_plan
        left = route_window(self.route, p, c, L)[1]
        self._progress.append((obs.t, left))
        while self._progress and self._progress[0][0] < obs.t - self.stall_s:
            self._progress.pop(0)
        stalled = obs.t >= self.stall_s and self._progress[0][1] - left < self.stall_progress and bumps
        step = self.berth_rate * self.replan_s
        self.berth = max(0.0, self.berth - step) if stalled else min(c.ped_margin, self.berth + step)
        # the target is where the robot stops: within the window the route ends there (the task's goal), and
        # the speed reference falls with the route left (passing through the target, plans near a wall
        # behind it found standing cheaper than driving into it, short of the target)
        v_ref = min(self.v_ref, max(self.approach_speed, self.approach_gain * left))
        v_ref = min(v_ref, self._turnable_speed(state, left))
        task = local_instance(c, state, self.route, self.walls, bumps, u_prev, v_ref, L, T, berth=self.berth)
        warm = None
        if shifted is not None:
            warm = Plan(shifted, self.problem.rollout_plan(task, shifted), c.horizon, source="shifted")
        try:
            plan = self.planner(task, warm_start=warm) if self._warm else self.planner(task)
            u = np.asarray(plan.controls, dtype=float).reshape(c.n_steps, 2)
            ok = bool(getattr(plan, "success", True)) and bool(np.all(np.isfinite(u)))
        except Exception as exc:  # noqa: BLE001 - a user's planner: its failure is a failed plan, recorded
            u, ok, plan = None, False, None
            info_exc = f"{type(exc).__name__}: {exc}"
        else:
            info_exc = None
        info: dict = {}
        options = [u] if ok else []
        names = ["plan"] if ok else []
        if not ok:
            self.failures += 1
            info["planner_failed"] = info_exc or getattr(plan, "status", "non-finite plan")
        if self.candidates or not ok:
            from nomj.problems.navigation import GUESS_OFFSETS, route_guesses

            if shifted is not None:
                options.append(shifted), names.append("shifted")
            options.extend(route_guesses(self.problem, task))
            names.extend(f"route{o:+.1f}" if o else "route" for o in GUESS_OFFSETS)
            options.append(self._brake(task)), names.append("brake")
        if len(options) > 1:
            u_lim = np.array([c.omega_max, c.accel_max])
            options = [np.clip(o, -u_lim, u_lim) for o in options]
            costs = self.problem.costs(task, options)
            c_ = self.problem.config
            xs = self.problem.dynamics.fast_rollout(
                np.repeat(np.asarray(task.x0, dtype=float)[None], len(options), 0), np.stack(options), c_.dt
            )[..., :2]  # the options' positions, one batched rollout
            gaps = pedestrian_gaps(self.problem, task, xs, self.clearance_within)
            walls = wall_gaps(self.problem, task, xs, self.clearance_within)
            clear = [i for i in range(len(options)) if gaps[i] >= self.clearance and walls[i] >= self.wall_clearance]
            k = min(clear or range(len(options)), key=lambda i: costs[i])
            if not clear:  # none keeps both: J weighs them all (its contact zones first)
                info["clear"] = False
            info["followed"] = names[k]
            info["J"] = float(costs[k])
            self.kept += names[k] == "shifted"
            self.brakes += names[k] == "brake"
            u = options[k]
        else:
            info["J"] = float(getattr(plan, "cost", float("nan")))
        states = self.problem.rollout_plan(task, u)
        pose = tuple(float(v) for v in obs.state[:3])
        states_map, controls_map = plan_to_map(states, u, pose, self.units)
        self.plan = Plan(controls_map, states_map, c.horizon / T, source=getattr(plan, "source", "") or "nav")
        self._u, self._t0 = u, obs.t
        self.tracker = PlanTracker(self.plan, self.units, self.gains, t0=obs.t)
        self.last_task = task
        if self.berth < c.ped_margin:
            info["berth"] = round(self.berth, 3)
        return info

    #: a candidate is clear when its predicted robot disc keeps ``clearance`` m from every sensed walker's
    #: disc (as predicted, constant velocity) over its first ``clearance_within`` s; the cheapest clear
    #: one is followed, else the cheapest: J's berth is a penalty a plan may trade, the clearance a
    #: constraint (the operator's plans passed walkers closer than the NLP's, and under the
    #: stress tier's delays and weak servos they touched them: docs/results.md, The navigation MPC)
    clearance, clearance_within = 0.1, 2.0
    #: ... and its disc keeps this from every wall (a candidate clear of the walkers but into a wall is
    #: not clear: squeezed between two walkers and a wall, the widest walker gap drove into the wall)
    wall_clearance = 0.02
    #: the plan starts from the previous plan's speed when the measured one is within this of it, m/s:
    #: planned from the measured speed, every replan restarted the ramp from a servo that lags its
    #: command, and the robot crept at half its reference. 0.3 until the casters were sprung
    #: (scenes/robot.xml: the base had hopped, its measured speed swinging by 0.5 m/s); since, on the
    #: selection seeds (450 episodes) 0.3, 0.5 and 1.0 differ only under the stress tier's weak servos,
    #: 89 %, 93 % and 94 % of its 90 (docs/results.md, The robot no longer hops)
    speed_trust = 1.0
    #: the weight of the newest finite difference in a pedestrian's velocity estimate (:class:`NavTracks`;
    #: NO-MPC's tracks keep 0.25)
    track_smoothing = 0.5
    #: the frozen robot (walkers who wait for the robot, a robot that waits for them): when the route
    #: left shrank by less than ``stall_progress`` m over ``stall_s`` s with people in view, the berth
    #: asked of the plan narrows at ``berth_rate`` m/s (down to 0: the contact zone stays), and widens
    #: back at the same rate once the robot moves on
    stall_s, stall_progress, berth_rate = 3.0, 0.3, 0.1
    #: near the target the speed reference is ``approach_gain`` x the route left (1/s), at least
    #: ``approach_speed`` (m/s): the success radius (0.3 m) is reached at speed
    approach_gain, approach_speed = 1.0, 0.4
    #: ... and at most the speed at which the robot's turning circle still reaches the target
    #: (:meth:`_turnable_speed`): ``approach_turn`` x the turn-rate bound over the curvature of the arc
    #: to it, down to ``approach_crawl`` m/s, within ``approach_within`` m of it in sight
    approach_turn, approach_crawl, approach_within = 0.5, 0.1, 1.5

    def _turnable_speed(self, state, left: float) -> float:
        """The speed at which the robot can still turn into the target: the circle tangent to its heading
        through the target (distance d, bearing e) has curvature κ = 2 sin|e| / d (pure pursuit's arc; 2/d
        for a target behind), and a unicycle at speed v turning at ω follows κ = ω/v, so the reference is
        at most ``approach_turn`` ω_max / κ. Without it the robot orbited the target: it arrived off the
        route (having passed a walker), its target 60-90° to the side and 0.3-0.6 m away, and the
        approach speed's floor (0.4 m/s at the turn-rate bound's half: a 0.4 m radius) kept it on a circle
        around the success radius for seconds (office-v1 selection seeds 4002, 4010, 4013: 4-7 s from
        1 m to the target, against the NLP's 0.6-0.7 s on its own way in). Only with the target in sight:
        its route ``left`` (m) within 20 % (+0.1 m) of the straight distance, else a wall stands between
        and the bearing says nothing."""
        L = self.units.length
        dx, dy = (self.target - np.asarray(state[:2], dtype=float)) * L
        d = math.hypot(dx, dy)
        if d > self.approach_within or left > 1.2 * d + 0.1 or d < 1e-9:
            return math.inf
        e = (math.atan2(dy, dx) - float(state[2]) + math.pi) % (2 * math.pi) - math.pi
        kappa = (2.0 if abs(e) > math.pi / 2 else 2.0 * abs(math.sin(e))) / d
        if kappa < 1e-9:
            return math.inf
        return max(self.approach_crawl, self.approach_turn * self.config.omega_max / kappa)

    def command(self, obs: Observation) -> np.ndarray:
        """Wheel speeds: the Kanayama law of nomj's tracker (:class:`~nomj.sim.tracking.PlanTracker`) with
        the speed feed-forward read one control period ahead (the speed the servo should reach by then)."""
        from nomj.sim.tracking import diff_drive_ik

        ref, omega_r = self.tracker.reference(obs.t)
        v_ff = self.tracker.reference(obs.t + self.info.control_dt)[0][3]
        x, y, phi = (float(v) for v in obs.state_si[:3])
        dx, dy = ref[0] - x, ref[1] - y
        cs, sn = math.cos(phi), math.sin(phi)
        e_x, e_y = cs * dx + sn * dy, -sn * dx + cs * dy
        e_phi = (ref[2] - phi + math.pi) % (2 * math.pi) - math.pi
        g = self.gains
        v = v_ff * math.cos(e_phi) + g.k_x * e_x
        omega = omega_r + ref[3] * (g.k_y * e_y + g.k_phi * math.sin(e_phi))
        if abs(ref[3]) < 1e-3:
            omega = omega_r + g.k_phi * e_phi
        return diff_drive_ik(v, omega, self.info.robot.wheel_radius_m, self.info.robot.half_track_m)

    def act(self, obs: Observation) -> Action:
        bumps = self.tracks.update(obs.t, obs.bumps)
        info: dict = {}
        replanned = False
        if self.tracker is None or obs.t >= self._next - 1e-9:
            info = self._replan(obs, bumps)
            replanned = True
            self._next = obs.t + self.replan_s
        return Action(self.command(obs), self.plan, replanned, info, clip=True)


def pedestrian_gaps(problem, task, xs, within: float) -> list[float]:
    """Per option (its positions ``xs[k]`` ``(N+1, 2)`` on the grid), the smallest gap (m) between the
    robot's disc along it and the task's pedestrians' discs where the problem predicts them
    (``c + v τ tanh(t/τ)``), over the first ``within`` s; inf without pedestrians."""
    if not task.bumps:
        return [math.inf] * len(xs)
    c = problem.config
    t = np.arange(xs.shape[1]) * c.dt
    xs, t = xs[:, t <= within + 1e-9], t[t <= within + 1e-9]
    shift = c.prediction_horizon * np.tanh(t / c.prediction_horizon)
    centre = np.array([b.center for b in task.bumps])  # (M, 2)
    vel = np.array([b.velocity or (0.0, 0.0) for b in task.bumps])
    pos = centre[None] + shift[:, None, None] * vel[None]  # (T, M, 2)
    d = np.hypot(xs[:, :, None, 0] - pos[None, ..., 0], xs[:, :, None, 1] - pos[None, ..., 1])  # (K, T, M)
    radii = np.array([b.disc_radius for b in task.bumps]) + c.robot_radius
    return (d - radii).min(axis=(1, 2)).tolist()


def wall_gaps(problem, task, xs, within: float) -> list[float]:
    """Per option (positions ``xs[k]``), the smallest gap (m) between the robot's disc along it and the
    task's walls over the first ``within`` s; inf without walls."""
    if not task.boxes:
        return [math.inf] * len(xs)
    c = problem.config
    t = np.arange(xs.shape[1]) * c.dt
    xs = xs[:, t <= within + 1e-9]
    cs, sn = math.cos(task.heading), math.sin(task.heading)
    qx, qy = cs * xs[..., 0] - sn * xs[..., 1], sn * xs[..., 0] + cs * xs[..., 1]  # the map's axes
    b = np.array(task.boxes)  # (W, 4)
    dx = np.maximum(np.maximum(b[:, 0] - qx[..., None], qx[..., None] - b[:, 1]), 0.0)
    dy = np.maximum(np.maximum(b[:, 2] - qy[..., None], qy[..., None] - b[:, 3]), 0.0)
    return (np.hypot(dx, dy).min(axis=(1, 2)) - c.robot_radius).tolist()


def _takes_warm_start(planner) -> bool:
    """Whether ``planner`` takes ``warm_start=`` (a planner ``planner(task)`` is called without it)."""
    import inspect

    try:
        params = inspect.signature(planner).parameters.values()
    except (TypeError, ValueError):
        return True
    return any(p.name == "warm_start" or p.kind is inspect.Parameter.VAR_KEYWORD for p in params)


class NavTracks:
    """Tracks of the sensed pedestrians (never the truth): their velocities, and their coasting.

    Each observation's pedestrians are matched to the tracks by nearest neighbour within ``gate``
    (paper units per step, as NO-MPC's :class:`~nomj.controllers.mpc.PedestrianTracks`); a matched
    one's velocity is the exponential average of its finite differences (``smoothing``, the newest
    one's weight), except that a track's first difference is its estimate outright (a walker met
    head-on at the sensing radius is within reach in under a second; averaged in from rest its
    estimate lagged by 0.2 s, which turned a plan from one side of it to the other). A track not
    matched stays for ``memory_s`` seconds, coasting at its velocity: a detection that drops out
    (the stress tier's 30 %) otherwise took a standing walker out of every other replan, and the
    plans alternated between driving at it and round it until the robot touched it
    (docs/results.md, The navigation MPC).
    """

    gate = 0.04
    smoothing = 0.5
    memory_s = 1.0

    def __init__(self, units: Units = DEFAULT_UNITS):
        self.units = units
        self._t: float | None = None
        self._tracks: list[tuple[object, np.ndarray, np.ndarray | None, float]] = []  # (bump, centre, v, seen)

    def update(self, t: float, bumps) -> tuple:
        import dataclasses

        dt = float(self.units.to_paper_time(t - self._t)) if self._t is not None else 0.0
        old, used, tracks = self._tracks, set(), []
        for b in bumps:
            c = np.asarray(b.center, dtype=float)
            v = None
            if old and dt > 0:
                d = [np.hypot(*(c - oc)) if k not in used else np.inf for k, (_, oc, _, _) in enumerate(old)]
                k = int(np.argmin(d))
                if d[k] <= self.gate:
                    used.add(k)
                    _, oc, ov, _ = old[k]
                    fd = (c - oc) / dt
                    v = fd if ov is None else (1 - self.smoothing) * ov + self.smoothing * fd
            tracks.append((b, c, v, t))
        for k, (b, c, v, seen) in enumerate(old):  # not sensed now: coasting, for memory_s
            if k not in used and t - seen <= self.memory_s:
                tracks.append((b, c + (v if v is not None else 0.0) * dt, v, seen))
        self._t, self._tracks = t, tracks
        out = []
        for b, c, v, _ in tracks:
            vel = (0.0, 0.0) if v is None else (float(v[0]), float(v[1]))
            out.append(dataclasses.replace(b, center=(float(c[0]), float(c[1])), velocity=vel))
        return tuple(out)


class NavNLPPlanner:
    """The navigation NLP as a planner (:class:`nomj.solvers.NavNLPSolver`, the process's shared one:
    :func:`~nomj.solvers.shared_nav_solver`): warm-started from the shifted plan, from the route guess
    when there is none or the warm start's solve fails.

    With a pedestrian near, a second start from the route guess of the other side is solved too and
    the cheaper plan kept (two local minima, one per side: T-MPC++'s parallel planners, one per
    homotopy class). ``parallel`` (default): the second start runs on a second thread, on its own
    instance of the NLPs, while the first solves — casadi releases the GIL in IPOPT, so on two cores
    the replan takes the longer of the two solves, not their sum; the work counted
    (``--compute modelled``) is both. The other side is the one opposite the first start's initial
    point (the shifted plan, or the cheapest route guess); until this change (2026-12-24) it was opposite the first
    solve's solution, which the second start had to wait for: on the 50 instances of 10-12 walkers of
    ``nomj bench nav`` the plans are the same, to the bit."""

    def __init__(
        self, problem: NavigationProblem | None = None, solver: str = "ipopt", max_iter: int = 50, parallel: bool = True
    ):
        from nomj.solvers import shared_nav_solver

        self.problem = problem or nav_problem()
        self.solver = shared_nav_solver(self.problem, solver, max_iter=max_iter)
        self._second_key = (solver, max_iter)
        self.parallel = bool(parallel)
        if self.parallel:  # built now, not inside the first replan with a walker near (~3 s of NLP builds)
            self._second()

    def _second(self):
        from nomj.solvers import shared_nav_solver

        solver, max_iter = self._second_key
        return shared_nav_solver(self.problem, solver, max_iter=max_iter, slot=1)

    def __call__(self, task, warm_start: Plan | None = None) -> Plan:
        from nomj.problems.navigation import route_guesses
        from nomj.sim.guard import user_interrupted, user_interrupts

        # the initial point: the shifted plan or a route guess, whichever J prefers (warm-started from a
        # plan that stands still, IPOPT stayed in its local minimum while a route guess led out of it)
        guesses = route_guesses(self.problem, task)
        costs = list(self.problem.costs(task, guesses))
        if warm_start is not None:
            j_warm = self.problem.costs(task, [warm_start.controls])[0]
            if j_warm > min(costs):
                warm_start = None
        k = int(np.argmin(costs))
        # a pedestrian near: which way round is a choice between local minima, and the warm start keeps to
        # the side it was on (a walker met head-on, IPOPT crossed in front of it): a second solve from the
        # route guess of the other side, the cheaper kept
        near = any(math.hypot(*b.center) < self.second_start_m for b in task.bumps)
        second = None
        if near:
            start = warm_start.states if warm_start is not None else self.problem.rollout_plan(task, guesses[k])
            k2 = self._other_side(task, guesses, costs, k, float(np.mean(start[:, 1])))
            if self.parallel:
                second = _pool().submit(self._second().solve_from, task, guesses[k2], False)
        if warm_start is not None:
            plan = self.solver.solve(task, warm_start)
        else:  # the cheapest route guess (the guesses are rolled once a replan)
            plan = self.solver.solve_from(task, guesses[k])
        if second is not None:
            with user_interrupts():  # a Ctrl-C while waiting stops the command, as one inside a solve does
                try:
                    other = second.result()
                except KeyboardInterrupt:
                    if user_interrupted():
                        raise
                    raise RuntimeError("the second start's solve was interrupted") from None
            self.solver.count(task, other)
        elif near or not plan.success:
            if not near:  # no side to prefer: the cheapest other guess
                k2 = self._other_side(task, guesses, costs, k, 0.0)
            other = self.solver.solve_from(task, guesses[k2])
        else:
            return plan
        if other.success and (not plan.success or other.cost < plan.cost):
            plan = other
        return plan

    def _other_side(self, task, guesses, costs, k: int, side: float) -> int:
        """The route guess (not ``k``) farthest to the other side of ``side`` (a mean lateral offset, m),
        or the cheapest other one when ``side`` is 0."""
        others = [i for i in range(len(guesses)) if i != k]
        if not side:
            return min(others, key=lambda i: costs[i])
        return min(others, key=lambda i: np.mean(self.problem.rollout_plan(task, guesses[i])[:, 1]) * np.sign(side))

    #: a second solve when a pedestrian is within this of the robot, m (:meth:`__call__`)
    second_start_m = 3.0


_POOL: list = [None, None]  # (the process id it was made in, the executor): a forked worker makes its own


def _pool():
    """The one-thread executor of :class:`NavNLPPlanner`'s second starts (made on first use, per process)."""
    import os
    from concurrent.futures import ThreadPoolExecutor

    if _POOL[1] is None or _POOL[0] != os.getpid():
        _POOL[0], _POOL[1] = os.getpid(), ThreadPoolExecutor(1, thread_name_prefix="nomj-nlp-second-start")
    return _POOL[1]


def mirror_task(task):
    """The local problem reflected about the robot's heading line, in the map's axes: ``y → −y`` and
    ``heading → −heading``, so that the robot frame is mirrored with it (route, pedestrians and their
    velocities ``y → −y``, the walls' boxes ``[x_l, x_r, −y_t, −y_b]``, the previous turn rate
    ``ω → −ω``). The unicycle and J are symmetric under it: controls ``(ω, a)`` on the task cost what
    ``(−ω, a)`` cost on its mirror image, to the last bit (tests/test_navigation.py)."""
    import copy

    from nomj.problems.tasks import Bump

    def flip(b):
        v = None if b.velocity is None else (b.velocity[0], -b.velocity[1])
        return Bump((b.center[0], -b.center[1]), b.sigma, b.height, v)

    # the task's fields were checked when it was made, and their mirror images are of the same form:
    # not checked again (a replan's budget is a millisecond; dataclasses.replace re-ran the checks, 0.1 ms)
    out = copy.copy(task)
    for name, value in (
        ("heading", -task.heading),
        ("route", tuple((x, -y) for x, y in task.route)),
        ("boxes", tuple((b[0], b[1], -b[3], -b[2]) for b in task.boxes)),
        ("bumps", tuple(flip(b) for b in task.bumps)),
        ("u_prev", (-task.u_prev[0], task.u_prev[1])),
    ):
        object.__setattr__(out, name, value)
    return out


#: controls of a mirrored task -> the task's own (``ω → −ω``): :func:`mirror_task`
MIRROR_CONTROLS = np.array([-1.0, 1.0])


def mirror_arrays(env: dict) -> dict:
    """The problem's batch of :func:`mirror_task`'s image, from the task's own batch: ``y → −y`` in the
    route, the walkers' centres and velocities and the frame's sine, the boxes ``[x_l, x_r, −y_t, −y_b]``,
    ``ω → −ω`` in the previous control and in the route pursuit's prior. The replan's fast path (0.01 ms
    against 0.08 for the image's batch built anew); equal to that batch to 4e-15 (the prior's
    rounding), tests/test_navigation.py."""
    fy = np.array([1.0, -1.0])
    box = env["box"]
    return {
        **env,
        "u_prev": env["u_prev"] * MIRROR_CONTROLS,
        "rot": env["rot"] * fy,
        "route": env["route"] * fy,
        "ped_c": env["ped_c"] * fy,
        "ped_v": env["ped_v"] * fy,
        "box": np.stack([box[..., 0], box[..., 1], -box[..., 3], -box[..., 2]], -1),
        "guess": env["guess"] * MIRROR_CONTROLS,
    }


class NavOperatorPlanner:
    """A trained operator of the navigation problem as a planner: the paper's amortization, on the
    navigation formulation. ``warm_start`` is not used: the operator maps the instance to its
    controls; the controller's shifted candidate is its memory.

    ``augment`` (default): the operator also plans the instance's mirror image (:func:`mirror_task`,
    the problem's one symmetry), and the cheaper of the two plans under J is the planner's — the
    instance augmentation of amortized solvers (POMO, Kwon et al. 2020, over its problems' symmetries):
    a second forward pass, no solver, nothing learned from one. On the 500 views of ``nomj bench nav``
    it takes the median J ratio to the NLP from 1.036 to 1.029 with the seventh ``nav-v1.pt`` (three
    rounds of its own episodes' views), 1.040 to 1.035 with the sixth (the bench's views recorded with
    the final approach), 1.077 to 1.062 with the fifth, 1.218 to 1.166 with the fourth (on the hopping
    robot's views, 1.112 to 1.086), for a second forward pass a call. Where the NLP's two starts choose
    a side of a walker, the two passes do too. ``nomj train --mirror`` trains for this pick (each task's
    loss the cheaper of the two passes); its run was not shipped (docs/results.md, The NLP on 90
    episodes a suite).

    An operator of ``H`` hypotheses (:class:`nomj.operators.NavOperator`'s ``hypotheses``) gives ``H``
    plans a pass, ``2H`` with the image's, and the cheapest under J is followed: the pick it was trained
    for (:func:`nomj.training.hypotheses_costs`)."""

    def __init__(self, problem: NavigationProblem, operator, fast: bool = True, augment: bool = True):
        import torch

        from nomj.fastpath import NumpyNavOperator

        self.problem, self.operator = problem, operator.eval()
        self._torch = torch
        #: the numpy forward pass (:class:`nomj.fastpath.NumpyNavOperator`; ``nomj bench nav`` times both)
        self.fast = NumpyNavOperator(operator) if fast else None
        self.augment = bool(augment)

    @classmethod
    def from_checkpoint(cls, path, fast: bool = True, augment: bool = True) -> NavOperatorPlanner:
        from nomj.training import load_checkpoint

        problem, operator, _, _ = load_checkpoint(path)
        return cls(problem, operator, fast, augment)

    @classmethod
    def shipped(cls, family: str = NAV_FAMILY) -> NavOperatorPlanner:
        """The operator nomj ships for ``family`` (loaded once per process)."""
        return _shipped_planner(family)

    def _forward(self, tok, mask, glob) -> np.ndarray:
        """Every hypothesis's controls ``(B, H, N, nu)`` of a batch's features (the numpy pass's batch-1
        plans are bitwise those of its batch-1 form before it took batches)."""
        if self.fast is not None:
            return self.fast.plans(tok, mask, glob).astype(float)
        torch = self._torch
        with torch.inference_mode():
            u = self.operator.forward_all(torch.from_numpy(tok), torch.from_numpy(mask), torch.from_numpy(glob))
        u = u.numpy().astype(float)
        return u if u.ndim == 4 else u[:, None]

    def __call__(self, task, warm_start: Plan | None = None) -> Plan:
        import time

        from nomj.compute import count

        t0 = time.perf_counter()
        env = own = self.problem.arrays([task])  # the replan's batch (kept: the candidates' costs read it)
        if self.augment:  # the mirror image's batch beside it, not kept in its place
            mirrored = mirror_arrays(own)
            env = {k: np.concatenate([v, mirrored[k]]) for k, v in own.items()}
        tok, mask, glob = (a.astype(np.float32) for a in self.problem.features(env))
        n = len(tok)
        # batch-1 passes: one batch of both is 0.17 ms faster (0.67 against 0.85 ms, measured), but its
        # float32 rounding is not the batch-1 pass's, and it is not the work the compute model was fitted on
        us = np.concatenate([self._forward(tok[i : i + 1], mask[i : i + 1], glob[i : i + 1]) for i in range(n)])
        count("forward_passes", n)
        count("forward_rows", n)
        count("forward_tokens", int(mask.sum()))
        if self.augment:
            us[1] = us[1] * MIRROR_CONTROLS  # the mirror image's plans, mirrored back onto the task
        us = us.reshape(-1, *us.shape[2:])
        u = us[0]
        if len(us) > 1:  # every plan on the task itself; the cheapest is followed
            each = {k: np.repeat(v, len(us), 0) for k, v in own.items()}
            u = us[int(np.argmin(self.problem.cost(each, us)))]
        states = self.problem.rollout_plan(task, u)
        return Plan(u, states, self.problem.config.horizon, source="operator", wall_s=time.perf_counter() - t0)


def _load_shipped(family: str) -> NavOperatorPlanner:
    from nomj.checkpoint_arrays import shipped_checkpoint

    return NavOperatorPlanner.from_checkpoint(shipped_checkpoint(family))


_SHIPPED: dict[str, NavOperatorPlanner] = {}


def _shipped_planner(family: str) -> NavOperatorPlanner:
    if family not in _SHIPPED:
        _SHIPPED[family] = _load_shipped(family)
    return _SHIPPED[family]
