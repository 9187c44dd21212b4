"""Pedestrians who walk like people: a crowd model that moves the mocap pedestrians every step.

:class:`CrowdParams` is the scenario field (``EpisodeSpec.crowd``; stress sweeps, suites and the
Gym env take it like the physics). With ``model = "jupedsim"`` the episode's pedestrians are drawn
afresh in the room's free space (``crowd_min``..``crowd_max`` of them) and
:class:`JuPedSimCrowd` walks them with JuPedSim's collision-free speed model (Tordeux et al. 2016,
https://arxiv.org/abs/1512.05597; ``jupedsim.CollisionFreeSpeedModelV2``): each goes from goal to
goal of its own, drawn in the free space, at its desired speed, on JuPedSim's routes round the walls,
and keeps its distance from walls and from the other pedestrians. For a pedestrian who sees the robot
(``crowd_attention``: the probability that one does) the robot is one more agent of the model at its
MuJoCo position every step (it does not move in the model), so the pedestrian slows down behind it
and passes it; one who does not walks through where it is, and the robot alone must keep clear. Robot-pedestrian contacts are MuJoCo's (the mocap discs collide with the
robot's geoms); the crowd model never sees the robot's shape beyond its disc.

Never inside a wall: JuPedSim keeps every agent's centre farther than its radius from the boundary of its
walkable area, and the walkable area here is the free space shrunk by :data:`WALL_GAP`, so a
pedestrian's disc never overlaps a wall. The episode loop counts the steps in which one does
anyway (``pedestrian_wall_steps``; ``tests/test_crowd.py`` checks 0 over 100 crowd episodes).

Why JuPedSim rather than pysocialforce: it is maintained, faster, routes round the walls and keeps
every disc out of them (docs/results.md, The crowd model).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from nomj.config import documented
from nomj.fields import as_floats, check_ranges

CROWD_MODELS = ("none", "jupedsim")
#: the tiers of walking speed (m/s): slow, normal, and the literature's brisk walk
SPEED_TIERS = (0.5, 1.0, 1.3)
#: a pedestrian's disc keeps this much more from every wall than touching (m)
WALL_GAP = 0.02
#: JuPedSim's time step (s); the control period is cut into whole steps of at most this
CROWD_DT = 0.01
#: a pedestrian has reached its goal within this distance (m), and then draws the next one
GOAL_REACHED_M = 0.4
#: the time gaps JuPedSim's CollisionFreeSpeedModelV2 accepts, s (its own bounds: a value outside is
#: refused when the agent is added; nomj's range is the same, so no spec passes here and fails there)
JUPEDSIM_TIME_GAP = (0.1, 10.0)
#: pedestrians start at least this far (m, disc to disc) from the robot, and this far from its target
START_CLEAR_M, TARGET_CLEAR_M = 1.0, 0.5


@dataclass(frozen=True)
class CrowdParams:
    """The crowd of an episode. ``model = "none"``: the family's own pedestrians (standing, or at
    the constant velocity of ``pedestrian_speed``)."""

    crowd_model: str = documented(
        "none", "none (the family's pedestrians) or jupedsim (people who walk, module nomj.sim.crowd)"
    )
    crowd_min: int = documented(2, "jupedsim: number of pedestrians ~ U{crowd_min..crowd_max}")
    crowd_max: int = documented(4, "jupedsim: ... at most this many (0-12)")
    crowd_speed: float = documented(1.0, "jupedsim: desired walking speed, m/s (the tiers: 0.5, 1.0, 1.3)")
    crowd_speed_spread: float = documented(0.1, "jupedsim: each pedestrian's desired speed x U[1 - spread, 1 + spread]")
    crowd_attention: float = documented(
        1.0,
        "jupedsim: the probability that a pedestrian sees the robot and yields to it (1: all do; 0: the robot is "
        "invisible, they walk as if it were not there; drawn per pedestrian and episode)",
    )
    crowd_time_gap: float = documented(1.0, "jupedsim: the model's time gap T, s (how close pedestrians follow)")

    RANGES = {
        "crowd_min": (0, 12),
        "crowd_max": (0, 12),
        "crowd_speed": (0.05, 3.0),
        "crowd_speed_spread": (0.0, 0.5),
        "crowd_time_gap": JUPEDSIM_TIME_GAP,
        "crowd_attention": (0.0, 1.0),
    }

    def __post_init__(self):
        if self.crowd_model not in CROWD_MODELS:
            raise ValueError(f"crowd_model: must be one of {', '.join(CROWD_MODELS)}, got {self.crowd_model!r}")
        check_ranges(self)  # every field within its declared range (nomj.fields)
        as_floats(self)
        if self.crowd_min > self.crowd_max:
            raise ValueError(f"crowd_min: must be <= crowd_max = {self.crowd_max}, got {self.crowd_min}")

    @property
    def active(self) -> bool:
        return self.crowd_model != "none"


NO_CROWD = CrowdParams()


# -- the free space --------------------------------------------------------------------------
def free_space(walls, length: float, inset: float):
    """The room's free space (SI, a shapely polygon): the unit square minus every wall, shrunk by
    ``inset`` (m); the largest connected part."""
    from shapely.geometry import MultiPolygon, box
    from shapely.ops import unary_union

    room = box(0.0, 0.0, length, length)
    blocked = unary_union(
        [box(w.x_left * length, w.y_bottom * length, w.x_right * length, w.y_top * length) for w in walls]
    )
    free = room.difference(blocked).buffer(-inset, join_style="mitre")
    if isinstance(free, MultiPolygon):
        free = max(free.geoms, key=lambda g: g.area)
    if free.is_empty:
        raise ValueError("crowd: the room has no free space a pedestrian fits in")
    return free


def _point_in(area, rng, clear_of=(), gap: float = 0.0, tries: int = 10_000):
    from shapely.geometry import Point

    x0, y0, x1, y1 = area.bounds
    for _ in range(tries):
        p = rng.uniform((x0, y0), (x1, y1))
        if area.contains(Point(p)) and all(math.hypot(p[0] - q[0], p[1] - q[1]) >= g for q, g in clear_of):
            return p
    return None


def sample_pedestrians(task, params: CrowdParams, rng, units, sigma: float, height: float, radius_factor: float):
    """The crowd's pedestrians at t = 0 (paper-unit :class:`~nomj.problems.tasks.Bump`s, no
    velocity: what they will do is the crowd model's): ``U{min..max}`` of them, uniform in the free
    space, clear of each other, of the robot's start and of its target."""
    from nomj.problems.tasks import Bump
    from nomj.sim.scene import ROBOT_RADIUS

    L = units.length
    r = radius_factor * sigma * L
    area = free_space(task.walls, L, r + WALL_GAP)
    n = int(rng.integers(params.crowd_min, params.crowd_max + 1))
    start, target = np.asarray(task.x0[:2]) * L, np.asarray(task.target[:2]) * L
    placed: list = []
    for _ in range(n):
        clear = [(start, ROBOT_RADIUS + r + START_CLEAR_M), (target, r + TARGET_CLEAR_M)]
        p = _point_in(area, rng, clear + [(q, 2 * r + 0.1) for q in placed])
        if p is None:
            break  # the room is full: fewer pedestrians
        placed.append(p)
    return tuple(Bump((float(p[0] / L), float(p[1] / L)), sigma, height) for p in placed)


