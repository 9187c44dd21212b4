"""MPC controllers for the delivery task (paper Algorithm ``mpc_inference``), NO or NLP inside.

Every ``replan_every`` (paper time; the paper's Δt = 0.04) — and, with ``replan_on_detection``,
whenever the set of visible pedestrians changes — the controller rebuilds the environment
``B_k`` from the known walls and the pedestrians visible now, asks its planner for
``(u_k(t), T_k)`` from the current state, and follows the plan with the tracking controller
until the next replan ("apply the first segment"). The runner stops the episode within δ of the
target.

* :class:`NOMPC` — the planner is a learned operator (one forward pass per replan);
* :class:`NLPMPC` — the planner is the casadi NLP of the same free-time problem, warm-started from
  the previous solution shifted by the elapsed time; when IPOPT fails the controller keeps the
  previous plan (``fallback: previous-plan``) or, with none, stops (``fallback: stop``), and
  records which.
"""

from __future__ import annotations

import numpy as np

from nomj.plan import Plan
from nomj.problems import DeliveryTask
from nomj.sim.episode import Action, Observation
from nomj.sim.tracking import PlanTracker, TrackingGains
from nomj.units import DEFAULT_UNITS, Units


def shift_plan(plan: Plan, elapsed: float, min_horizon: float = 0.05) -> Plan:
    """The tail of ``plan`` after ``elapsed`` (paper time), resampled on a grid of the same size."""
    n = len(plan.controls)
    horizon = max(plan.horizon - elapsed, min_horizon)
    t_old = plan.times
    t_new = elapsed + np.arange(n + 1) * horizon / n
    states = np.stack([np.interp(t_new, t_old, plan.states[:, i]) for i in range(plan.states.shape[1])], 1)
    idx = np.minimum((t_new[:-1] / plan.dt).astype(int), n - 1)
    return Plan(controls=plan.controls[idx].copy(), states=states, horizon=horizon, source=plan.source)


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
    """

    name = "mpc"

    def __init__(self, planner, units: Units = DEFAULT_UNITS, replan_every: float = 0.04,
                 replan_on_detection: bool = True, task_view=None, gains: TrackingGains = TrackingGains(),
                 warm_start: bool = False):
        if not replan_every > 0:
            raise ValueError(f"replan_every: must be > 0, got {replan_every!r}")
        self.planner, self.units, self.replan_every = planner, units, replan_every
        self.replan_on_detection, self.task_view, self.gains = replan_on_detection, task_view, gains
        self.warm_start = warm_start

    def reset(self, task) -> None:
        self.task = task
        self.plan: Plan | None = None
        self.plan_t0 = 0.0
        self.tracker: PlanTracker | None = None
        self.next_replan = 0.0
        self.visible_key = None
        self.fallbacks = 0

    def view(self, obs: Observation) -> DeliveryTask:
        task = DeliveryTask(tuple(float(v) for v in obs.state), tuple(float(v) for v in obs.target),
                            self.task.walls, tuple(obs.bumps))
        return self.task_view(task) if self.task_view else task

    def _replan(self, obs: Observation) -> dict:
        warm = None
        if self.warm_start and self.plan is not None:
            warm = shift_plan(self.plan, float(self.units.to_paper_time(obs.t - self.plan_t0)))
        plan = self.planner(self.view(obs), warm_start=warm)
        info = {"T": plan.horizon}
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

    def act(self, obs: Observation) -> Action:
        key = tuple(sorted(obs.detections.get("visible", []))) if obs.detections else None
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
            return Action(np.zeros(2), None, replanned, info)
        wheels, track = self.tracker.command(obs.t, obs.state_si)
        info["ref"] = track["ref"].tolist()
        return Action(wheels, self.plan, replanned, info)


class NOMPC(MPCController):
    """MPC with the learned solution operator as planner."""

    name = "no-mpc"


class NLPMPC(MPCController):
    """MPC with the casadi NLP as planner, warm-started from the shifted previous solution."""

    name = "nlp-mpc"

    def __init__(self, planner, **kwargs):
        kwargs.setdefault("warm_start", True)
        super().__init__(planner, **kwargs)
