"""The one step loop: MuJoCo physics at its timestep, a controller's wheel commands at its rate,
everything recorded (:class:`Simulation`), and what configures it (:class:`EpisodeConfig`).

Per control step it records the robot's pose, the wheel commands, robot contacts (which object),
the clearance to every wall and pedestrian, and every new plan. The episode ends on the first of:
``goal`` (within ``goal_tolerance`` of the target position, paper units), ``collision`` (a robot
geom touches a wall or a pedestrian), ``left_arena`` (the robot's footprint left the unit square,
the paper's domain, i.e. its centre is more than ``ROBOT_RADIUS`` outside: possible only in the
families without a room; the paper's unicycle: it left the floor, :attr:`Scene.arena`), ``nan`` (non-finite state),
``fault`` (the controller raised, ran over its call limit or answered something that is not a
valid :class:`Action`; the message is kept), or ``timeout``. Nothing already recorded is lost on a fault.

Every :class:`Observation` it hands out is a copy (:mod:`nomj.sim.handoff`), so that success,
termination, distances and every metric are computed from the simulation's own state, whatever
the controller writes into what it was given.

The metrics also say whether the robot met a pedestrian: ``interaction`` (a pedestrian became
visible to the sensor; None without a sensor), when (``first_detection_t``), how far away
(``first_detection_distance_m``, centre to centre) and which (``pedestrians_seen``); the comfort
and plan-following measures are :mod:`nomj.sim.measures`'.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import mujoco
import numpy as np

from nomj.api.types import Observation
from nomj.compute import COMPUTE_MODES
from nomj.problems.tasks import Bump

from .crowd import wall_overlaps
from .handoff import RECORD_FIELDS, handout
from .measures import path_quality
from .physics import CLEAN, NOMINAL, Disturbances, PhysicsParams
from .scene import ROBOT_RADIUS, Scene, task_geometry

#: the fields of a sensor's detections record that a controller receives: measurements (the lidar's
#: estimates, returns, hits); the record's attribution to true pedestrians (``visible``, ``states``,
#: ``phantoms``) is for the record and the renderer only
SENSOR_OUTPUT = ("estimates", "returns", "hits")
_BADQPOS = int(mujoco.mjtWarning.mjWARN_BADQPOS)
_BADQVEL = int(mujoco.mjtWarning.mjWARN_BADQVEL)
_BADQACC = int(mujoco.mjtWarning.mjWARN_BADQACC)
#: MuJoCo's checks of the state it steps (``mj_checkPos``, ``mj_checkVel``, ``mj_checkAcc``): on a NaN,
#: Inf or huge value each warns and resets ``data``; one of these counts going up is a fault
_BAD_STATE = (
    ("mjWARN_BADQPOS", _BADQPOS, "position"),
    ("mjWARN_BADQVEL", _BADQVEL, "velocity"),
    ("mjWARN_BADQACC", _BADQACC, "acceleration"),
)
#: MuJoCo's own warning texts (its default handler prints them and appends them to MUJOCO_LOG.TXT in
#: the working directory): kept here, logged, and quoted in the fault they cause
_MUJOCO_WARNINGS: list[str] = []


def _mujoco_warning(message) -> None:
    import logging

    text = message.decode() if isinstance(message, bytes) else str(message)
    del _MUJOCO_WARNINGS[:-9]
    _MUJOCO_WARNINGS.append(text)
    logging.getLogger("nomj.mujoco").warning(text)


if mujoco.get_mju_user_warning() is None:
    mujoco.set_mju_user_warning(_mujoco_warning)


@dataclass(frozen=True)
class EpisodeConfig:
    """Rates, limits and tolerances of an episode (SI seconds unless stated)."""

    control_dt: float = 0.05
    max_time: float = 60.0
    goal_tolerance: float = 0.03
    #: ``free``: the world waits while the controller computes (the paper's setting); ``measured``:
    #: a command takes effect after the controller's own wall time x ``compute_scale`` has passed in
    #: simulated time, the robot meanwhile executing what it was doing (braking at the start);
    #: ``modelled``: the same, with each call's cost from ``compute_model`` (deterministic)
    compute: str = "free"
    compute_scale: float = 1.0
    #: ``modelled``: ``(work, replanned) -> seconds`` of one act call (:class:`nomj.compute.ComputeModel`)
    compute_model: object = None
    #: end the episode on a collision or on leaving the arena (False: simulate on, e.g. to measure tracking)
    stop_on_collision: bool = True
    seed: int = 0
    #: the most wall-clock seconds one controller call (reset or act) may take; past it the episode
    #: ends as a fault (:mod:`nomj.sim.guard`)
    call_limit: float = 30.0

    def __post_init__(self):
        if self.compute not in COMPUTE_MODES:
            raise ValueError(f"compute: must be one of {', '.join(COMPUTE_MODES)}, got {self.compute!r}")
        if not (self.compute_scale > 0 and math.isfinite(self.compute_scale)):
            raise ValueError(f"compute_scale: must be a finite number > 0, got {self.compute_scale!r}")
        if self.compute == "modelled" and self.compute_model is None:
            raise ValueError("compute_model: compute = 'modelled' needs a calibrated model (nomj.compute.model_for)")
        if isinstance(self.call_limit, bool) or not (
            isinstance(self.call_limit, (int, float)) and math.isfinite(self.call_limit) and self.call_limit > 0
        ):
            raise ValueError(f"call_limit: must be a finite number of seconds > 0, got {self.call_limit!r}")
        if not (self.control_dt > 0 and self.max_time > 0 and self.goal_tolerance > 0):
            raise ValueError(
                "control_dt/max_time/goal_tolerance: must be > 0, got "
                f"{self.control_dt}, {self.max_time}, {self.goal_tolerance}"
            )


@dataclass
class EpisodeResult:
    metrics: dict
    records: list[dict]
    plans: list[dict]
    replan_latencies: list[float] = field(default_factory=list)


def robot_state(scene: Scene, data: mujoco.MjData, qpos=None, qvel=None) -> np.ndarray:
    """``(x, y, φ, v)`` of the robot in SI: planar position, yaw, forward speed (``qpos``, ``qvel``:
    ``data``'s arrays, when the caller holds them)."""
    qpos = data.qpos if qpos is None else qpos
    qvel = data.qvel if qvel is None else qvel
    px, py, _, w, x, y, z = qpos[scene.root_qpos : scene.root_qpos + 7].tolist()  # floats: cheap scalars
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    vx, vy = qvel[scene.root_qvel : scene.root_qvel + 2].tolist()  # world-frame linear velocity of the root
    return np.array([px, py, yaw, vx * math.cos(yaw) + vy * math.sin(yaw)])


#: ``_ROBOT_HITS[k1, k2]``: a contact between geoms of kinds k1 and k2 (``Scene.KINDS``) is the
#: robot touching a wall or a pedestrian
#: a collision is the walker's (``collision_fault``) when the robot moved below this speed, m/s, the
#: walker who touched it at least this fast toward it, and the walker does not see it; any other
#: collision is the robot's (success is the same)
AT_REST_MPS = 0.1

_ROBOT_HITS = np.zeros((5, 5), dtype=bool)
_ROBOT_HITS[1, 2:4] = _ROBOT_HITS[2:4, 1] = True


def robot_contacts(scene: Scene, data: mujoco.MjData) -> list[tuple[str, str]]:
    """(kind, geom name) of every wall or pedestrian the robot touches now."""
    ncon = data.ncon
    if ncon == 0:
        return []
    kinds = scene.geom_kind_list
    out = []
    for g1, g2 in data.contact.geom[:ncon].tolist():  # a handful: plain ints beat numpy indexing
        k1, k2 = kinds[g1], kinds[g2]
        if _ROBOT_HIT_PAIRS[k1][k2]:  # the usual step has none: wheels and casters on the floor
            other, kind = (g2, k2) if k1 == 1 else (g1, k1)
            out.append((Scene.KINDS[kind], scene.geom_label(int(other))))
    return out


_ROBOT_HIT_PAIRS = _ROBOT_HITS.tolist()


def min_clearance(
    scene: Scene, data: mujoco.MjData, x: float, y: float, pedestrians: list | None = None
) -> tuple[float, str | None, float]:
    """Smallest gap (m) between the robot's footprint disc and any wall box or pedestrian cylinder,
    its name, and the smallest gap to a wall alone (inf without walls). ``pedestrians``: their
    positions ``[[x, y], ...]`` when the caller has read them (else from ``data``)."""
    best_d2, best_i = math.inf, -1
    for i, (xl, xr, yb, yt) in enumerate(scene.wall_box_tuples):  # a few boxes: plain floats beat numpy
        dx = xl - x if x < xl else x - xr if x > xr else 0.0
        dy = yb - y if y < yb else y - yt if y > yt else 0.0
        d2 = dx * dx + dy * dy
        if d2 < best_d2:
            best_d2, best_i = d2, i
    best = wall = math.sqrt(best_d2) - ROBOT_RADIUS if best_i >= 0 else math.inf
    name = f"wall_{best_i}" if best_i >= 0 else None
    if pedestrians is None:
        pedestrians = data.mocap_pos[list(scene.pedestrian_mocap), :2].tolist() if scene.pedestrian_mocap else []
    radii = scene.pedestrian_radii
    for j, (cx, cy) in enumerate(pedestrians):
        gap = math.hypot(x - cx, y - cy) - ROBOT_RADIUS - radii[j]
        if gap < best:
            best, name = gap, f"ped_{j}"
    return best, name, wall


class Simulation:
    """The one step loop: MuJoCo physics, the scenario's mismatch, sensing, terminations, records.

    :func:`run_episode` drives it with a controller, :class:`nomj.envs.DeliveryEnv` with an agent's
    actions; both get the same physics, disturbances, observations and terminations.

    * :meth:`reset` applies the physics, places the robot and returns the first
      :class:`Observation`;
    * :meth:`step` applies wheel commands (command noise, action delay), pushes, floor patches and
      pedestrian motion, advances one control period and returns the next observation, or None
      when the episode ended (:attr:`termination`).

    Each control step appends one record (:attr:`records`); the record of the last step has no
    command. Disturbances (:class:`~nomj.sim.physics.Disturbances`) act here, each at one place:
    state noise on the measurement, dropout and stuck tracks on the detections, the observation
    delay on what the controller receives, command noise then the action delay on the command,
    pushes as ``xfrc_applied`` on the chassis, patches as the floor's friction under the robot.
    Every random stream is seeded from ``config.seed`` and its own index, so switching one
    disturbance on never changes the draws of another.
    """

    def __init__(
        self,
        scene: Scene,
        physics: PhysicsParams = NOMINAL,
        disturbances: Disturbances = CLEAN,
        config: EpisodeConfig = EpisodeConfig(),
        sensor=None,
        pedestrian_motion=None,
    ):
        self.scene, self.physics, self.disturbances, self.config = scene, physics, disturbances, config
        self.sensor, self.pedestrian_motion = sensor, pedestrian_motion

    # -- setup ------------------------------------------------------------------------------
    def reset(self) -> Observation | None:
        scene, config, dist = self.scene, self.config, self.disturbances
        self.physics.apply(scene)
        self.model = scene.model
        self.data = mujoco.MjData(self.model)
        mujoco.mj_forward(self.model, self.data)
        if self.sensor is not None and hasattr(self.sensor, "reset"):
            self.sensor.reset()
        if self.pedestrian_motion is not None and hasattr(self.pedestrian_motion, "reset"):
            self.pedestrian_motion.reset()
        rngs = [np.random.default_rng([config.seed, k]) for k in range(4)]
        self._rng_state, self._rng_cmd, self._rng_det, self._rng_push = rngs
        self.walls, self.bumps, _, self.target = task_geometry(scene.task)
        # what the controller is handed of the map: its own copies (the harness reads its originals)
        self._walls_out, self._bumps_out = copy.deepcopy((self.walls, self.bumps))
        self.substeps = max(1, int(round(config.control_dt / self.model.opt.timestep)))
        # the time limit on MuJoCo's clock, a sum of timesteps (1,900 periods of 0.05 s read 94.99999999998 s):
        # within half a timestep of the limit is the limit, so an episode never runs a period past it
        self._t_end = config.max_time - 0.5 * self.model.opt.timestep
        self.control_dt = self.substeps * self.model.opt.timestep
        self._ctrl_range = tuple(float(v) for v in self.model.actuator_ctrlrange[scene.wheel_actuators[0]])
        self.patches = slip_patches(scene, dist)
        self._on_patch = False
        self._pending_cmds: list[np.ndarray] = []
        self._observations: list[Observation] = []
        self._last_reported: list[Bump] = []
        self._push_steps, self._push = 0, np.zeros(2)
        self._push_p = 1.0 - math.exp(-dist.push_rate * self.control_dt) if dist.push_force > 0 else 0.0
        self._push_len = max(1, int(round(dist.push_duration / self.control_dt)))
        self._ped_rows = list(scene.pedestrian_mocap)
        self._wheels = list(scene.wheel_actuators)
        # mjData's arrays, read once here: each attribute access builds a new numpy view (~2-5 µs),
        # and the per-step code reads them a dozen times; these views stay valid as long as ``data``
        self._qpos, self._qvel, self._mocap_pos = self.data.qpos, self.data.qvel, self.data.mocap_pos
        self._ctrl, self._warnings = self.data.ctrl, self.data.warning.number
        self._wheel0, self._wheel1 = (int(i) for i in self._wheels)
        self.records: list[dict] = []
        self.last_command = [0.0, 0.0]  # the wheel speeds of the last step() call, as the controller gave them
        self.termination: str | None = None
        self.fault: str | None = None
        self.collision_with: str | None = None
        self.collision_fault: str | None = None
        self.min_clear, self.min_clear_with = math.inf, None
        self.min_wall = self.min_ped = self.min_ttc = math.inf
        self.personal_s, self._ped_prev = 0.0, None
        self.ped_wall_steps = 0  # control steps in which a pedestrian's disc overlapped a wall
        self._wall_bounds = np.array([w.as_tuple() for w in self.walls], dtype=float).reshape(-1, 4)
        self.path_len, self._last_xy = 0.0, None
        self.seen: dict[int, tuple[float, float]] = {}  # pedestrian -> (time, distance) of its first detection
        self.pushes = 0
        self.steps = 0
        self.fault_time: float | None = None  # the episode's time when the physics failed
        return self.observe()

    # -- one control step -------------------------------------------------------------------
    def observe(self) -> Observation | None:
        """Record the current state; end the episode or return what the controller sees now."""
        scene, data, config = self.scene, self.data, self.config
        units = scene.units
        L = units.length
        t = data.time
        qpos = self._qpos
        s_si = robot_state(scene, data, qpos, self._qvel)
        # after a step the physics' health was checked (a fault); this catches a start that is not finite
        if not self.records and not math.isfinite(float(qpos.sum() + self._qvel.sum())):
            self.termination = "nan"
            return None
        sx, sy, syaw, sv = s_si.tolist()
        xy = (sx, sy)
        if self._last_xy is not None:
            self.path_len += math.hypot(xy[0] - self._last_xy[0], xy[1] - self._last_xy[1])
        self._last_xy = xy
        contacts = robot_contacts(scene, data)
        if self._ped_rows:  # one read a step, in plain floats (numpy's fancy indexing costs ~5 µs)
            mocap = self._mocap_pos.tolist()
            ped = [mocap[r][:2] for r in self._ped_rows]
        else:
            ped = []
        gap, gap_with, wall_gap = min_clearance(scene, data, xy[0], xy[1], ped)
        if gap < self.min_clear:
            self.min_clear, self.min_clear_with = gap, gap_with
        self.min_wall = min(self.min_wall, wall_gap)
        self._safety(ped, sx, sy, syaw, sv)
        state_paper = [sx / L, sy / L, syaw, sv / units.speed]
        dist_goal = math.hypot(state_paper[0] - self.target[0], state_paper[1] - self.target[1])
        record = {
            "t": round(t, 6),
            "qpos": qpos.tolist(),
            "state": state_paper,
            "dist_goal": dist_goal,
            "contacts": contacts,
            "min_clearance": gap if gap_with is not None else None,
        }
        if self._ped_rows:
            record["pedestrians"] = ped
            if self.pedestrian_motion is not None:  # standing ones were placed clear of the walls
                inside = wall_overlaps(
                    self._mocap_pos[self._ped_rows, :2], scene.pedestrian_radii, self._wall_bounds, L
                )
                if inside:
                    self.ped_wall_steps += 1
                    record["pedestrians_in_walls"] = inside
        self.records.append(record)
        if contacts and config.stop_on_collision:
            self.collision_with = contacts[0][1]
            self.collision_fault = self._fault_of(contacts[0][1], ped)
            self.termination = "collision"
        elif dist_goal <= config.goal_tolerance:
            self.termination = "goal"
        elif config.stop_on_collision and not (
            scene.arena[0] <= xy[0] <= scene.arena[1] and scene.arena[0] <= xy[1] <= scene.arena[1]
        ):
            self.termination = "left_arena"
        elif t >= self._t_end:
            self.termination = "timeout"
        if self.termination:
            return None
        dist = self.disturbances
        measured = s_si
        if dist.state_noise:
            measured = s_si.copy()
            measured[:3] += self._rng_state.normal(0.0, dist.state_noise, 3)
        if self.sensor is not None:
            visible, detections = self.sensor(scene, data, measured)
            for j in detections.get("visible", ()):
                if j not in self.seen:
                    c = data.mocap_pos[scene.pedestrian_mocap[j], :2]
                    self.seen[j] = (float(t), math.hypot(xy[0] - c[0], xy[1] - c[1]))
            visible = self._disturb_detections(list(visible), record)
        elif self._ped_rows and self.pedestrian_motion is not None:  # full information, where they are now
            pos = data.mocap_pos[self._ped_rows, :2] / L
            visible = tuple(dataclasses.replace(b, center=(float(p[0]), float(p[1]))) for b, p in zip(self.bumps, pos))
            detections = {}
        else:
            visible, detections = self._bumps_out, {}
        record["detections"] = detections
        state_obs = np.array(state_paper) if measured is s_si else units.state_to_paper(measured)
        obs = Observation(
            t=t,
            state=state_obs,
            state_si=measured,
            target=self.target,
            walls=self._walls_out,
            bumps=tuple(visible),
            # what the sensor measured, not which true pedestrian it was (that is for the record)
            detections={k: v for k, v in detections.items() if k in SENSOR_OUTPUT},
        )
        if dist.observation_delay:
            self._observations.append(obs)
            if len(self._observations) > dist.observation_delay + 1:
                self._observations.pop(0)
            old = self._observations[0]  # k steps ago (the first observation until k steps have passed)
            obs = dataclasses.replace(old, t=t)
            record["observed_t"] = old.t
        return handout(obs)

    #: a pedestrian's personal space (m, disc to disc): time spent closer is counted (``personal_space_s``)
    PERSONAL_SPACE_M = 0.5
    #: time-to-collision horizon, s: a pedestrian the robot would reach later than this is no threat
    TTC_HORIZON_S = 10.0

    def _safety(self, pos: list, x: float, y: float, yaw: float, v: float) -> None:
        """Per control step: the closest pedestrian (disc to disc), time inside a pedestrian's
        personal space, and the time to collision with each pedestrian if both kept their velocities
        (robot: its heading and speed; pedestrian: its motion since the last step). ``pos``: the
        pedestrians' positions (m), ``[[x, y], ...]`` (plain floats: a few pedestrians, cheap scalars)."""
        scene = self.scene
        if not self._ped_rows:
            return
        prev, self._ped_prev = self._ped_prev, pos
        dt = self.control_dt
        rvx, rvy = v * math.cos(yaw), v * math.sin(yaw)
        close = False
        radii = scene.pedestrian_radii
        for j, (px, py) in enumerate(pos):
            rx, ry = px - x, py - y
            reach = ROBOT_RADIUS + radii[j]
            dist = math.hypot(rx, ry)
            gap = dist - reach
            if gap < self.min_ped:
                self.min_ped = gap
            close |= gap < self.PERSONAL_SPACE_M
            # the pedestrian's velocity (its motion since the last step) relative to the robot
            if prev is not None:
                wx, wy = (px - prev[j][0]) / dt - rvx, (py - prev[j][1]) / dt - rvy
            else:
                wx, wy = -rvx, -rvy
            a, b, c = wx * wx + wy * wy, rx * wx + ry * wy, dist * dist - reach * reach
            if c <= 0:
                self.min_ttc = 0.0
            elif a > 1e-12 and b < 0 and b * b - a * c >= 0:  # approaching, and the discs will meet
                ttc = (-b - math.sqrt(b * b - a * c)) / a
                if ttc <= self.TTC_HORIZON_S:
                    self.min_ttc = min(self.min_ttc, ttc)
        if close and self.records:
            self.personal_s += self.control_dt

    def _disturb_detections(self, visible: list, record: dict) -> list:
        dist = self.disturbances
        if dist.detection_dropout:
            keep = self._rng_det.random(len(visible)) >= dist.detection_dropout
            if not keep.all():
                record["dropped"] = int((~keep).sum())
            visible = [b for b, k in zip(visible, keep) if k]
        if dist.detection_stuck and self._last_reported:
            stuck = self._rng_det.random(len(visible)) < dist.detection_stuck
            old = np.array([b.center for b in self._last_reported])
            for i in np.flatnonzero(stuck):
                b = visible[i]
                d = np.hypot(*(old - np.asarray(b.center)).T)
                k = int(np.argmin(d))
                if d[k] < 0.1:  # the same track (within 1 m): report where it was last reported
                    visible[i] = dataclasses.replace(b, center=self._last_reported[k].center)
                    record["stuck"] = record.get("stuck", 0) + 1
        self._last_reported = list(visible)
        return visible

    def step(
        self, wheel_speeds, info: dict | None = None, clip: bool = False, late_substeps: int = 0
    ) -> Observation | None:
        """Apply wheel speeds (rad/s, left/right) for one control period; the next observation.

        ``late_substeps``: the command takes effect only after this many physics steps of the period
        (the controller was still computing: compute mode ``measured``); until then the wheels keep
        the command applied before. A command that is not two finite numbers ends the episode as a
        ``fault`` (step and value in the reason); one outside the actuator's range too, unless
        ``clip`` (saturate it)."""
        scene, data, dist = self.scene, self.data, self.disturbances
        record = self.records[-1]
        try:
            cmd = np.asarray(wheel_speeds, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            cmd = None
        c0, c1 = cmd.tolist() if cmd is not None and cmd.shape == (2,) else (math.nan, math.nan)
        cmd_list = self.last_command = [c0, c1]
        if cmd is None or cmd.shape != (2,) or not (math.isfinite(c0) and math.isfinite(c1)):
            shown = (
                cmd.tolist()
                if cmd is not None
                else wheel_speeds
                if isinstance(wheel_speeds, str)
                else repr(wheel_speeds)
            )
            kind = "malformed" if cmd is None or cmd.shape != (2,) else "non-finite"
            self.end_with_fault(
                f"step {self.steps} (t = {self.data.time:.2f} s): the controller returned a {kind} "
                f"wheel command {shown} (expected 2 finite wheel speeds, rad/s)"
            )
            return None
        lo, hi = self._ctrl_range
        if not (lo <= c0 <= hi and lo <= c1 <= hi):
            if not clip:
                self.end_with_fault(
                    f"step {self.steps} (t = {self.data.time:.2f} s): wheel command {cmd.tolist()} "
                    f"outside the actuator range [{lo:g}, {hi:g}] rad/s (an Action with clip=True "
                    "saturates instead)"
                )
                return None
            cmd_list = [min(max(c0, lo), hi), min(max(c1, lo), hi)]
            record["clipped"] = True
        if dist.command_noise:
            cmd_list = (np.asarray(cmd_list) + self._rng_cmd.normal(0.0, dist.command_noise, 2)).tolist()
        self._pending_cmds.append(cmd_list)  # plain floats: two numbers, no numpy on the hot path
        applied = self._pending_cmds.pop(0) if len(self._pending_cmds) > dist.action_delay else [0.0, 0.0]
        held = min(max(int(late_substeps), 0), self.substeps)
        ctrl, w0, w1 = self._ctrl, self._wheel0, self._wheel1
        if not held:
            ctrl[w0], ctrl[w1] = applied
        record["cmd"] = cmd_list
        record["applied"] = list(applied)
        if info:  # the controller's extras (plain JSON, read by _accept), never over the harness's fields
            record.update({k: v for k, v in info.items() if k not in RECORD_FIELDS})
        if self._push_p:
            if self._push_steps == 0 and self._rng_push.random() < self._push_p:
                ang = self._rng_push.uniform(0, 2 * math.pi)
                self._push = dist.push_force * np.array([math.cos(ang), math.sin(ang)])
                self._push_steps = self._push_len
                self.pushes += 1
            data.xfrc_applied[scene.robot_body, :2] = self._push if self._push_steps else 0.0
            if self._push_steps:
                record["push"] = self._push.tolist()
                self._push_steps -= 1
        if self.patches is not None:
            x, y = self._last_xy
            inside = bool(
                np.any(
                    (self.patches[:, 0] <= x)
                    & (x <= self.patches[:, 1])
                    & (self.patches[:, 2] <= y)
                    & (y <= self.patches[:, 3])
                )
            )
            if inside != self._on_patch:
                PhysicsParams.set_friction(scene, dist.slip_friction if inside else self.physics.floor_friction)
                self._on_patch = inside
            if inside:
                record["on_patch"] = True
        if self.pedestrian_motion is not None and scene.pedestrian_mocap:
            motion = self.pedestrian_motion
            t_next = data.time + self.control_dt
            pos = motion.positions(t_next, self._last_xy) if hasattr(motion, "positions") else motion(t_next)
            self._mocap_pos[self._ped_rows, :2] = np.asarray(pos, dtype=float).reshape(len(self._ped_rows), 2)
        w = self._warnings
        warned = (int(w[_BADQPOS]), int(w[_BADQVEL]), int(w[_BADQACC]))
        t_before = data.time
        if held:  # the previous command for the first `held` physics steps, then the new one
            record["late_substeps"] = held
            mujoco.mj_step(self.model, data, nstep=held)
            ctrl[w0], ctrl[w1] = applied
        if self.substeps - held:
            mujoco.mj_step(self.model, data, nstep=self.substeps - held)
        self.steps += 1
        health = self._physics_health(t_before, warned)
        if health is not None:
            self.end_with_fault(health)
            self.fault_time = t_before  # the clock MuJoCo reset is not the episode's
            return None
        return self.observe()

    def _physics_health(self, t_before: float, warned: tuple[int, int, int]) -> str | None:
        """Why the physics can no longer be trusted after this step, or None. MuJoCo answers a
        NaN, Inf or huge position, velocity or acceleration by resetting ``data`` (a warning, the
        clock back at 0, the robot at its start): that is a fault of the simulation, never a step of
        the episode. ``warned``: the three warnings' counts before the step."""
        data, w = self.data, self._warnings
        if (int(w[_BADQPOS]), int(w[_BADQVEL]), int(w[_BADQACC])) != warned:  # the message only for a fault
            where = f"step {self.steps} (t = {t_before:.3f} s)"
            name, k, what = next(b for b, n in zip(_BAD_STATE, warned) if int(w[b[1]]) > n)
            return (
                f"{where}: physics unstable: MuJoCo found a NaN, Inf or huge {what} ({name}, "
                f"in dof {int(data.warning[k].lastinfo)}) and reset the simulation"
                + (f" ({_MUJOCO_WARNINGS[-1].strip()})" if _MUJOCO_WARNINGS else "")
                + (f"; a push of {self.disturbances.push_force:g} N was acting" if self._push_steps else "")
            )
        if not data.time > t_before:
            return f"step {self.steps} (t = {t_before:.3f} s): physics clock did not advance ({t_before:.6f} -> {data.time:.6f} s)"
        # MuJoCo's checks reset a state that is not finite before it could be stepped; this holds the
        # step loop to it without numpy's reductions (~3 µs each): a sum of floats is NaN or inf if any is
        if not math.isfinite(sum(self._qpos.tolist()) + sum(self._qvel.tolist())):
            if not (np.isfinite(self._qpos).all() and np.isfinite(self._qvel).all()):
                return f"step {self.steps} (t = {t_before:.3f} s): physics state is not finite"
        return None

    def _fault_of(self, hit: str, ped) -> str:
        """``walker`` when ``hit`` is a walker who does not see the robot (a crowd's inattentive ones,
        every constant-velocity one) and who walked into a robot that stood: the robot's speed before
        the control period that ended in the contact was below ``AT_REST_MPS`` (after it, the contact's
        push or stop is in it) and the walker moved at least that fast over the period, toward the
        robot; else ``robot``."""
        motion = self.pedestrian_motion
        if not hit.startswith("ped_") or motion is None or len(self.records) < 2:
            return "robot"  # a wall, pedestrians that stand still, or a contact at the start
        sees = getattr(motion, "sees", None)
        j = int(hit[4:])
        if sees is None or j >= len(sees) or bool(sees[j]):
            return "robot"
        before, now = self.records[-2], self.records[-1]
        dt = now["t"] - before["t"]
        if dt <= 0 or "pedestrians" not in before:
            return "robot"
        units = self.scene.units
        r0 = np.array(before["state"][:2]) * units.length
        w0, w1 = np.array(before["pedestrians"][j], dtype=float), np.array(ped[j], dtype=float)
        robot_speed = abs(float(before["state"][3])) * units.speed  # the speed it had, not the push's
        walker_v = (w1 - w0) / dt  # a walker's body is placed, never pushed
        toward = float(np.dot(walker_v, r0 - w0)) > 0.0
        walked = float(np.hypot(*walker_v)) >= AT_REST_MPS and toward
        return "walker" if robot_speed < AT_REST_MPS and walked else "robot"

    def end_with_fault(self, message: str) -> None:
        self.termination, self.fault = "fault", message

    def metrics(self) -> dict[str, Any]:
        final = self.records[-1] if self.records else None
        termination = self.termination or "timeout"
        t = float(self.data.time if self.fault_time is None else self.fault_time)
        return {
            "termination": termination,
            "success": termination == "goal",
            "collision": termination == "collision",
            "collision_with": self.collision_with,
            "collision_fault": self.collision_fault,
            "time_to_goal_s": t if termination == "goal" else None,
            "sim_time_s": t,
            "path_length_m": self.path_len,
            "min_clearance_m": None if self.min_clear == math.inf else float(self.min_clear),
            "min_clearance_with": self.min_clear_with,
            "final_distance": final["dist_goal"] if final else None,
            "final_state": final["state"] if final else None,
            "control_steps": self.steps,
            "fault": self.fault,
            "interaction": (len(self.seen) > 0) if self.sensor is not None else None,
            "pedestrians_seen": sorted(self.seen),
            "first_detection_t": min((v[0] for v in self.seen.values()), default=None),
            "first_detection_distance_m": min(self.seen.values())[1] if self.seen else None,
            "pushes": self.pushes,
            "slip_patches": self.patches.tolist() if self.patches is not None else None,
            "min_wall_clearance_m": None if self.min_wall == math.inf else float(self.min_wall),
            "closest_pedestrian_m": None if self.min_ped == math.inf else float(self.min_ped),
            "personal_space_s": float(self.personal_s) if self._ped_rows else None,
            "min_ttc_s": None if self.min_ttc == math.inf else float(self.min_ttc),
            "pedestrians": len(self._ped_rows),
            # moving pedestrians: control steps in which one's disc overlapped a wall (a crowd model: 0)
            "pedestrian_wall_steps": self.ped_wall_steps if self.pedestrian_motion is not None else None,
            **path_quality(self.records),
        }


def slip_patches(scene: Scene, disturbances: Disturbances) -> np.ndarray | None:
    """SI boxes ``[x0, x1, y0, y1]`` of the slippery patches: centred at fractions ``k/(n+1)`` of the
    walls-only route from start to target (where the robot drives; a function of the task alone)."""
    if not disturbances.slip_friction or not disturbances.slip_patches:
        return None
    from nomj.problems.paths import point_at_fraction, shortest_path

    walls, _, x0, target = task_geometry(scene.task)
    try:
        path = shortest_path(x0[:2], target[:2], walls, 0.05)
    except ValueError:  # no route: a straight line
        path = np.array([x0[:2], target[:2]])
    n, h = disturbances.slip_patches, disturbances.slip_patch_size / 2
    centres = [point_at_fraction(path, (k + 1) / (n + 1))[0] for k in range(n)]
    L = scene.units.length
    return np.array([[c[0] - h, c[0] + h, c[1] - h, c[1] + h] for c in centres]) * L
