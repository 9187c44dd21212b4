"""Run one episode: MuJoCo physics at its timestep, a controller at its rate, everything recorded.

The runner knows the sim interface only: it hands a controller an :class:`Observation` every
control period and applies the wheel speeds of the returned :class:`Action`. What a controller
does inside (track a fixed plan, replan with an operator or an NLP) is its own business.

Per control step it records the robot's pose, the wheel commands, robot contacts (which object),
the clearance to every wall and pedestrian, and every new plan. The episode ends on the first of:
``goal`` (within ``goal_tolerance`` of the target position, paper units), ``collision`` (a robot
geom touches a wall or a pedestrian), ``left_arena`` (the robot's footprint left the unit square,
the paper's domain, i.e. its centre is more than ``ROBOT_RADIUS`` outside: possible only in the
families without a room; the paper's unicycle: it left the floor, :attr:`Scene.arena`), ``nan`` (non-finite state),
``fault`` (the controller raised, ran over its call limit or answered something that is not a
valid :class:`Action`; the message is kept), or ``timeout``. Nothing already recorded is lost on a fault.

The controller is code nomj does not trust (:mod:`nomj.sim.guard`): each of its calls runs under
guard, and what it is handed is its own — every :class:`Observation` and the :class:`TaskInfo` are
copies, so that success, termination, distances and every metric are computed from the
simulation's own state, whatever the controller writes into what it was given. What it answers is
read once into the harness's own data (the wheel command, the plan, the ``info`` extras that do not
name a field of the record).

The metrics also say whether the robot met a pedestrian: ``interaction`` (a pedestrian became
visible to the sensor; None without a sensor), when (``first_detection_t``), how far away
(``first_detection_distance_m``, centre to centre) and which (``pedestrians_seen``).
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import gc
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from nomj.plan import Plan
from nomj.problems.tasks import Bump, task_from_dict

from .crowd import wall_overlaps
from .guard import ControllerFault, Guard, InvalidAction, user_interrupts
from .interface import Action, Observation, TaskInfo, known_task, robot_limits  # noqa: F401 (the loop's types)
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
#: how a controller's compute time relates to simulated time (:class:`EpisodeConfig` ``compute``)
COMPUTE_MODES = ("free", "measured", "modelled")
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


def _handout(obs: Observation) -> Observation:
    """The controller's copy of an observation: arrays and the detections' values copied, so that
    nothing it writes reaches the simulation, its records or a later observation (the walls and
    pedestrians are frozen values; the static ones are the controller's own copies, made at reset)."""
    det = obs.detections
    return Observation(
        obs.t,
        obs.state.copy(),
        obs.state_si.copy(),
        obs.target.copy(),
        obs.walls,
        obs.bumps,
        {k: copy.deepcopy(v) for k, v in det.items()} if det else {},
    )


#: the fields of a step record that the harness writes (and ``type``, the line's kind in
#: ``episode.jsonl``): a controller's ``Action.info`` extras never set them
RECORD_FIELDS = frozenset(
    {
        "type", "t", "qpos", "state", "dist_goal", "contacts", "min_clearance", "pedestrians",
        "pedestrians_in_walls", "detections", "dropped", "stuck", "observed_t", "act_s", "work", "replanned",
        "compute_s", "busy", "cmd", "applied", "clipped", "late_substeps", "push", "on_patch",
    }
)  # fmt: skip


#: the JSON scalars (exact types: a subclass could run code when the run is written)
_ATOMS = frozenset({bool, int, float, str, type(None)})


def _plain(v, depth: int = 0):
    """``v`` as plain JSON data, or raise TypeError: what a record may hold of a controller's
    extras (no objects whose code would run when the run is written). Lists of scalars (the usual
    extra) take one pass."""
    t = type(v)
    if t in _ATOMS:
        return v
    if t is list or t is tuple:
        if all(type(x) in _ATOMS for x in v):
            return list(v)
        if depth < 8:
            return [_plain(x, depth + 1) for x in v]
    if isinstance(v, (np.floating, np.integer, np.bool_)):
        return v.item()
    if t is np.ndarray and v.dtype.kind in "biuf":
        return v.tolist()
    if t is dict and depth < 8 and all(type(k) is str for k in v):
        return {k: _plain(x, depth + 1) for k, x in v.items()}
    raise TypeError(f"a {t.__name__} (the extras are plain JSON: numbers, strings, booleans, lists, dicts)")


#: the scalar fields of a :class:`Plan` as recorded (states and controls are arrays, extra a dict)
_PLAN_SCALARS = ("horizon", "cost", "source", "status", "success", "iterations", "wall_s")


def _accept(action):
    """The harness's own reading of a controller's answer: ``(wheel command, plan record, plan
    states, replanned, info, clip)``, every value read out of the controller's objects into plain
    data; :class:`~nomj.sim.guard.InvalidAction` naming the field for anything that is not a valid
    :class:`Action`."""
    if type(action) is not Action and not isinstance(action, Action):
        raise InvalidAction(f"a {type(action).__name__}, not an Action")
    raw = action.wheel_speeds
    if type(raw) is np.ndarray and raw.dtype.kind == "f":  # step() reads it into plain floats at once
        wheels = raw
    else:  # numbers only: strings, booleans and objects are a malformed command, reported by step()
        try:
            arr = np.array(raw)
        except (TypeError, ValueError):
            arr = None
        wheels = arr.astype(float) if arr is not None and arr.dtype.kind in "iuf" else repr(raw)
    replanned, clip, plan, info = action.replanned, action.clip, action.plan, action.info
    if type(replanned) is not bool or type(clip) is not bool:
        for name, v in (("replanned", replanned), ("clip", clip)):
            if not isinstance(v, (bool, np.bool_)):
                raise InvalidAction(f"Action.{name}: must be True or False, got a {type(v).__name__}")
    if type(info) is not dict:
        raise InvalidAction(f"Action.info: must be a dict, got a {type(info).__name__}")
    extras = {}
    for k, v in info.items():
        if type(k) is not str:
            raise InvalidAction(f"Action.info: keys must be strings, got {k!r}")
        try:
            extras[k] = _plain(v)
        except TypeError as exc:
            raise InvalidAction(f"Action.info[{k!r}]: {exc}") from None
    record = states = None
    if plan is not None:
        if not isinstance(plan, Plan):
            raise InvalidAction(f"Action.plan: must be a nomj.plan.Plan or None, got a {type(plan).__name__}")
        try:
            states = np.array(plan.states, dtype=float)
            controls = np.array(plan.controls, dtype=float)
        except (TypeError, ValueError):
            raise InvalidAction("Action.plan: states and controls must be arrays of numbers") from None
        if states.ndim != 2 or states.shape[0] < 1 or states.shape[1] < 2:  # non-finite values are recorded (as null)
            raise InvalidAction(f"Action.plan.states: must be rows of (x, y, ...) states, got shape {states.shape}")
        h = plan.horizon
        if type(h) is bool or not isinstance(h, (int, float, np.floating)) or not (math.isfinite(h) and h > 0):
            raise InvalidAction(f"Action.plan.horizon: must be a finite number > 0, got {h!r}")
        try:
            record = {k: _plain(getattr(plan, k)) for k in _PLAN_SCALARS}
            record["extra"] = _plain(plan.extra)
        except TypeError as exc:
            raise InvalidAction(f"Action.plan: {exc}") from None
        record["controls"], record["states"] = controls.tolist(), states.tolist()
    return wheels, record, states, bool(replanned), extras, bool(clip)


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
        return _handout(obs)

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


def path_quality(records: list[dict], smooth_s: float = 0.25) -> dict:
    """Comfort of the executed path: ``turning_rad`` (the total absolute heading change: a straight
    drive turns 0, every weave adds) and ``jerk_rms_mps3`` (RMS of the forward jerk, the speed's second
    derivative at the control rate after a moving average of ``smooth_s``: the measured speed on
    contacts jitters step to step)."""
    if len(records) < 5:
        return {"turning_rad": None, "jerk_rms_mps3": None}
    t = np.array([r["t"] for r in records])
    yaw = np.unwrap([r["state"][2] for r in records])  # the recorded yaw (robot_state), in [-π, π]
    dt = float(np.median(np.diff(t)))
    xy = np.array([r["qpos"][:2] for r in records])  # SI
    speed = np.hypot(*np.diff(xy, axis=0).T) / np.maximum(np.diff(t), 1e-9)
    k = max(1, int(round(smooth_s / max(dt, 1e-9))))
    if len(speed) > k:
        speed = np.convolve(speed, np.ones(k) / k, mode="valid")
    jerk = np.diff(speed, 2) / dt**2 if len(speed) > 2 else np.zeros(1)
    return {"turning_rad": float(np.abs(np.diff(yaw)).sum()), "jerk_rms_mps3": float(np.sqrt(np.mean(jerk**2)))}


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


def plan_gaps(records: list[dict], plans: list[dict], units, states: list | None = None) -> dict:
    """The plan-vs-physics gap: for each plan, the distance (m) between its predicted positions and
    the executed ones over the part of it that was followed (from its start to the next plan or
    its horizon, whichever comes first), at the control steps; max and mean over all plans. For
    an episode with a single plan (open loop), also the final deviation: the distance between the
    plan's final predicted position and where the robot was at the plan's horizon (or when the
    episode ended, if earlier). Plans and records share the sim clock; plans live in paper units,
    converted with the scene's ``units``. ``states``: the plans' state arrays when the caller holds
    them (the step loop: the same numbers as ``plans[i]["states"]``, without reading the lists back).
    The records' clock is increasing: a plan's steps are one slice of them."""
    if not plans or not records:
        return {"gap_max_m": None, "gap_mean_m": None, "gap_final_m": None}
    length = units.length
    t_rec = np.array([r["t"] for r in records])
    x_rec = np.array([r["state"][0] for r in records])
    y_rec = np.array([r["state"][1] for r in records])
    gaps = []
    final = None
    for i, p in enumerate(plans):
        xs = np.asarray(p["states"] if states is None else states[i], dtype=float)
        t_grid = units.to_si_time(np.arange(len(xs)) * p["horizon"] / max(len(xs) - 1, 1))
        t0 = p["t"]
        t_end = t0 + t_grid[-1]
        if i + 1 < len(plans):
            t_end = min(t_end, plans[i + 1]["t"])
        # the records with t0 - 1e-9 <= t <= t_end + 1e-9
        lo = int(np.searchsorted(t_rec, t0 - 1e-9, side="left"))
        hi = int(np.searchsorted(t_rec, t_end + 1e-9, side="right"))
        if hi <= lo:
            continue
        tau = t_rec[lo:hi] - t0
        dx = np.interp(tau, t_grid, xs[:, 0]) - x_rec[lo:hi]
        dy = np.interp(tau, t_grid, xs[:, 1]) - y_rec[lo:hi]
        gaps.append(np.hypot(dx, dy) * length)
        if len(plans) == 1:
            final = float(np.hypot(xs[-1, 0] - x_rec[hi - 1], xs[-1, 1] - y_rec[hi - 1]) * length)
    if not gaps:
        return {"gap_max_m": None, "gap_mean_m": None, "gap_final_m": final}
    g = np.concatenate(gaps)
    return {"gap_max_m": float(g.max()), "gap_mean_m": float(g.mean()), "gap_final_m": final}


@contextlib.contextmanager
def young_gc():
    """Python's cyclic garbage collector looks only at the objects made inside the block.

    A process that has imported torch holds ~290,000 container objects; a full collection walks
    them all, and an episode's allocations (a record a step) set such collections off now and then
    (3 in 20 NO-MPC episodes, none with the block). Measured in fresh processes of 20 episodes
    (seeds 5000-5009 twice), four per mode, alternating: 0.21 s an episode with the block against
    0.25 s without; ``nomj bench latency`` prints its own side-by-side (there the two came out even
    once, with a timer around every ``mj_step``), so take it as "up to ~17 %", never a loss.
    ``gc.freeze()`` sets the objects alive at entry aside for the block; ``gc.unfreeze()`` puts
    them back at exit, so a cycle that became garbage is still collected afterwards — nothing
    leaks. Inside a block (or after a caller's own ``gc.freeze()``) it does nothing.
    """
    if gc.get_freeze_count():  # already inside one (or the caller froze): leave the freeze to it
        yield
        return
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()


def run_episode(
    scene: Scene,
    controller,
    physics: PhysicsParams = NOMINAL,
    config: EpisodeConfig = EpisodeConfig(),
    sensor=None,
    pedestrian_motion=None,
    progress: bool = False,
    disturbances: Disturbances = CLEAN,
    task_info=None,
    name: str | None = None,
) -> EpisodeResult:
    """Simulate one episode: a :class:`Simulation` driven by a controller.

    Args:
        scene: the compiled world (:func:`~nomj.sim.scene.build_scene`).
        controller: a :class:`nomj.api.Controller`: ``reset(TaskInfo)``, ``act(Observation) -> Action``.
        physics: the model's mismatch, applied to the model first.
        config: rates, limits, tolerances.
        sensor: optional ``sensor(scene, data, state_si) -> (visible bumps, detections dict)``;
            without one the controller sees every bump (full information).
        pedestrian_motion: optional ``f(t) -> (n_ped, 2)`` SI positions of the mocap pedestrians.
        progress: show a progress bar over simulated time.
        disturbances: the loop's mismatch (delays, noise, dropout, pushes, patches).
        task_info: what the controller is told at reset (:func:`nomj.eval.episodes.task_info`);
            default: a :class:`nomj.api.TaskInfo` of the scene's task, its pedestrians only
            without a sensor. The controller gets a copy.
        name: the controller as fault messages name it (default: its class name).

    Returns:
        The :class:`EpisodeResult`: metrics (with the plan-vs-physics gap), per-step records and
        every plan.
    """
    with young_gc():
        return _run_episode(
            scene, controller, physics, config, sensor, pedestrian_motion, progress, disturbances, task_info, name
        )


def _run_episode(
    scene, controller, physics, config, sensor, pedestrian_motion, progress, disturbances, task_info, name
):
    sim = Simulation(scene, physics, disturbances, config, sensor, pedestrian_motion)
    plans: list[dict] = []
    plan_states: list = []  # the plans' own state arrays, for plan_gaps
    replan_latencies: list[float] = []
    step_s: list[float] = []
    delays: list[float] = []  # measured / modelled: seconds each command took to take effect
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=round(config.max_time, 2), unit="sim s", desc="episode", leave=False)
    wall_t0 = time.perf_counter()
    obs = sim.reset()
    if task_info is None:
        task_info = TaskInfo(
            family="",
            task=known_task(scene.task, full=sensor is None),
            sensing=getattr(sensor, "kind", "full"),
            sensing_radius=getattr(sensor, "radius", 0.0),
            robot=robot_limits(),
            units=scene.units,
            control_dt=config.control_dt,
            max_time=config.max_time,
            goal_tolerance=config.goal_tolerance,
            seed=config.seed,
        )
    guard = Guard(name or type(controller).__name__, config.call_limit)
    misses = 0
    with user_interrupts(), guard:
        try:  # the controller's own copy of what it is told
            guard.call("reset", _reset, controller, copy.deepcopy(task_info))
        except ControllerFault as fault:
            sim.end_with_fault(_fault_text(fault))
            obs = None
        if obs is not None:
            misses = _drive(
                sim, controller, guard, config, obs, plans, plan_states, replan_latencies, step_s, delays, bar
            )
    measured = config.compute != "free"
    wall = time.perf_counter() - wall_t0
    if bar is not None:
        bar.close()
    metrics = sim.metrics()
    metrics.update(
        {
            "wall_time_s": wall,
            "real_time_factor": metrics["sim_time_s"] / wall if wall > 0 else None,
            "replans": len(replan_latencies),
            "plans": len(plans),
            "replan_latency_ms_p50": float(np.median(replan_latencies) * 1e3) if replan_latencies else None,
            "replan_latency_ms_p99": float(np.percentile(replan_latencies, 99) * 1e3) if replan_latencies else None,
            # the controller's compute per control step (every act call), the figure a real-time budget meets
            "step_ms_p50": float(np.median(step_s) * 1e3) if step_s else None,
            "step_ms_p99": float(np.percentile(step_s, 99) * 1e3) if step_s else None,
            "compute": config.compute,
            "compute_scale": config.compute_scale,
            # measured compute: the delay with which commands took effect, and the calls that outlasted a period
            "delay_ms_p50": float(np.median(delays) * 1e3) if delays else None,
            "delay_ms_p99": float(np.percentile(delays, 99) * 1e3) if delays else None,
            "deadline_misses": misses if measured else None,
            **plan_gaps(sim.records, plans, scene.units, plan_states),
        }
    )
    return EpisodeResult(metrics, sim.records, plans, replan_latencies)


