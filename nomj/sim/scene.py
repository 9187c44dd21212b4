"""Build a compiled MuJoCo world from a task with ``mujoco.MjSpec``.

``scenes/arena.xml`` (floor, lights, cameras, and ``scenes/robot.xml`` through ``<include>``) is
the base; walls, pedestrians and sensors are added per task with ``MjSpec`` calls, never by
formatting XML strings.

* Walls: static boxes ``wall_<i>``, 0.5 m tall, with the task's rectangle scaled by
  :class:`~nomj.units.Units` (``[x_left, x_right, y_bottom, y_top]``).
* Pedestrians: each bump is a mocap body ``ped_<j>`` with a cylinder of radius
  ``pedestrian_radius_factor · σ`` (default 1.5σ, the radius at which the paper draws bumps) and
  1.7 m height. Mocap bodies can be moved per step for moving pedestrians.
* Contacts stay identifiable by bits: robot geoms ``contype=2, conaffinity=1``, floor
  ``1/2``, walls ``4/2``, pedestrians ``8/2``; walls never touch the floor or each other, the
  robot touches everything; :class:`Scene` keeps the geom-id sets.

The robot's footprint radius (:data:`ROBOT_RADIUS`, 0.18 m) must enter planning: see
:func:`inflate_task`.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

import nomj.scenes
from nomj.problems.tasks import DISC_FACTOR, Bump, DeliveryTask, MazeTask, Task, UnicycleTask, Wall, replace_validated
from nomj.units import DEFAULT_UNITS, Units

#: The MJCF assets (the top-level ``scenes/`` folder, installed as ``nomj.scenes``).
SCENES_DIR = Path(nomj.scenes.__file__).resolve().parent

#: Footprint radius of the robot (chassis disc), meters.
ROBOT_RADIUS = 0.18
#: Wheel radius and half track of the robot, meters (``scenes/robot.xml``).
WHEEL_RADIUS = 0.08
HALF_TRACK = 0.17
WALL_HEIGHT = 0.5
PEDESTRIAN_HEIGHT = 1.7


@dataclass(frozen=True)
class SceneOptions:
    """Options of the scene builder."""

    pedestrian_radius_factor: float = DISC_FACTOR
    arena_margin: float = 0.1
    lidar_rays: int = 0
    lidar_range: float = 2.0


@dataclass
class Scene:
    """A compiled world and the ids a runner needs, resolved once by name."""

    model: mujoco.MjModel
    task: Task
    units: Units
    options: SceneOptions
    robot_body: int
    root_qpos: int
    root_qvel: int
    wheel_joints: tuple[int, int]
    wheel_actuators: tuple[int, int]
    wheel_geoms: tuple[int, int]
    robot_geoms: frozenset
    wall_geoms: tuple[int, ...]
    pedestrian_geoms: tuple[int, ...]
    pedestrian_mocap: tuple[int, ...]
    pedestrian_radii: tuple[float, ...]
    lidar_sensors: tuple[int, ...] = ()
    nominal: dict = field(default_factory=dict)

    #: codes of :attr:`geom_kinds`
    KINDS = ("other", "robot", "wall", "pedestrian", "floor")

    def __post_init__(self):
        self._floor = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
        kinds = np.zeros(self.model.ngeom, dtype=np.int8)
        kinds[list(self.robot_geoms)] = 1
        kinds[list(self.wall_geoms)] = 2
        kinds[list(self.pedestrian_geoms)] = 3
        kinds[self._floor] = 4
        self.geom_kinds = kinds
        #: the same codes as a list of ints (the per-step contact check reads a handful of them)
        self.geom_kind_list = kinds.tolist()
        walls = task_geometry(self.task)[0]
        #: wall boxes in SI, rows ``[x_left, x_right, y_bottom, y_top]``
        self.wall_boxes = np.array([w.as_tuple() for w in walls], dtype=float).reshape(-1, 4) * self.units.length
        #: the same boxes as tuples of floats (the per-step clearance loops over a handful of them)
        self.wall_box_tuples = tuple(tuple(float(v) for v in b) for b in self.wall_boxes)
        #: (low, high), SI, of the square the robot's centre must stay in (else ``left_arena``): the unit
        #: square grown by the robot's radius (its footprint still touches the paper's domain); for the
        #: paper's unicycle, whose targets lie at the square's edge with any heading (its optima turn
        #: outside the square: IPOPT's plan of seed 0 reaches x = 1.03), the floor the robot stands on
        L = self.units.length
        if isinstance(self.task, UnicycleTask):
            m = floor_margin(self.task, self.options) * L
            self.arena = (-m + ROBOT_RADIUS, L + m - ROBOT_RADIUS)
        else:
            self.arena = (-ROBOT_RADIUS, L + ROBOT_RADIUS)

    def geom_label(self, geom_id: int) -> str:
        return mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_GEOM, geom_id) or str(geom_id)


#: the paper's unicycle drives out of the unit square (module :class:`Scene` ``arena``): its floor
#: extends this far (paper units) around the square, and the top camera frames all of it
UNICYCLE_FLOOR_MARGIN = 0.25


def floor_margin(task: Task, options: SceneOptions) -> float:
    """How far (paper units) the floor extends beyond the unit square on each side."""
    if isinstance(task, UnicycleTask):
        return max(options.arena_margin, UNICYCLE_FLOOR_MARGIN)
    return options.arena_margin


def task_geometry(task: Task) -> tuple[tuple[Wall, ...], tuple[Bump, ...], np.ndarray, np.ndarray | None]:
    """(walls, bumps, start state, target state) of any planar task, paper units."""
    walls = tuple(getattr(task, "walls", ()))
    bumps = tuple(getattr(task, "bumps", ()))
    x0 = np.asarray(task.x0, dtype=float)
    target = np.asarray(task.target, dtype=float) if hasattr(task, "target") else np.zeros_like(x0)
    if x0.shape[0] == 2:  # single-integrator tasks: face the target, at rest
        heading = np.arctan2(*(target[:2] - x0[:2])[::-1])
        x0 = np.array([x0[0], x0[1], heading, 0.0])
        target = np.array([target[0], target[1], heading, 0.0])
    return walls, bumps, x0, target


def check_start_and_target(task: Task, units: Units = DEFAULT_UNITS) -> None:
    """A start or target the robot cannot stand on is the task's error, not the controller's:
    the position must lie in the unit square (the room), outside every wall, and for delivery
    tasks the robot's footprint must clear the walls (and, at the start, the pedestrians)."""
    walls, bumps, x0, target = task_geometry(task)
    r = ROBOT_RADIUS / units.length
    footprint = isinstance(task, DeliveryTask)
    for name, p in (("x0", x0), ("target", target)):
        if not (0.0 <= p[0] <= 1.0 and 0.0 <= p[1] <= 1.0):
            raise ValueError(f"task.{name}: ({p[0]:.3f}, {p[1]:.3f}) lies outside the unit square (the room)")
        for i, w in enumerate(walls):
            d = w.distance(p[:2])
            if d <= 0.0 or (footprint and d < r):
                where = (
                    "inside" if d <= 0 else f"{d * units.length:.2f} m from (the robot's radius is {ROBOT_RADIUS} m)"
                )
                raise ValueError(
                    f"task.{name}: ({p[0]:.3f}, {p[1]:.3f}) is {where} walls[{i}] "
                    f"{w.as_tuple()}: the robot cannot stand there"
                )
    if footprint:
        for j, b in enumerate(bumps):
            if np.hypot(*(np.asarray(b.center) - x0[:2])) < b.disc_radius + r:
                raise ValueError(f"task.x0: the robot would start inside pedestrian bumps[{j}] at {b.center}")