# -- the model -------------------------------------------------------------------------------
class _Group:
    """One JuPedSim simulation: the pedestrians of one attention group walk in it; everyone else
    (the other group, and the robot for those who see it) stands in it as an agent placed where
    they are, for one control step (JuPedSim cannot move an agent; the collision-free speed model
    perceives positions only, so a standing stand-in is perceived exactly as the walker)."""

    def __init__(self, area, members):
        import jupedsim as jps

        self.sim = jps.Simulation(model=jps.CollisionFreeSpeedModelV2(), geometry=area, dt=CROWD_DT)
        self.members = list(members)  # pedestrian indices
        self.ids: list[int] = []
        self._stand_journey = None
        self.skipped = 0

    def journey(self, goal) -> tuple[int, int]:
        import jupedsim as jps

        stage = self.sim.add_waypoint_stage((float(goal[0]), float(goal[1])), GOAL_REACHED_M / 2)
        return self.sim.add_journey(jps.JourneyDescription([stage])), stage

    def stand(self, xy, radius: float) -> int | None:
        import jupedsim as jps

        if self._stand_journey is None:
            self._stand_journey = self.journey(xy)
        journey, stage = self._stand_journey
        try:
            return self.sim.add_agent(
                jps.CollisionFreeSpeedModelV2AgentParameters(
                    position=(float(xy[0]), float(xy[1])),
                    journey_id=journey,
                    stage_id=stage,
                    desired_speed=0.0,
                    radius=float(radius),
                )
            )
        except RuntimeError:  # it overlaps a walker of this group now (MuJoCo counts a robot contact)
            self.skipped += 1
            return None

    def advance(self, n: int, standing) -> None:
        """``n`` model steps with the ``standing`` (position, radius) present for all but the last
        (a removal takes effect in the next step)."""
        ids = [i for i in (self.stand(xy, r) for xy, r in standing) if i is not None]
        if ids and n > 1:
            self.sim.iterate(n - 1)
        for i in ids:
            self.sim.mark_agent_for_removal(i)
        self.sim.iterate(1 if ids else n)

    def positions(self) -> np.ndarray:
        return np.array([self.sim.agent(a).position for a in self.ids], dtype=float).reshape(-1, 2)


