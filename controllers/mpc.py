"""MPC controllers for the delivery task (paper Algorithm ``mpc_inference``), NO or NLP inside.

Every ``replan_every`` (paper time; the paper's Δt = 0.04) — and, with ``replan_on_detection``,
whenever the visible pedestrians change — the controller rebuilds ``B_k`` from the known walls
and the pedestrians it senses (optionally remembered, ``pedestrian_memory``), asks its planner for
``(u_k(t), T_k)`` from the current state and tracks the plan until the next replan.

* :class:`NOMPC` — the planner is a learned operator (one forward pass per replan);
* :class:`NLPMPC` — the planner is the casadi NLP of the same free-time problem, warm-started from
  the previous solution shifted by the elapsed time, re-solved from cold starts when it falls short.

``keep_better`` follows the lower-cost of the new plan and the previous plan's tail under the
current view (the standard shifted-candidate argument: a replan never makes the plan worse unless
something new is seen). Why each rule exists, with its measurements: docs/results.md, "Design
measurements of the MPC controllers".
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from nomj.api.types import Action, Observation
from nomj.plan import Plan
from nomj.problems import DeliveryTask
from nomj.problems.delivery import SENSING_RADIUS, T_MIN
from nomj.problems.tasks import DISC_FACTOR, Bump, replace_validated
from nomj.sim.scene import ROBOT_RADIUS
from nomj.sim.tracking import PlanTracker, TrackingGains
from nomj.units import DEFAULT_UNITS, Units


def shift_plan(plan: Plan, elapsed: float, min_horizon: float = T_MIN) -> Plan:
    """The tail of ``plan`` after ``elapsed`` (paper time), resampled on a grid of the same size."""
    from nomj.fastcost import shift_arrays

    elapsed = max(0.0, float(elapsed))
    horizon = max(plan.horizon - elapsed, min_horizon)
    # the states interpolated at the new grid, the controls held: one compiled loop (numpy's interp
    # step for step, tested equal to its four calls and the gather)
    states, controls = shift_arrays(plan.states, plan.controls, plan.dt, elapsed, horizon)
    return Plan(controls=controls, states=states, horizon=horizon, source=plan.source)


def plan_collides(task: DeliveryTask, plan: Plan, pedestrian_radius_factor: float = DISC_FACTOR) -> str | None:
    """The first obstacle of the planner's view that the plan's predicted states enter, or None.

    The view's obstacles are already grown by the robot's radius, so the predicted states are
    checked as points: inside a grown wall, or within ``1.5σ'`` of a grown pedestrian.
    """
    xy = np.asarray(plan.states)[:, :2]
    for i, w in enumerate(task.walls):
        inside = (xy[:, 0] > w.x_left) & (xy[:, 0] < w.x_right) & (xy[:, 1] > w.y_bottom) & (xy[:, 1] < w.y_top)
        if inside.any():
            return f"wall_{i}"
    for j, b in enumerate(task.bumps):
        if (np.hypot(xy[:, 0] - b.center[0], xy[:, 1] - b.center[1]) < pedestrian_radius_factor * b.sigma).any():
            return f"ped_{j}"
    return None


#: NO-MPC's side candidates (:func:`side_views`): where a ghost pedestrian stands beside a visible one,
#: across the robot's line of sight, in units of the pedestrian's (grown) σ; chosen on selection seeds
#: among a few offset sets (docs/results.md, NO-MPC's side candidates).
SIDE_OFFSETS = (-2.0, -1.0, 1.0, 2.0)
#: side views are made for the nearest this many visible pedestrians only (a crowd of 12 would
#: otherwise ask for 96 views per replan; the room families have at most 2)
SIDE_NEAREST = 4


def side_views(view: DeliveryTask, max_bumps: int, offsets=SIDE_OFFSETS) -> list[DeliveryTask]:
    """Variants of the planner's view that push a plan to one side of each visible pedestrian.

    A single forward pass of the operator chooses one way around a pedestrian that has just
    appeared ahead, and often no way at all: it passes through the pedestrian where IPOPT goes
    round (docs/results.md, NO-MPC's side candidates). A pedestrian standing beside the one seen
    makes the obstacle wider on that side, and the operator answers with the way round the other
    side — a family of plans at the price of one batched forward pass
    (:meth:`OperatorPlanner.plan_candidates`), each then scored under the true view; :class:`NOMPC`
    follows the cheapest that stays clear of the pedestrians (:func:`safest_cheapest`).

    For visible pedestrian ``j`` at ``c`` (line of sight from the start, unit normal ``n``) and each
    offset ``o``: a ghost at ``c + o·σ·n`` beside it, with as many of the other pedestrians as the
    operator's ``max_bumps`` slots leave room for (nearest first); when that dropped some, also the
    view with pedestrian ``j`` itself moved to ``c + o·σ·n``, the others kept.
    """
    x = np.asarray(view.x0[:2], dtype=float)
    bumps = tuple(view.bumps)
    out = []
    nearest = sorted(range(len(bumps)), key=lambda i: np.hypot(*(np.asarray(bumps[i].center) - x)))[:SIDE_NEAREST]
    for j, b in enumerate(bumps):
        if j not in nearest:
            continue
        c = np.asarray(b.center, dtype=float)
        d = c - x
        dist = float(np.hypot(*d))
        if dist < 1e-9:
            continue
        normal = np.array([-d[1], d[0]]) / dist
        others = sorted((o for i, o in enumerate(bumps) if i != j), key=lambda o: np.hypot(*(np.asarray(o.center) - x)))
        room = max(0, max_bumps - 2)
        for off in offsets:
            center = tuple(float(v) for v in c + off * b.sigma * normal)
            moved = (
                Bump(center, b.sigma, b.height, b.velocity)
                if type(b) is Bump
                else dataclasses.replace(b, center=center)
            )
            if max_bumps >= 2:
                out.append(replace_validated(view, bumps=(b, moved, *others[:room])))
            if max_bumps < 2 or len(others) > room:
                out.append(replace_validated(view, bumps=tuple(moved if i == j else o for i, o in enumerate(bumps))))
    return out


def pedestrian_gap(
    plan: Plan, bumps, robot_radius: float, prediction_horizon: float = 0.0, within: float | None = None
) -> float:
    """Smallest gap (paper units) between the robot's disc along the plan's predicted positions and
    the pedestrians ``bumps`` as sensed (their disc of radius ``DISC_FACTOR·σ``); inf without any.
    A pedestrian with a velocity is where J predicts it at each plan time
    (:func:`nomj.problems.barriers.gaussian_bumps`: ``c + v·τ·tanh(t/τ)``, ``c + v·t`` at τ = 0).
    ``within``: only the plan's first ``within`` (paper time), where a prediction still holds."""
    if not bumps:
        return math.inf
    xy = np.asarray(plan.states)[:, :2]
    t = np.arange(len(xy)) * plan.dt
    if within is not None:
        xy, t = xy[t <= within + 1e-12], t[t <= within + 1e-12]
    shift = prediction_horizon * np.tanh(t / prediction_horizon) if prediction_horizon > 0 else t
    gaps = []
    for b in bumps:
        c = np.asarray(b.center, dtype=float)[None, :]
        if b.velocity is not None:
            c = c + shift[:, None] * np.asarray(b.velocity, dtype=float)[None, :]
        gaps.append(float(np.min(np.hypot(*(xy - c).T))) - DISC_FACTOR * b.sigma - robot_radius)
    return min(gaps)


def pedestrian_gaps(
    plans, bumps, robot_radius: float, prediction_horizon: float = 0.0, within: float | None = None
) -> list[float]:
    """:func:`pedestrian_gap` of each of ``plans`` (the same numbers), in one vectorized pass when
    the plans share a grid size (a replan's candidates do): a Python loop over the candidates and
    pedestrians cost more than the rest of a candidate replan's bookkeeping together."""
    if not bumps or not plans:
        return [math.inf] * len(plans)
    if len({len(p.states) for p in plans}) > 1:
        return [pedestrian_gap(p, bumps, robot_radius, prediction_horizon, within) for p in plans]
    xy = np.stack([np.asarray(p.states)[:, :2] for p in plans])  # (K, n, 2)
    t = np.arange(xy.shape[1])[None, :] * np.array([p.dt for p in plans])[:, None]  # (K, n)
    valid = t <= within + 1e-12 if within is not None else np.ones(t.shape, bool)
    shift = prediction_horizon * np.tanh(t / prediction_horizon) if prediction_horizon > 0 else t
    c = np.array([b.center for b in bumps], dtype=float)  # (M, 2)
    v = np.array([b.velocity if b.velocity is not None else (0.0, 0.0) for b in bumps], dtype=float)
    pos = c[None, None] + shift[..., None, None] * v[None, None]  # (K, n, M, 2)
    d = np.hypot(xy[:, :, None, 0] - pos[..., 0], xy[:, :, None, 1] - pos[..., 1])  # (K, n, M)
    d = np.where(valid[..., None], d, np.inf).min(1)  # (K, M)
    radii = DISC_FACTOR * np.array([b.sigma for b in bumps]) + robot_radius
    return (d - radii[None]).min(1).tolist()


def safest_cheapest(costs, gaps, margin: float) -> int:
    """Index of the option to follow: the lowest cost among those whose gap is at least ``margin``,
    else (none is clear) the one with the largest gap."""
    clear = [i for i, g in enumerate(gaps) if g >= margin]
    if clear:
        return min(clear, key=lambda i: costs[i])
    return max(range(len(gaps)), key=lambda i: gaps[i])


def heading_near_target(state, target) -> np.ndarray:
    """The state with its heading shifted by a multiple of 2π to within ±π of the target heading.

    The robot at φ and at φ + 2π is the same robot, but the terminal cost ``‖x(T) − x_T‖``
    compares headings as numbers: of all representatives of the measured yaw (MuJoCo reports
    it in [−π, π]) the one nearest the target heading is the one whose plan does not turn a
    full circle, and it keeps the planner's input continuous when the yaw wraps.
    """
    out = np.array(state, dtype=float)
    out[2] = target[2] + (out[2] - target[2] + np.pi) % (2 * np.pi) - np.pi
    return out


def plan_costs(problem, task: DeliveryTask, plans) -> list[float]:
    """J of each plan's controls followed from the task's current state, in one batched call
    (:func:`nomj.solvers.evaluate_costs`: the problem's own cost, the number the operator is
    trained on and the NLP minimizes)."""
    from nomj.solvers import evaluate_costs

    return evaluate_costs(problem, task, plans)


class PedestrianTracks:
    """Velocities of the sensed pedestrians, estimated from their tracks (never read from the truth).

    Each observation's pedestrians are matched to the previous observation's by nearest neighbour
    within ``gate`` (paper units per control step, 0.4 m: a walker at 1.3 m/s moves 0.07 m in one
    0.05 s step); a matched one's velocity is the exponential average (``smoothing``, the newest
    finite difference's weight) of its finite differences, a new one starts at rest. Velocities are
    in paper units per paper time, what the moving-bump planner family's tasks take.
    """

    gate = 0.04
    smoothing = 0.25

    def __init__(self, units: Units = DEFAULT_UNITS):
        self.units = units
        self.reset()

    def reset(self) -> None:
        self._t: float | None = None
        self._tracks: list[tuple[np.ndarray, np.ndarray]] = []  # (centre, velocity)

    def update(self, t: float, bumps) -> tuple:
        """The bumps sensed at SI time ``t`` with their estimated velocities."""
        dt = float(self.units.to_paper_time(t - self._t)) if self._t is not None else 0.0
        old = self._tracks
        used: set[int] = set()
        tracks, out = [], []
        for b in bumps:
            c = np.asarray(b.center, dtype=float)
            v = np.zeros(2)
            if old and dt > 0:
                d = [np.hypot(*(c - oc)) if k not in used else np.inf for k, (oc, _) in enumerate(old)]
                k = int(np.argmin(d))
                if d[k] <= self.gate:
                    used.add(k)
                    oc, ov = old[k]
                    v = (1 - self.smoothing) * ov + self.smoothing * (c - oc) / dt
            tracks.append((c, v))
            out.append(dataclasses.replace(b, velocity=(float(v[0]), float(v[1]))))
        self._t, self._tracks = t, tracks
        return tuple(out)


class MPCController:
    """Receding-horizon control with a planner (see module docstring).

    Args:
        planner: ``planner(task, warm_start=None) -> Plan`` for the delivery problem.
        units: paper-to-SI mapping of the scene.
        replan_every: paper time between replans (the paper's Δt = 0.04).
        replan_on_detection: also replan when the visible pedestrians change.
        task_view: ``task -> task`` the planner sees (e.g. obstacles grown by the robot radius).
        gains: tracking gains.
        warm_start: pass the previous plan, shifted, to the planner.
        terminal_radius: within this distance of the target position (paper units) a terminal
            controller takes over from the planner: it drives straight at the target position
            (heading and final speed are not regulated), since plans that must also meet the
            target heading tend to loop around the goal. 0 (default) keeps the planner to the end.
        fallback: optional safety layer — a planner (e.g. the NLP) asked, warm-started from the
            first plan, whenever that plan's predicted states enter an obstacle of the view
            (:func:`plan_collides`); its plan is used when it is collision-free.
        keep_better: follow whichever of the new plan and the previous plan's tail has the lower
            cost J under the current view (module docstring); needs ``planner.problem``.
        pedestrian_memory: seconds a sensed pedestrian stays in the view after it was last sensed
            (module docstring; 0 = the paper's ``B_k``, ``math.inf`` = for ever).
        sensing_radius: R (paper units), for forgetting a remembered pedestrian the robot is near.
    """

    name = "mpc"

    def __init__(
        self,
        planner,
        units: Units = DEFAULT_UNITS,
        replan_every: float = 0.04,
        replan_on_detection: bool = True,
        task_view=None,
        gains: TrackingGains = TrackingGains(),
        warm_start: bool = False,
        fallback=None,
        terminal_radius: float = 0.0,
        keep_better: bool = False,
        pedestrian_memory: float = 0.0,
        sensing_radius: float = SENSING_RADIUS,
    ):
        if not replan_every > 0:
            raise ValueError(f"replan_every: must be > 0, got {replan_every!r}")
        from nomj import fastcost

        fastcost.warm()  # the compiled shift_plan loaded now, not in an episode's first replan
        self.planner, self.units, self.replan_every = planner, units, replan_every
        self.replan_on_detection, self.task_view, self.gains = replan_on_detection, task_view, gains
        self.warm_start, self.fallback = warm_start, fallback
        self.terminal_radius = terminal_radius
        self.keep_better = keep_better
        if not pedestrian_memory >= 0:
            raise ValueError(f"pedestrian_memory: must be >= 0 s, got {pedestrian_memory!r}")
        self.memory_s, self.sensing_radius = float(pedestrian_memory), float(sensing_radius)
        if keep_better and getattr(planner, "problem", None) is None:
            raise ValueError("keep_better: the planner has no .problem to evaluate plan costs with")

    #: plan for :func:`side_views` of the view too and follow the cheapest clear option (NO-MPC; needs
    #: the planner's ``plan_candidates``)
    side_candidates = False
    #: with side candidates, the gap (paper units, 0.1 m) a plan's predicted robot disc must keep from
    #: every visible pedestrian's disc to count as clear (the tracking error, the plan-vs-physics gap,
    #: is ~0.03 m); chosen on selection seeds (docs/results.md, NO-MPC's clearance margin)
    clearance_margin = 0.01

    def reset(self, info) -> None:
        self.task = getattr(info, "task", info)  # a TaskInfo, or a bare task
        self.plan: Plan | None = None
        self.plan_t0 = 0.0
        self.tracker: PlanTracker | None = None
        self.next_replan = 0.0
        self.visible_key = None
        self.fallbacks = 0
        self.safety_calls = 0
        self.kept = 0
        self.brakes = 0
        self._last_bumps = None
        self._replans = 0
        self._memory: list = []
        self._bumps: tuple = ()
        problem = getattr(self.planner, "problem", None)
        moving = bool(getattr(getattr(problem, "config", None), "moving_pedestrians", False))
        self.tracks = PedestrianTracks(self.units) if moving else None

    #: pedestrian memory (``pedestrian_memory`` s): one sensed again within ``memory_match`` (paper
    #: units) of a remembered one replaces it, and one remembered within ``memory_clear`` x R of the
    #: robot but not sensed any more is forgotten (the sensor would see it there)
    memory_match = 0.05
    memory_clear = 0.8

    def _remember(self, obs: Observation) -> tuple:
        """The pedestrians of the planner's view: sensed now, and (``memory_s``) remembered."""
        if not self.memory_s:
            return tuple(obs.bumps)
        x = np.asarray(obs.state[:2], dtype=float)
        kept = []
        for b, seen in self._memory:
            c = np.asarray(b.center)
            if obs.t - seen > self.memory_s or np.hypot(*(c - x)) < self.memory_clear * self.sensing_radius:
                continue  # stale, or where the sensor looks and reports nothing near it
            if any(np.hypot(*(c - np.asarray(o.center))) < self.memory_match for o in obs.bumps):
                continue  # sensed again: the new estimate replaces it
            kept.append((b, seen))
        self._memory = [(b, obs.t) for b in obs.bumps] + kept
        return tuple(b for b, _ in self._memory)

    def view(self, obs: Observation) -> DeliveryTask:
        """The planner's task: current state (heading as :func:`heading_near_target`), target,
        known walls, visible pedestrians (then ``task_view``)."""
        # heading_near_target in floats (the same operations, so the same numbers)
        state, target = np.asarray(obs.state, dtype=float).tolist(), np.asarray(obs.target, dtype=float).tolist()
        state[2] = target[2] + (state[2] - target[2] + math.pi) % (2 * math.pi) - math.pi
        # the episode's validated task with the measured state and the sensed pedestrians (those
        # validated: a sensor's estimate could be off): the known walls are not re-validated
        task = replace_validated(
            self.task,
            x0=tuple(state),
            target=tuple(target),
            bumps=tuple(b.validated(f"bumps[{i}]", 2) for i, b in enumerate(self._bumps)),
        )
        return self.task_view(task) if self.task_view else task

    recover_tol = 0.1  # relative excess over the tail's cost that triggers :meth:`recover`
    #: a plan whose predicted end is farther than this from the target (paper units) also triggers
    #: :meth:`recover`: warm-started IPOPT otherwise kept a plan that stands still (T at its lower
    #: bound, the robot between a pedestrian and a wall) until the time limit
    recover_distance = 0.05

    def recover(self, view: DeliveryTask, plan: Plan, tail_cost: float) -> Plan:
        """Hook: a second attempt (NLP-MPC: cold starts) for the first plan, when the visible
        pedestrians changed, or when the new plan is worse than the previous tail."""
        return plan

    #: cold starts of the safety layer when its warm-started solve still collides
    safety_starts = 3

    #: replans between two recoveries for a plan that falls short (each costs a few cold solves)
    recover_every = 4

    #: a plan that slows down and moves the robot less than ``stall_distance`` (paper units) over its
    #: first ``stall_window`` (paper time) while the robot is farther than ``recover_distance`` from the
    #: target also triggers :meth:`recover`: under w3 = 1000 warm-started IPOPT kept converging to
    #: plans that reach the target but brake to rest first, and MPC, following only their first
    #: part, stood at the start (docs/results.md, NLP-MPC's stall check)
    stall_window, stall_distance = 0.1, 0.01

    def _short(self, plan: Plan, view: DeliveryTask) -> bool:
        """Whether the plan's predicted end falls short of the target by more than ``recover_distance``,
        or the plan stalls (``stall_window``) far from it (checked on every ``recover_every``-th
        replan only)."""
        self._replans += 1
        if self._replans % self.recover_every != 1:
            return False
        states, target = np.asarray(plan.states), np.asarray(view.target[:2])
        xy, speed = states[:, :2], states[:, 3]
        if np.hypot(*(xy[-1] - target)) > self.recover_distance:
            return True
        k = min(len(xy) - 1, int(math.ceil(self.stall_window / plan.dt)))
        far = np.hypot(*(xy[0] - target)) > self.recover_distance
        braking = speed[k] <= speed[0]  # not a plan that starts from rest and speeds up
        return bool(far and braking and np.hypot(*(xy[k] - xy[0])) < self.stall_distance)

    def _replan(self, obs: Observation) -> dict:
        tail = None
        if (self.warm_start or self.keep_better) and self.plan is not None:
            tail = shift_plan(self.plan, float(self.units.to_paper_time(obs.t - self.plan_t0)))
        view = self.view(obs)
        costs = None
        info: dict = {}
        scored = hasattr(self.planner, "plan_and_score")
        variants = ()
        if self.side_candidates and hasattr(self.planner, "plan_candidates"):
            variants = side_views(view, self.planner.problem.config.max_bumps)
        take_tail = None  # with side candidates, whether to follow the tail is decided with the candidates
        if variants:
            keep = [tail] if self.keep_better and tail is not None else []
            brake = [self.brake_plan(view)] if self.tracks is not None else []  # moving pedestrians
            plans, all_costs = self.planner.plan_candidates(view, keep + brake, variants)
            options = plans + keep + brake
            radius = ROBOT_RADIUS / self.units.length
            tau = getattr(self.planner.problem.config, "prediction_horizon", 0.0)
            gaps = pedestrian_gaps(options, self._bumps, radius, tau, within=tau or None)
            pick = safest_cheapest(all_costs, gaps, self.clearance_margin)
            if brake and pick == len(options) - 1:  # stopping is the only clear option
                info["brake"] = True
                self.brakes += 1
                plans.append(brake[0])
                pick = len(plans) - 1
                all_costs = [*all_costs[: len(plans) - 1], all_costs[-1], *all_costs[len(plans) - 1 : -1]]
            elif brake:
                all_costs = all_costs[:-1]
            take_tail = bool(keep) and pick == len(plans)
            chosen = int(np.argmin(all_costs[: len(plans)])) if take_tail else pick  # the new plan reported
            plan, costs = plans[chosen], (all_costs[chosen], *all_costs[len(plans) :])
        elif self.keep_better and tail is not None and scored:
            plan, costs = self.planner.plan_and_score(view, [tail])  # one call (operators)
        else:
            plan = self.planner(view, warm_start=tail if self.warm_start else None)
        info = {"T": plan.horizon, **info}
        if variants:
            info["candidate"] = f"{plan.extra.get('candidate', 0)} of {len(plans)}"
            if "operator" in plan.extra:  # a companion operator's plan (OperatorEnsemble)
                info["candidate_operator"] = plan.extra["operator"]
                info["candidate_view"] = plan.extra["view"]
            info["clear"] = bool(max(gaps) >= self.clearance_margin)
        if self.keep_better:
            bumps = tuple(b.center for b in view.bumps)
            changed, self._last_bumps = bumps != self._last_bumps, bumps
            if tail is None:
                if changed or not plan.success or self._short(plan, view):  # first plan: a second attempt
                    plan = self.recover(view, plan, float("inf"))
            else:
                new_cost, tail_cost = (
                    costs if costs is not None else plan_costs(self.planner.problem, view, [plan, tail])
                )
                if (
                    changed
                    or not plan.success
                    or new_cost > (1.0 + self.recover_tol) * tail_cost
                    or self._short(plan, view)
                ):
                    recovered = self.recover(view, plan, tail_cost)
                    if recovered is not plan:
                        plan, new_cost = recovered, plan_costs(self.planner.problem, view, [recovered])[0]
                if take_tail if take_tail is not None else (not plan.success or new_cost > tail_cost):
                    # follow the tail of the previous plan from here
                    self.kept += 1
                    info.update(kept="previous", T=tail.horizon)
                    plan = Plan(  # dataclasses.replace(tail, ...) without its field introspection
                        tail.controls,
                        tail.states,
                        tail.horizon,
                        tail_cost,
                        tail.source,
                        "kept",
                        True,
                        tail.iterations,
                        tail.wall_s,
                        tail.extra,
                    )
        if self.fallback is not None and plan.success:
            hit = plan_collides(view, plan)
            if hit:
                self.safety_calls += 1
                safe = self.fallback(view, warm_start=plan)
                solver = getattr(self.fallback, "solver", None)
                if not (safe.success and not plan_collides(view, safe)) and solver is not None:
                    # warm-started from a plan through the pedestrian, IPOPT can converge on that
                    # side of it; cold starts find the way around (which side is a knife edge
                    # when the pedestrian stands on the straight line)
                    safe = solver.solve_multistart(view, k=self.safety_starts, seed=self.safety_calls)
                ok = safe.success and not plan_collides(view, safe)
                info["safety"] = f"{hit}: " + ("replaced" if ok else "kept")
                if ok:
                    plan = safe
        if not plan.success:
            self.fallbacks += 1
            info["solver_status"] = plan.status
            if self.plan is not None:
                info["fallback"] = "previous-plan"
                return info
            info["fallback"] = "stop"
            self.plan, self.tracker = None, None
            return info
        self.plan, self.plan_t0 = plan, obs.t
        self.tracker = PlanTracker(plan, self.units, self.gains, t0=obs.t)
        return info

    #: the braking candidate of moving crowds: decelerate at this rate (paper units: 40 = 1 m/s²) to
    #: rest and stand, over this horizon (paper time: 0.1 = 2 s)
    brake_decel, brake_horizon = 40.0, 0.1

    def brake_plan(self, view: DeliveryTask) -> Plan:
        """A plan that brakes to rest on the spot (:data:`brake_decel`) and stands: a candidate of its
        own when the pedestrians move, chosen only when no plan that moves on keeps clear of them."""
        from nomj.problems.dynamics import UNICYCLE

        n = self.planner.problem.config.n_steps
        dt = self.brake_horizon / n
        x0 = np.asarray(view.x0, dtype=float)
        u = np.zeros((n, 2))
        v = float(x0[3])
        for k in range(n):
            a = -np.sign(v) * min(self.brake_decel, abs(v) / dt)
            u[k, 1] = a
            v += a * dt
        states = UNICYCLE.rollout_numpy(tuple(x0), u, dt)
        return Plan(controls=u, states=np.asarray(states), horizon=self.brake_horizon, source="brake")

    #: the terminal controller: forward speed ``min(gain · distance, max)`` (1/s, m/s), slowed by the
    #: cosine of the bearing error, and turn rate ``gain · bearing`` (1/s)
    terminal_speed_gain, terminal_speed_max, terminal_turn_gain = 0.8, 0.5, 2.5

    def terminal_command(self, obs: Observation) -> np.ndarray:
        """Drive straight at the target position: speed ∝ distance (capped), turn toward the bearing."""
        from nomj.sim.tracking import diff_drive_ik

        x, y, phi, _ = obs.state_si
        tx, ty = np.asarray(obs.target[:2]) * self.units.length
        dist = float(np.hypot(tx - x, ty - y))
        bearing = (np.arctan2(ty - y, tx - x) - phi + np.pi) % (2 * np.pi) - np.pi
        v = min(self.terminal_speed_gain * dist, self.terminal_speed_max) * max(np.cos(bearing), 0.0)
        return diff_drive_ik(v, self.terminal_turn_gain * bearing)

    def act(self, obs: Observation) -> Action:
        if self.terminal_radius > 0 and np.hypot(*(obs.state[:2] - obs.target[:2])) <= self.terminal_radius:
            return Action(self.terminal_command(obs), self.plan, False, {"mode": "terminal"}, clip=True)
        # what any sensor can tell: how many pedestrians it reports now (the lidar knows no identities;
        # the record's attributed ids are ground truth and never reach the controller)
        sensed = self.tracks.update(obs.t, obs.bumps) if self.tracks is not None else obs.bumps
        self._bumps = self._remember(dataclasses.replace(obs, bumps=sensed) if self.tracks is not None else obs)
        key = len(self._bumps)
        due = self.tracker is None or obs.t >= self.next_replan - 1e-9
        event = self.replan_on_detection and key != self.visible_key and self.plan is not None
        info: dict = {}
        replanned = False
        if due or event:
            info = self._replan(obs)
            replanned = True
            self.next_replan = obs.t + float(self.units.to_si_time(self.replan_every))
            self.visible_key = key
        if self.tracker is None:
            return Action(np.zeros(2), None, replanned, info, clip=True)
        wheels, track = self.tracker.command(obs.t, obs.state_si)
        info["ref"] = track["ref"].tolist()
        return Action(wheels, self.plan, replanned, info, clip=True)  # the tracker saturates at the servo range


class NOMPC(MPCController):
    """MPC with the learned solution operator as planner.

    Args:
        side_candidates: when pedestrians are visible, the operator also plans for the
            :func:`side_views` of the view (one batched call); among those plans and the previous
            plan's tail the controller follows the one of lowest J under the true view whose
            predicted robot disc keeps ``clearance_margin`` from every visible pedestrian's disc
            (:func:`pedestrian_gap`; with none clear, the largest gap): J's pedestrian term is a
            soft barrier that the operator's plans accept passing inside, the clearance a
            constraint. A departure from the paper's single forward pass (docs/results.md, NO-MPC's
            side candidates). With an :class:`~nomj.planners.OperatorEnsemble` as planner (the
            default of ``delivery-onpath-v2``: v4's operator with v3's as companion) the candidates
            are every operator's, chosen by the same rule.
    """

    name = "no-mpc"

    def __init__(self, planner, side_candidates: bool = False, **kwargs):
        super().__init__(planner, **kwargs)
        if side_candidates and getattr(planner, "problem", None) is None:
            raise ValueError("side_candidates: the planner has no .problem to score candidates with")
        self.side_candidates = side_candidates


class NLPMPC(MPCController):
    """MPC with the casadi NLP as planner, warm-started from the shifted previous solution.

    Args:
        recover_starts: with ``keep_better``, the first plan, a plan after the visible
            pedestrians changed, and a warm-started solution more than 10 % costlier than the
            previous plan's tail are re-solved from this many cold starts (the better of the two
            solves kept; 0 = off).
    """

    name = "nlp-mpc"

    def __init__(self, planner, recover_starts: int = 3, **kwargs):
        kwargs.setdefault("warm_start", True)
        super().__init__(planner, **kwargs)
        self.recover_starts = recover_starts
        self.recoveries = 0

    def reset(self, task) -> None:
        super().reset(task)
        self.recoveries = 0

    def recover(self, view, plan, tail_cost):
        if self.recover_starts < 1 or not hasattr(self.planner, "solver"):
            return plan
        self.recoveries += 1
        cold = self.planner.solver.solve_multistart(view, k=self.recover_starts, seed=self.recoveries)
        if not cold.success:
            return plan
        if not plan.success:
            return cold
        c_plan, c_cold = plan_costs(self.planner.problem, view, [plan, cold])
        return cold if c_cold < c_plan else plan
