"""The types of the public controller API (:mod:`nomj.api`, the one door): what a controller is
told at reset (:class:`TaskInfo`), sees each step (:class:`Observation`) and answers
(:class:`Action`), the robot's limits (:class:`RobotLimits`), and the two protocols a user
implements (:class:`Controller`, :class:`Planner`).

They live in this module, below the door: the step loop (:mod:`nomj.sim`) and nomj's own
controllers import them from here, while :mod:`nomj.api` re-exports them and also builds
controllers (:func:`nomj.api.mpc`), so it sits above :mod:`nomj.controllers`.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from nomj.plan import Plan
from nomj.problems.tasks import Bump, Task, UnicycleTask, Wall
from nomj.units import DEFAULT_UNITS, Units


@dataclass(frozen=True)
class RobotLimits:
    """The wheeled robot of ``scenes/robot.xml`` (SI units), read off its compiled model.

    Attributes:
        radius_m: footprint radius (the chassis disc); contacts are counted on it.
        wheel_radius_m: wheel radius.
        half_track_m: half the distance between the wheels.
        wheel_speed_max: the wheel servos' command range is ``[-wheel_speed_max, wheel_speed_max]``
            rad/s (a command outside it is a fault unless ``Action.clip``).
        wheel_torque_max: the servos' torque limit, N·m per wheel.
        mass_kg: the robot's mass.
    """

    radius_m: float
    wheel_radius_m: float
    half_track_m: float
    wheel_speed_max: float
    wheel_torque_max: float
    mass_kg: float

    @property
    def speed_max(self) -> float:
        """Top forward speed, m/s (both wheels at ``wheel_speed_max``; traction permitting)."""
        return self.wheel_speed_max * self.wheel_radius_m

    @property
    def turn_rate_max(self) -> float:
        """Top turn rate on the spot, rad/s (wheels at ``±wheel_speed_max``)."""
        return self.wheel_speed_max * self.wheel_radius_m / self.half_track_m

    @property
    def accel_max(self) -> float:
        """Top forward acceleration the wheel torques give, m/s² (traction permitting)."""
        return 2 * self.wheel_torque_max / self.wheel_radius_m / self.mass_kg

    def wheel_speeds(self, v: float, omega: float) -> np.ndarray:
        """(left, right) wheel speeds, rad/s, of forward speed ``v`` (m/s) and turn rate ``omega`` (rad/s)."""
        from nomj.sim.tracking import diff_drive_ik

        return diff_drive_ik(v, omega, self.wheel_radius_m, self.half_track_m)


@functools.lru_cache(maxsize=1)
def robot_limits() -> RobotLimits:
    """The limits of nomj's robot: its geometry constants and, from its compiled model, the
    actuators' ``ctrlrange`` and ``forcerange`` and its mass (compiled once)."""
    from nomj.sim.scene import HALF_TRACK, ROBOT_RADIUS, WHEEL_RADIUS, robot_model

    model, actuators, body = robot_model()
    ctrl = float(np.abs(model.actuator_ctrlrange[actuators]).min())
    torque = float(np.abs(model.actuator_forcerange[actuators]).min())
    return RobotLimits(ROBOT_RADIUS, WHEEL_RADIUS, HALF_TRACK, ctrl, torque, float(model.body_subtreemass[body]))


@dataclass(frozen=True)
class TaskInfo:
    """What a controller is told at ``reset``: the known map, start, target, limits, sensing.

    Attributes:
        family: the task family id (``delivery-onpath-v2``, ``maze5-v3``, ...).
        task: the task as known before the robot moves, the same frozen type the planners take
            (``DeliveryTask``, ``MazeTask``, ``UnicycleTask``): walls, ``x0``, ``target``, and as
            ``bumps`` only the pedestrians the controller is told of (:attr:`pedestrians`).
        sensing: ``radius``, ``lidar``, ``full`` (or ``none`` for mazes, which have no pedestrians).
        sensing_radius: R, paper units (radius sensing: ``‖c − x‖∞ ≤ R``; the lidar's range).
        robot: the robot's limits.
        units: the paper-to-SI mapping.
        control_dt: seconds between two ``act`` calls.
        max_time: the episode's time limit, s.
        goal_tolerance: success within this distance (paper units) of the target position.
        seed: the episode's seed (a controller may seed its own randomness with it).
    """

    family: str
    task: Task
    sensing: str
    sensing_radius: float
    robot: RobotLimits
    units: Units = DEFAULT_UNITS
    control_dt: float = 0.05
    max_time: float = 95.0
    goal_tolerance: float = 0.03
    seed: int = 0

    @property
    def walls(self) -> tuple[Wall, ...]:
        """The known walls, paper units (a room's boundary walls included)."""
        return tuple(getattr(self.task, "walls", ()))

    @property
    def x0(self) -> np.ndarray:
        return np.asarray(self.task.x0, dtype=float)

    @property
    def target(self) -> np.ndarray:
        return np.asarray(getattr(self.task, "target", np.zeros_like(self.x0)), dtype=float)

    @property
    def pedestrians(self) -> tuple[Bump, ...]:
        """The pedestrians the controller is told of: all under ``full`` sensing, none otherwise."""
        return tuple(getattr(self.task, "bumps", ()))