class JuPedSimCrowd:
    """``positions(t, robot_xy) -> (n, 2)`` SI positions of the pedestrians at time ``t`` (the
    episode loop calls it once per control step, in order); :meth:`reset` starts over. Seeded:
    the same task, parameters and seed walk the same way (JuPedSim's models are deterministic).

    Each pedestrian sees the robot with probability ``crowd_attention`` (drawn once per episode).
    Those who see it walk in one JuPedSim simulation where the robot stands, the others in a
    second one without it; each group perceives the other as standing agents where they are.
    ``first_goals``: each pedestrian's first goal, SI (default: drawn like the later ones)."""

    def __init__(self, task, params: CrowdParams, units, radii, seed: int, robot_radius: float, first_goals=None):
        self.task, self.params, self.units = task, params, units
        self.first_goals = None if first_goals is None else np.asarray(first_goals, dtype=float).reshape(-1, 2)
        self.radii = np.asarray(radii, dtype=float)
        self.seed, self.robot_radius = seed, robot_radius
        L = units.length
        self.start = np.array([b.center for b in task.bumps], dtype=float).reshape(-1, 2) * L
        # JuPedSim's walkable area is the free space less WALL_GAP; its model keeps every agent's
        # centre farther than the agent's radius from its boundary. Goals and the robot's stand-in
        # lie where a disc fits.
        self.area = free_space(task.walls, L, WALL_GAP)
        r = float(self.radii.max()) if len(self.radii) else 0.0
        self.goal_area = free_space(task.walls, L, WALL_GAP + r + 0.2)
        self.robot_area = free_space(task.walls, L, WALL_GAP + robot_radius + 0.01)
        self.reset()

    def reset(self) -> None:
        import jupedsim as jps

        p = self.params
        self.rng = np.random.default_rng([self.seed, 17])
        n = len(self.start)
        speeds = p.crowd_speed * self.rng.uniform(1 - p.crowd_speed_spread, 1 + p.crowd_speed_spread, n)
        self.sees = self.rng.random(n) < p.crowd_attention
        self.groups = [_Group(self.area, [j for j in range(n) if self.sees[j] == seeing]) for seeing in (True, False)]
        self.groups = [g for g in self.groups if g.members]
        self.t = 0.0
        self.goals: list[np.ndarray] = [np.zeros(2)] * n
        self.where: dict[int, tuple[_Group, int]] = {}
        for g in self.groups:
            for j in g.members:
                xy = self.start[j]
                goal = self.first_goals[j] if self.first_goals is not None else self._goal(xy)
                journey, stage = g.journey(goal)
                g.ids.append(
                    g.sim.add_agent(
                        jps.CollisionFreeSpeedModelV2AgentParameters(
                            position=(float(xy[0]), float(xy[1])),
                            journey_id=journey,
                            stage_id=stage,
                            desired_speed=float(speeds[j]),
                            radius=float(self.radii[j]),
                            time_gap=p.crowd_time_gap,
                        )
                    )
                )
                self.goals[j] = goal
                self.where[j] = (g, len(g.ids) - 1)
        self.positions_now = self.start.copy()

    @property
    def robot_skipped(self) -> int:
        return sum(g.skipped for g in self.groups)

    def _goal(self, xy) -> np.ndarray:
        """A goal in the free space at least 2 m from ``xy`` (else anywhere in it)."""
        g = _point_in(self.goal_area, self.rng, [(np.asarray(xy), 2.0)], tries=200)
        return g if g is not None else _point_in(self.goal_area, self.rng)

    def _robot_spot(self, robot_xy):
        """Where the robot stands in the model: where MuJoCo has it, or beside a wall the nearest
        point where its disc fits."""
        from shapely.geometry import Point

        pt = Point(float(robot_xy[0]), float(robot_xy[1]))
        if not self.robot_area.contains(pt):
            from shapely.ops import nearest_points

            pt = nearest_points(self.robot_area.buffer(-1e-3), pt)[0]
        return (pt.x, pt.y)

    def positions(self, t: float, robot_xy=None) -> np.ndarray:
        """Advance the model to time ``t`` (s) and return the pedestrians' positions there."""
        if not self.groups:
            return self.positions_now
        n = int(round((t - self.t) / CROWD_DT))
        if n > 0:
            now = self.positions_now
            for g in self.groups:
                standing = [(now[j], self.radii[j]) for j in range(len(now)) if j not in g.members]
                if robot_xy is not None and self.sees[g.members[0]]:
                    standing.append((self._robot_spot(robot_xy), self.robot_radius))
                g.advance(n, standing)
            self.t += n * CROWD_DT
        pos = self.positions_now.copy()
        for g in self.groups:
            pos[g.members] = g.positions()
        for j, (g, k) in self.where.items():
            if math.hypot(*(pos[j] - self.goals[j])) <= GOAL_REACHED_M:
                self.goals[j] = self._goal(pos[j])
                journey, stage = g.journey(self.goals[j])
                g.sim.switch_agent_journey(g.ids[k], journey, stage)
        self.positions_now = pos
        return pos