def robot_model():
    """(model, wheel actuator ids, robot body id) of the arena with the robot alone: what the robot's
    limits are read from (:func:`nomj.api.types.robot_limits`)."""
    model = mujoco.MjSpec.from_file(str(SCENES_DIR / "arena.xml")).compile()
    ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, n) for n in ("wheel_left", "wheel_right")]
    return model, ids, mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "robot")


def build_scene(task: Task, units: Units = DEFAULT_UNITS, options: SceneOptions = SceneOptions()) -> Scene:
    """Compile the MuJoCo world of a planar task (unicycle, delivery or maze).

    Args:
        task: a task whose positions are in the unit square.
        units: the paper-to-SI mapping.
        options: builder options.

    Returns:
        The :class:`Scene`, with the robot placed at the task's start pose.
    """
    if not isinstance(task, (UnicycleTask, DeliveryTask, MazeTask)):
        raise ValueError(
            f"task: MuJoCo scenes exist for planar unicycle, delivery and maze tasks, not {type(task).__name__}"
        )
    check_start_and_target(task, units)
    spec = mujoco.MjSpec.from_file(str(SCENES_DIR / "arena.xml"))
    L = units.length
    floor = spec.geom("floor")
    half = 0.5 * L * (1 + 2 * floor_margin(task, options))
    floor.pos = [0.5 * L, 0.5 * L, 0.0]
    floor.size = [half, half, 0.1]
    # the room's families: 1.35 L frames the room with a little floor around it; a wider floor is
    # framed whole (fovy 45 degrees: the camera's height is the half-extent / tan(22.5 degrees))
    height = 1.35 * L if not isinstance(task, UnicycleTask) else 1.02 * half / np.tan(np.radians(22.5))
    spec.camera("top").pos = [0.5 * L, 0.5 * L, height]
    walls, bumps, x0, _ = task_geometry(task)

    for i, w in enumerate(walls):
        spec.worldbody.add_geom(
            name=f"wall_{i}",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            pos=[(w.x_left + w.x_right) / 2 * L, (w.y_bottom + w.y_top) / 2 * L, WALL_HEIGHT / 2],
            size=[(w.x_right - w.x_left) / 2 * L, (w.y_top - w.y_bottom) / 2 * L, WALL_HEIGHT / 2],
            contype=4,
            conaffinity=2,
            group=1,
            material="wall",
        )
    radii = []
    for j, b in enumerate(bumps):
        r = options.pedestrian_radius_factor * b.sigma * L
        radii.append(r)
        body = spec.worldbody.add_body(
            name=f"ped_{j}", mocap=True, pos=[b.center[0] * L, b.center[1] * L, PEDESTRIAN_HEIGHT / 2]
        )
        body.add_geom(
            name=f"ped_{j}",
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            size=[r, PEDESTRIAN_HEIGHT / 2, 0],
            contype=8,
            conaffinity=2,
            group=2,
            material="pedestrian",
        )
    if options.lidar_rays:
        robot = spec.body("robot")
        for k in range(options.lidar_rays):
            ang = 2 * np.pi * k / options.lidar_rays
            # rangefinders measure along the site's +z axis: point it horizontally outwards
            site = robot.add_site(
                name=f"lidar_{k}", pos=[0, 0, 0.3], size=[0.01, 0, 0], xyaxes=[-np.sin(ang), np.cos(ang), 0, 0, 0, 1]
            )
            site.group = 4
            spec.add_sensor(
                name=f"lidar_{k}",
                type=mujoco.mjtSensor.mjSENS_RANGEFINDER,
                objtype=mujoco.mjtObj.mjOBJ_SITE,
                objname=f"lidar_{k}",
                cutoff=options.lidar_range,
                intprm=[1, 0, 0],
            )  # output: distance only (bit mjRAYDATA_DIST)
    robot = spec.body("robot")
    robot.pos = [x0[0] * L, x0[1] * L, WHEEL_RADIUS]
    robot.quat = [np.cos(x0[2] / 2), 0, 0, np.sin(x0[2] / 2)]
    model = spec.compile()

    def gid(name):
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)

    def jid(name):
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)

    robot_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "robot")
    robot_bodies = {b for b in range(model.nbody) if b == robot_id or model.body_rootid[b] == robot_id}
    robot_geoms = frozenset(g for g in range(model.ngeom) if model.geom_bodyid[g] in robot_bodies)
    root = jid("robot_root")
    ped_mocap = tuple(
        int(model.body_mocapid[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"ped_{j}")])
        for j in range(len(bumps))
    )
    scene = Scene(
        model=model,
        task=task,
        units=units,
        options=options,
        robot_body=robot_id,
        root_qpos=int(model.jnt_qposadr[root]),
        root_qvel=int(model.jnt_dofadr[root]),
        wheel_joints=(jid("wheel_left"), jid("wheel_right")),
        wheel_actuators=tuple(
            mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, n) for n in ("wheel_left", "wheel_right")
        ),
        wheel_geoms=(gid("wheel_left"), gid("wheel_right")),
        robot_geoms=robot_geoms,
        wall_geoms=tuple(gid(f"wall_{i}") for i in range(len(walls))),
        pedestrian_geoms=tuple(gid(f"ped_{j}") for j in range(len(bumps))),
        pedestrian_mocap=ped_mocap,
        pedestrian_radii=tuple(radii),
        lidar_sensors=tuple(
            mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, f"lidar_{k}") for k in range(options.lidar_rays)
        ),
    )
    scene.nominal = {
        name: getattr(model, name).copy()
        for name in (
            "geom_friction",
            "body_mass",
            "body_inertia",
            "geom_size",
            "actuator_gainprm",
            "actuator_biasprm",
            "actuator_forcerange",
            "geom_rbound",
            "geom_aabb",
            "qpos0",
            "geom_pos",
        )
    }
    scene.nominal["timestep"] = float(model.opt.timestep)
    return scene


