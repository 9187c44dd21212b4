"""The public controller API: what a controller receives, what it returns, and how nomj finds it.

A controller is any object with two methods (:class:`Controller`)::

    reset(info: TaskInfo) -> None       # once, before the first step
    act(obs: Observation) -> Action     # every control period (EpisodeSpec.control_dt, 0.05 s)

* :class:`TaskInfo` — what the robot is told before it moves: the family, the **known map** (the
  walls), start and target, the robot's limits, the sensing, the time limit. Pedestrians are in it
  only under ``full`` sensing (``info.pedestrians``); under ``radius`` and ``lidar`` sensing the
  controller learns of them from observations alone. (The paper's unicycle family is the one
  exception: its bumps are the problem's own obstacles, a part of the map.)
* :class:`Observation` — per control step: time (s), the measured state (paper units and SI),
  the target, the known walls, and the pedestrians **as sensed** (``bumps``: centre, σ, disc
  radius ``bump.disc_radius``; radius sensing reports the true centres of those within range,
  lidar reports estimates from clustered returns, full sensing all of them).
* :class:`Action` — the two wheel speeds, rad/s (left, right), optionally the plan the controller
  follows (drawn in videos, compared with the executed path) and whether it is new.

Units: positions in paper units (the room is the unit square; 1 unit = ``units.length`` = 10 m),
headings in rad, speeds ``v`` in paper units (1 = ``units.speed`` = 0.5 m/s), time in seconds in
observations and paper time (1 = ``units.time`` = 20 s) inside plans. The ``_si`` fields are meters,
rad and m/s.

Controllers are found by name in one registry (:mod:`nomj.controllers.registry`): nomj's own
(``open-loop``, ``no-mpc``, ``no-mpc+nlp``, ``nlp-mpc``), ``module:attr`` (a class or factory,
parameters as ``module:attr(key=value, ...)``), or a name that an installed package registers in
the entry-point group ``nomj.controllers``. A controller may declare ``version`` (a string: rows of
a sweep are keyed by it; without one, by a hash of its module's source) and ``tasks`` (the task
kinds it runs: ``delivery``, ``maze``, ``unicycle``; default all).

A :class:`Planner` (``planner(task) -> Plan``, task = the robot's view: known walls, sensed
pedestrians, the current state as ``x0``) runs inside nomj's own MPC and plan tracker with
:func:`mpc` — as the neural operator does in NO-MPC. A planner of the navigation formulation's
local problem (``planner(task: NavTask, warm_start=None) -> Plan``: the route ahead, the walls near
the robot and the sensed pedestrians with velocities, in the robot's frame, SI; the plan's
``(ω, a)`` on the fixed horizon) runs inside nomj's navigation MPC with :func:`nav_mpc` — as the
navigation operator does in ``nav-no-mpc`` and the NLP in ``nav-nlp-mpc``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

# the types are defined in nomj.api.types, which knows no controllers: the step loop and nomj's own
# controllers import them from there, below this door (which builds controllers: mpc)
from nomj.api.types import Action, Controller, Observation, Planner, RobotLimits, TaskInfo, robot_limits  # noqa: F401
from nomj.plan import Plan
from nomj.problems.tasks import Task


def mpc(planner, problem=None, *, replan_every: float = 0.04, keep_better: bool = False, **options):
    """nomj's receding-horizon controller (paper Algorithm ``mpc_inference``) around a user's planner.

    Args:
        planner: a :class:`Planner`; it may also take ``warm_start=`` (the previous plan, shifted).
        problem: the planner family's problem (``nomj.problems.make("delivery-robot-v4")``), needed
            only with ``keep_better`` (plans are compared by its cost J).
        replan_every: paper time between replans (0.04 = 0.8 s).
        keep_better: follow the cheaper of the new plan and the previous plan's tail.
        **options: further options of :class:`nomj.controllers.mpc.MPCController`
            (``pedestrian_memory``, ``replan_on_detection``, ``terminal_radius``, ``task_view``...).

    Returns:
        A :class:`Controller`. Its planner sees the known walls grown by the robot's radius and the
        pedestrians as sensed (``task_view``: :func:`nomj.sim.scene.robot_view` by default).
    """
    from nomj.controllers.mpc import MPCController
    from nomj.sim.scene import robot_view

    if problem is not None and getattr(planner, "problem", None) is None:
        planner = _WithProblem(planner, problem)
    options.setdefault("task_view", robot_view)
    return MPCController(planner, replan_every=replan_every, keep_better=keep_better, **options)


def nav_mpc(planner, *, replan_s: float = 0.1, v_ref: float = 1.2, **options):
    """nomj's navigation MPC (:class:`nomj.controllers.nav.NavMPC`) around a user's planner of the
    navigation problem (:mod:`nomj.problems.navigation`, family ``nav-v1``).

    Args:
        planner: ``planner(task, warm_start=None) -> Plan``: ``task`` a
            :class:`~nomj.problems.tasks.NavTask` (robot frame, SI), ``warm_start`` the previous plan
            shifted (controls ``(N, 2)``, its states from the task's ``x0``); the plan's ``controls``
            ``(N, 2)`` of ``(ω rad/s, a m/s²)`` on the family's ``N`` steps of its fixed horizon.
            A planner that raises or returns non-finite controls is a failed replan: the controller
            follows its own candidates (the previous plan shifted, pursuits of the route, a brake).
        replan_s: seconds between replans.
        v_ref: the speed reference, m/s.
        **options: further options of :class:`~nomj.controllers.nav.NavMPC` (``candidates``,
            ``route_clearance``, ``route_replan_s``...).

    Returns:
        A :class:`Controller`: every replan it follows the cheapest, under the family's cost J, of the
        planner's plan and its own candidates among those that keep clear of the sensed walkers and the
        walls (none clear: the cheapest); ``candidates=False``: the planner's plan alone.
    """
    from nomj.controllers.nav import NavMPC

    return NavMPC(planner, replan_s=replan_s, v_ref=v_ref, **options)


@dataclass
class _WithProblem:
    planner: object
    problem: object = field(default=None)

    def __call__(self, task, *args, **kwargs):
        return self.planner(task, *args, **kwargs)