def _reset(controller, info):  # looked up inside the guard: even the attribute is the controller's code
    controller.reset(info)


def _act(controller, obs):
    return controller.act(obs)


def _fault_text(fault: ControllerFault) -> str:
    return f"{fault}\n{fault.detail}" if fault.detail else str(fault)


def _drive(sim, controller, guard, config, obs, plans, plan_states, replan_latencies, step_s, delays, bar) -> int:
    """The control loop of :func:`run_episode`: each period the controller's ``act`` (guarded), its
    answer read into the harness's own data, the world stepped (under ``measured``/``modelled``
    compute, on the previous command while the controller computed). Returns the deadline misses."""
    from nomj.compute import take

    measured = config.compute != "free"  # the world goes on while the controller computes
    misses = 0  # measured / modelled: act calls whose compute outlasted a control period
    last_cmd = [0.0, 0.0]  # what the wheels do while the controller is busy (at rest: brake)
    while obs is not None:
        take()  # the work meter counts this call's work only
        t_act = time.perf_counter()
        try:
            action = guard.call(("act", sim.steps, obs.t), _act, controller, obs)
            wall = time.perf_counter() - t_act
            work = take()
            if work and not all(isinstance(v, (int, float)) and 0 <= v < math.inf for v in work.values()):
                # nomj's parts count up; only a controller's own count() can make a count negative or infinite
                bad = {k: v for k, v in work.items() if not (isinstance(v, (int, float)) and 0 <= v < math.inf)}
                raise ControllerFault(
                    f"controller {guard.name}: act at step {sim.steps} counted work that is not a count >= 0: {bad}"
                )
            wheels, plan, states, replanned, info, clip = guard.call(("act", sim.steps, obs.t), _accept, action)
        except ControllerFault as fault:
            sim.end_with_fault(_fault_text(fault))
            break
        step_s.append(wall)
        record = sim.records[-1]
        record["act_s"] = wall
        if work:
            record["work"] = work
        if replanned:
            replan_latencies.append(wall)
            if plan is not None:
                plans.append({"t": obs.t, "step": sim.steps, **plan})
                plan_states.append(states)
        record["replanned"] = replanned
        late = 0
        if measured:  # the world went on while the controller computed
            cost = wall if config.compute == "measured" else config.compute_model.cost(work, replanned)
            busy = cost * config.compute_scale
            delays.append(busy)
            record["compute_s"] = busy
            misses += busy > sim.control_dt
            while busy >= sim.control_dt and obs is not None:  # whole periods on the previous command
                sim.records[-1]["busy"] = True
                obs = sim.step(last_cmd, clip=True)
                busy -= sim.control_dt
            if obs is None:
                break
            late = int(math.ceil(busy / sim.model.opt.timestep - 1e-9))
        obs = sim.step(wheels, info, clip=clip, late_substeps=late)
        if sim.termination != "fault":
            lo, hi = sim._ctrl_range  # np.clip of two numbers costs more than the clamps
            c0, c1 = sim.last_command  # the command step() parsed, before any command noise
            last_cmd = [min(max(c0, lo), hi), min(max(c1, lo), hi)]
        if bar is not None and sim.steps % 25 == 0:
            bar.n = round(min(sim.data.time, config.max_time), 2)
            bar.refresh()
    return misses