def _grown_walls(walls: tuple, margin: float) -> tuple:
    """The walls grown by ``margin`` (cached: an episode's walls do not change between replans; the
    last call's tuple object is recognised without hashing its walls, ~10 µs a replan)."""
    last = _LAST_GROWN[0]
    if last is not None and last[0] is walls and last[1] == margin:
        return last[2]
    grown = _grown_walls_cached(walls, margin)
    _LAST_GROWN[0] = (walls, margin, grown)
    return grown


_LAST_GROWN: list = [None]


@functools.lru_cache(maxsize=256)
def _grown_walls_cached(walls: tuple, margin: float) -> tuple:
    return tuple(w.grown(margin) for w in walls)


def inflate_task(
    task: Task,
    margin: float,
    pedestrian_radius_factor: float = DISC_FACTOR,
    pedestrian_margin: float | None = None,
    pedestrian_height: float | None = None,
):
    """The task as the planner should see it: obstacles grown by ``margin`` (paper units).

    The paper plans for a point. A real robot has a footprint of radius ``ROBOT_RADIUS``; growing
    every obstacle by that radius turns a point plan that clears the grown obstacles into a robot
    plan that clears the real ones:

    * walls grow by ``margin`` on each side (the Minkowski sum with a square of half-width
      ``margin``, a conservative stand-in for the disc), clipped to the unit square on the sides
      that lie inside it (a room's boundary walls, which reach outside, keep growing outwards);
    * a pedestrian drawn with radius ``k·σ`` (``k = pedestrian_radius_factor``, see
      :func:`build_scene`) gets the std ``σ' = σ + margin/k``, whose ``k·σ'`` disc is the
      pedestrian's disc grown by ``margin`` (``pedestrian_margin`` when given: people get their
      own, usually wider, berth), and the bump height ``pedestrian_height`` when given.
    """
    ped_margin = margin if pedestrian_margin is None else pedestrian_margin
    if margin <= 0 and ped_margin <= 0:
        return task
    changes = {}
    if hasattr(task, "walls"):
        changes["walls"] = _grown_walls(task.walls, margin)
    if hasattr(task, "bumps"):
        grow = ped_margin / pedestrian_radius_factor
        changes["bumps"] = tuple(
            Bump(b.center, b.sigma + grow, b.height if pedestrian_height is None else pedestrian_height, b.velocity)
            if type(b) is Bump
            else dataclasses.replace(
                b, sigma=b.sigma + grow, height=b.height if pedestrian_height is None else pedestrian_height
            )
            for b in task.bumps
        )
    return replace_validated(task, **changes)  # grown from validated walls and bumps