@dataclass
class Observation:
    """What a controller sees at a control step (:mod:`nomj.api`). Paper units unless ``_si``.

    Attributes:
        t: simulated time, s (with an observation delay: the time now, the rest as measured earlier).
        state: measured ``(x, y, φ, v)``, paper units (φ in rad, MuJoCo's yaw in [-π, π]).
        state_si: the same in m, m, rad, m/s.
        target: the target ``(x_T, y_T, φ_T, v_T)``, paper units.
        walls: the known walls (axis-aligned boxes, paper units).
        bumps: the pedestrians as sensed now (centre, σ; disc radius ``DISC_FACTOR·σ``): radius
            sensing the true centres within range, lidar estimates of an assumed size, full
            sensing all (with their velocities).
        detections: the sensor's measurements (lidar: ``estimates`` in m, ``returns``, ``hits``).
    """

    t: float
    state: np.ndarray
    state_si: np.ndarray
    target: np.ndarray
    walls: tuple[Wall, ...]
    bumps: tuple[Bump, ...]
    detections: dict = field(default_factory=dict)

    def __eq__(self, other) -> bool:  # arrays compared by value
        if not isinstance(other, Observation):
            return NotImplemented
        return all(
            np.array_equal(a, b) if isinstance(a, np.ndarray) else a == b
            for a, b in ((getattr(self, f.name), getattr(other, f.name)) for f in dataclasses.fields(self))
        )


@dataclass
class Action:
    """A controller's answer (:mod:`nomj.api`).

    Attributes:
        wheel_speeds: (left, right) wheel speed commands, rad/s, within ``±RobotLimits.wheel_speed_max``.
        plan: the plan the controller follows (paper units; drawn in videos, compared with the path).
        replanned: this step made a new plan (counted, timed as a replan).
        info: JSON-able extras recorded with the step.
        clip: saturate commands outside the servo range (else such a command is a recorded fault).
    """

    wheel_speeds: np.ndarray
    plan: Plan | None = None
    replanned: bool = False
    info: dict = field(default_factory=dict)
    #: saturate wheel speeds outside the actuator range (else such a command is a recorded fault)
    clip: bool = False


def known_task(task, full: bool):
    """The task as a controller is told it at reset: without its pedestrians unless ``full``
    (the paper's unicycle keeps its bumps: they are its map)."""
    if full or isinstance(task, UnicycleTask) or not getattr(task, "bumps", ()):
        return task
    return dataclasses.replace(task, bumps=())


@runtime_checkable
class Controller(Protocol):
    """A closed-loop controller (module docstring)."""

    def reset(self, info: TaskInfo) -> None: ...

    def act(self, obs: Observation) -> Action: ...


@runtime_checkable
class Planner(Protocol):
    """``planner(task) -> Plan``: an open-loop plan for the robot's view of a task (paper units).

    The view is a task of the planner family's type (``DeliveryTask``): ``x0`` the current state,
    ``target``, the known walls grown by the robot's radius, the sensed pedestrians grown by the
    planner family's margin. The plan's controls ``(φ̇, v̇)`` are piecewise constant on ``N`` steps
    of ``horizon / N``; its ``states`` (``N + 1`` rows of ``(x, y, φ, v)``) are what the tracker follows.
    """

    def __call__(self, task: Task) -> Plan: ...