def write_run(run_dir, result: EpisodeResult, task, config: dict) -> Path:
    """``metrics.json``, ``episode.jsonl`` (one record per control step, then plans), ``config.json``."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    from nomj.jsonio import dumps, write_json, write_text

    lines = [dumps({"type": "step", **r}) for r in result.records] + [
        dumps({"type": "plan", **p}) for p in result.plans
    ]
    write_text(run_dir / "episode.jsonl", "".join(line + "\n" for line in lines))
    write_json(run_dir / "config.json", {**config, "task": task.to_dict()})
    write_json(run_dir / "metrics.json", result.metrics)  # last: a run with metrics.json is complete
    return run_dir


def _check_record(r, where: str, kind: str) -> None:
    t = r.get("t")
    if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t):
        raise ValueError(f"{where}: {kind} record has no finite time t (got {t!r})")
    states = r.get("state") if kind == "step" else r.get("states")
    rows = [states] if kind == "step" else states
    if not isinstance(rows, list) or not rows:
        raise ValueError(f"{where}: {kind} record has no {'state' if kind == 'step' else 'states'}")
    for row in rows:
        if (
            not isinstance(row, list)
            or len(row) < 2
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in row)
        ):
            raise ValueError(f"{where}: {kind} record has a state that is not a list of finite numbers")


def read_run(run_dir):
    """(task, config, step records, plans) of a complete run directory written by :func:`write_run`.

    Strict: ``metrics.json`` must be there (it is written last: a run without it did not finish),
    every record must be a ``step`` or a ``plan`` with a finite time and finite states, step times
    must not decrease, and the counts must be those ``metrics.json`` recorded."""
    from nomj.jsonio import read_json, read_jsonl

    run_dir = Path(run_dir)
    for name in ("episode.jsonl", "config.json", "metrics.json"):
        if not (run_dir / name).is_file():
            raise ValueError(
                f"run_dir: {str(run_dir)!r} has no {name} (not a complete nomj run directory"
                + ("; metrics.json is written last, so the run did not finish)" if name == "metrics.json" else ")")
            )
    config = read_json(run_dir / "config.json")
    if not isinstance(config, dict) or "task" not in config:
        raise ValueError(f"{run_dir / 'config.json'}: no task in it (not written by nomj)")
    metrics = read_json(run_dir / "metrics.json")
    steps, plans = [], []
    path = run_dir / "episode.jsonl"
    for i, r in enumerate(read_jsonl(path), 1):
        kind = r.pop("type", None) if isinstance(r, dict) else None
        if kind not in ("step", "plan"):
            raise ValueError(f"{path}:{i}: record type {kind!r}, expected 'step' or 'plan'")
        _check_record(r, f"{path}:{i}", kind)
        if kind == "step" and steps and r["t"] < steps[-1]["t"]:
            raise ValueError(f"{path}:{i}: time runs backwards ({steps[-1]['t']} -> {r['t']} s)")
        (steps if kind == "step" else plans).append(r)
    expected = metrics.get("control_steps") if isinstance(metrics, dict) else None
    if isinstance(expected, int) and len(steps) != expected + 1 and len(steps) != expected:
        raise ValueError(
            f"{path}: {len(steps)} step records, but metrics.json counts {expected} control steps: "
            "the file is truncated or not this run's"
        )
    n_plans = metrics.get("plans") if isinstance(metrics, dict) else None
    if isinstance(n_plans, int) and len(plans) != n_plans:
        raise ValueError(f"{path}: {len(plans)} plan records, but metrics.json counts {n_plans}: the file is truncated")
    if not steps:
        raise ValueError(f"{path}: no step records")
    return task_from_dict(config["task"]), config, steps, plans
