"""Open-loop replay: plan once from the start state, then track that plan to its end.

The plan is made at the first control step, from what the robot knows then: the known map and
the pedestrians it senses at the start (under ``full`` sensing, all of them), never updated."""

from __future__ import annotations

from nomj.api.types import Action, Observation
from nomj.plan import Plan
from nomj.problems.tasks import replace_validated
from nomj.sim.tracking import PlanTracker, TrackingGains
from nomj.units import DEFAULT_UNITS, Units


class OpenLoop:
    """Track one plan made at reset.

    Args:
        planner: ``planner(task) -> Plan`` (an operator or an NLP), or None with ``plan`` given.
        plan: a fixed plan to replay instead of planning.
        units: paper-to-SI mapping of the scene.
        gains: tracking gains.
        task_view: optional ``task -> task`` the planner sees instead (e.g. walls inflated by the
            robot radius, :func:`nomj.sim.scene.inflate_task`).
    """

    name = "open-loop"

    def __init__(
        self,
        planner=None,
        plan: Plan | None = None,
        units: Units = DEFAULT_UNITS,
        gains: TrackingGains = TrackingGains(),
        task_view=None,
    ):
        if planner is None and plan is None:
            raise ValueError("planner/plan: OpenLoop needs a planner or a plan")
        self.planner, self.fixed_plan, self.units, self.gains = planner, plan, units, gains
        self.task_view = task_view
        self.plan: Plan | None = None
        self._new = False

    def reset(self, info) -> None:
        self.task = getattr(info, "task", info)  # a TaskInfo, or a bare task
        self.plan, self.tracker, self._new = self.fixed_plan, None, True

    def _plan_now(self, obs: Observation) -> None:
        task = self.task
        if getattr(task, "bumps", None) is not None and obs.bumps and not task.bumps:
            task = replace_validated(task, bumps=tuple(obs.bumps))  # those sensed at the start
        seen = self.task_view(task) if self.task_view else task
        self.plan = self.planner(seen)

    def act(self, obs: Observation) -> Action:
        if self.tracker is None:
            if self.plan is None:
                self._plan_now(obs)
            self.tracker = PlanTracker(self.plan, self.units, self.gains)
        wheels, info = self.tracker.command(obs.t, obs.state_si)
        new, self._new = self._new, False
        return Action(
            wheel_speeds=wheels, plan=self.plan, replanned=new, info={"ref": info["ref"].tolist()}, clip=True
        )  # the tracker saturates at the servo range