class ConstantVelocity:
    """The family's own moving pedestrians: ``c + v t`` (paper units), through walls and all. None of
    them sees the robot (``sees``)."""

    def __init__(self, task, units):
        self.sees = np.zeros(len(task.bumps), dtype=bool)
        self.c0 = np.array([b.center for b in task.bumps], dtype=float)
        self.v = np.array([b.velocity if b.velocity is not None else (0.0, 0.0) for b in task.bumps], dtype=float)
        self.units = units

    def reset(self) -> None:
        pass

    def positions(self, t: float, robot_xy=None) -> np.ndarray:
        return (self.c0 + self.v * float(self.units.to_paper_time(t))) * self.units.length

    __call__ = positions


def pedestrian_motion(task, units, params: CrowdParams = NO_CROWD, seed: int = 0, radii=()):
    """How the pedestrians of a task move: the crowd model of ``params``, their constant velocities
    (``pedestrian_speed``), or None when they stand still. ``radii``: their disc radii, m (the
    scene's ``pedestrian_radii``)."""
    if not getattr(task, "bumps", ()):
        return None
    if params.active:
        from nomj.sim.scene import ROBOT_RADIUS

        return JuPedSimCrowd(task, params, units, radii, seed, ROBOT_RADIUS)
    motion = ConstantVelocity(task, units)
    return motion if np.any(motion.v) else None


def wall_overlaps(positions_si, radii, walls, length: float, tol: float = 1e-6) -> int:
    """How many pedestrian discs overlap a wall (SI positions and radii; walls in paper units, as
    :class:`~nomj.problems.tasks.Wall` or an ``(W, 4)`` array of their bounds)."""
    if not len(positions_si) or not len(walls):
        return 0
    w = (walls if isinstance(walls, np.ndarray) else np.array([wl.as_tuple() for wl in walls], dtype=float)) * length
    p = np.asarray(positions_si, dtype=float)[:, None, :]
    dx = np.maximum(np.maximum(w[None, :, 0] - p[..., 0], p[..., 0] - w[None, :, 1]), 0.0)
    dy = np.maximum(np.maximum(w[None, :, 2] - p[..., 1], p[..., 1] - w[None, :, 3]), 0.0)
    d = np.hypot(dx, dy)  # (P, W): 0 inside a wall
    return int(np.sum(np.any(d < np.asarray(radii, dtype=float)[:, None] - tol, axis=1)))


__all__ = [
    "CROWD_MODELS",
    "SPEED_TIERS",
    "CrowdParams",
    "JuPedSimCrowd",
    "NO_CROWD",
    "free_space",
    "ConstantVelocity",
    "pedestrian_motion",
    "sample_pedestrians",
    "wall_overlaps",
]