def robot_view(task: Task, pedestrian_height: float | None = None, pedestrian_margin: float | None = None) -> Task:
    """The delivery task as the robot's planner sees it (families ``delivery-robot-v2`` and ``-v3``):
    walls, the room's included, grown by ``ROBOT_PLANNING_MARGIN``; pedestrians grown by
    ``pedestrian_margin`` with bump height ``pedestrian_height`` (the planner family's; by default
    v2's ``PEDESTRIAN_PLANNING_MARGIN`` and ``PEDESTRIAN_PLANNING_HEIGHT``)."""
    from nomj.problems.registry import PEDESTRIAN_PLANNING_HEIGHT, PEDESTRIAN_PLANNING_MARGIN, ROBOT_PLANNING_MARGIN

    return inflate_task(
        task,
        ROBOT_PLANNING_MARGIN,
        pedestrian_margin=PEDESTRIAN_PLANNING_MARGIN if pedestrian_margin is None else pedestrian_margin,
        pedestrian_height=PEDESTRIAN_PLANNING_HEIGHT if pedestrian_height is None else pedestrian_height,
    )


def planning_margin(units: Units = DEFAULT_UNITS, extra: float = 0.0) -> float:
    """The robot radius (plus ``extra`` meters of safety) in paper units."""
    return (ROBOT_RADIUS + extra) / units.length
