"""Tasks are data: frozen dataclasses that validate themselves and round-trip through JSON.

A task is one problem instance ``(B, x0[, target])``. Everything downstream (plans, episodes,
scores) is a function of (task, config, seed). Coordinates are the paper's: the unit square
(or cube) and dimensionless time; :mod:`nomj.units` maps them to MuJoCo's meters and seconds.

Wall rectangles use the tuple order ``[x_left, x_right, y_bottom, y_top]`` of the paper's §Maze.
Appendix B describes the tuple as two corners ``(a, b)`` and ``(c, d)`` instead, but under that
reading two of Appendix D's three delivery walls are degenerate — ``(0.5, 0.7, 0.67, 0.7)`` has
zero height and ``(0.6, 0.63, 0.2, 0.3)`` has ``x_right < x_left`` — while under the §Maze
reading all three are thin walls (0.15×0.03, 0.2×0.03, 0.03×0.1). ``tests/test_tasks.py``
checks this.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, fields
from typing import ClassVar

import numpy as np


def _check_vector(name: str, value, length: int | None = None) -> tuple[float, ...]:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: expected a vector of numbers, got {value!r}") from exc
    if arr.ndim != 1:
        raise ValueError(f"{name}: expected a 1-d vector, got shape {arr.shape}")
    if length is not None and arr.shape[0] != length:
        raise ValueError(f"{name}: expected length {length}, got {arr.shape[0]}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: must be finite, got {arr.tolist()}")
    return tuple(float(v) for v in arr)


def _check_rows(name: str, rows, width: int) -> tuple[tuple[float, ...], ...]:
    """A sequence of ``width``-vectors, checked as one array (the error, when there is one, names the
    row: ``name[i]``)."""
    try:
        arr = np.asarray(rows, dtype=float)
        fine = arr.ndim == 2 and arr.shape[1] == width and bool(np.all(np.isfinite(arr)))
    except (TypeError, ValueError):
        fine = False
    if fine:
        return tuple(map(tuple, arr.tolist()))
    if len(rows) == 0:
        return ()
    return tuple(_check_vector(f"{name}[{i}]", r, width) for i, r in enumerate(rows))


def _check_scalar(name: str, value, positive: bool = False, nonneg: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: expected a number, got {value!r}") from exc
    if not math.isfinite(v):
        raise ValueError(f"{name}: must be finite, got {v}")
    if positive and v <= 0:
        raise ValueError(f"{name}: must be > 0, got {v}")
    if nonneg and v < 0:
        raise ValueError(f"{name}: must be >= 0, got {v}")
    return v


#: A bump is drawn, sensed and collided with as a disc of ``DISC_FACTOR · σ`` (the radius at which
#: the paper draws its bumps): nomj's pedestrians are that disc.
DISC_FACTOR = 1.5


@dataclass(frozen=True)
class Bump:
    """One Gaussian bump ("pedestrian"): centre ``c`` at t = 0, std ``σ``, height ``h``, velocity ``v``."""

    center: tuple[float, ...]
    sigma: float
    height: float = 1.0
    velocity: tuple[float, ...] | None = None

    def validated(self, name: str, dim: int) -> Bump:
        center = _check_vector(f"{name}.center", self.center, dim)
        sigma = _check_scalar(f"{name}.sigma", self.sigma, positive=True)
        height = _check_scalar(f"{name}.height", self.height, nonneg=True)
        velocity = None if self.velocity is None else _check_vector(f"{name}.velocity", self.velocity, dim)
        return Bump(center, sigma, height, velocity)

    @property
    def disc_radius(self) -> float:
        """Radius of the bump's disc (a pedestrian's body), ``DISC_FACTOR · σ``."""
        return DISC_FACTOR * self.sigma

    def center_at(self, t: float) -> np.ndarray:
        c = np.asarray(self.center)
        return c if self.velocity is None else c + np.asarray(self.velocity) * t


#: Walls lie in this square (paper units) and overlap the unit square: a room's boundary walls
#: reach outside the unit square (``nomj.problems.delivery.ROOM_WALLS``).
WALL_BOUNDS = (-0.5, 1.5)


@dataclass(frozen=True)
class Wall:
    """Axis-aligned rectangle ``[x_left, x_right, y_bottom, y_top]`` that overlaps the unit square."""

    x_left: float
    x_right: float
    y_bottom: float
    y_top: float

    def validated(self, name: str) -> Wall:
        vals = _check_vector(name, (self.x_left, self.x_right, self.y_bottom, self.y_top), 4)
        xl, xr, yb, yt = vals
        if not (xl < xr and yb < yt):
            raise ValueError(f"{name}: need x_left < x_right and y_bottom < y_top, got {list(vals)}")
        if min(vals) < WALL_BOUNDS[0] or max(vals) > WALL_BOUNDS[1]:
            raise ValueError(f"{name}: wall must lie inside [{WALL_BOUNDS[0]}, {WALL_BOUNDS[1]}]^2, got {list(vals)}")
        if xr <= 0.0 or xl >= 1.0 or yt <= 0.0 or yb >= 1.0:
            raise ValueError(f"{name}: wall must overlap the unit square, got {list(vals)}")
        return Wall(*vals)

    def as_tuple(self) -> tuple[float, float, float, float]:
        return (self.x_left, self.x_right, self.y_bottom, self.y_top)

    def grown(self, margin: float) -> Wall:
        """The wall grown by ``margin`` on every side: a side inside the unit square stops at its
        edge, a side outside it (a room's boundary wall) grows on."""

        def lo(v):
            return v - margin if v < 0.0 else max(0.0, v - margin)

        def hi(v):
            return v + margin if v > 1.0 else min(1.0, v + margin)

        return Wall(lo(self.x_left), hi(self.x_right), lo(self.y_bottom), hi(self.y_top))

    def distance(self, p) -> float:
        """Euclidean distance from a planar point to the rectangle (0 inside)."""
        dx = max(self.x_left - p[0], 0.0, p[0] - self.x_right)
        dy = max(self.y_bottom - p[1], 0.0, p[1] - self.y_top)
        return math.hypot(dx, dy)


class Task:
    """Base of all task dataclasses: validation on construction, JSON round trip."""

    kind: ClassVar[str]

    def to_dict(self) -> dict:
        d = asdict(self)
        d["kind"] = self.kind
        return d

    def to_json(self) -> str:
        return json.dumps(self.to_dict())

    @classmethod
    def _from_fields(cls, d: dict):
        names = {f.name for f in fields(cls)}
        unknown = set(d) - names - {"kind"}
        if unknown:
            raise ValueError(f"{cls.kind} task: unknown field(s) {sorted(unknown)}; valid: {sorted(names)}")
        kwargs = {k: v for k, v in d.items() if k in names}
        if "bumps" in kwargs:
            kwargs["bumps"] = tuple(b if isinstance(b, Bump) else Bump(**b) for b in kwargs["bumps"])
        if "walls" in kwargs:
            kwargs["walls"] = tuple(w if isinstance(w, Wall) else Wall(**w) for w in kwargs["walls"])
        return cls(**kwargs)


def replace_validated(task: Task, **changes) -> Task:
    """``dataclasses.replace`` without re-validation, for changes built from already validated
    parts (e.g. obstacles grown by a margin); every user-facing construction validates."""
    new = object.__new__(type(task))  # copy.copy without its __reduce_ex__ round trip (tasks keep a __dict__)
    d = new.__dict__
    d.update(task.__dict__)
    d.update(changes)
    return new


def _validate_bumps(task, dim: int):
    bumps = tuple(b.validated(f"bumps[{i}]", dim) for i, b in enumerate(task.bumps))
    object.__setattr__(task, "bumps", bumps)


def _validate_walls(task):
    walls = tuple(w.validated(f"walls[{i}]") for i, w in enumerate(task.walls))
    object.__setattr__(task, "walls", walls)


@dataclass(frozen=True)
class BumpsTask(Task):
    """Single integrator among Gaussian bumps (paper §Gaussian Bump Barrier); target is the origin."""

    kind: ClassVar[str] = "bumps"
    x0: tuple[float, ...]
    bumps: tuple[Bump, ...] = ()

    def __post_init__(self):
        x0 = _check_vector("x0", self.x0)
        if len(x0) not in (2, 3):
            raise ValueError(f"x0: expected dimension 2 or 3, got {len(x0)}")
        object.__setattr__(self, "x0", x0)
        _validate_bumps(self, len(x0))

    @property
    def dim(self) -> int:
        return len(self.x0)


@dataclass(frozen=True)
class MazeTask(Task):
    """Single integrator through a maze of wall rectangles (paper §Maze Navigation).

    ``grid`` keeps the generator's binary grid (rows bottom-up, '1' wall, '0' free) so the maze
    can be exported or rendered cell by cell; ``walls`` is what the barrier sees.
    """

    kind: ClassVar[str] = "maze"
    x0: tuple[float, ...]
    target: tuple[float, ...]
    walls: tuple[Wall, ...]
    grid: tuple[str, ...] = ()

    def __post_init__(self):
        object.__setattr__(self, "x0", _check_vector("x0", self.x0, 2))
        object.__setattr__(self, "target", _check_vector("target", self.target, 2))
        _validate_walls(self)
        grid = tuple(str(r) for r in self.grid)
        if grid and (len({len(r) for r in grid}) != 1 or any(set(r) - {"0", "1"} for r in grid)):
            raise ValueError("grid: rows must have equal length and contain only '0'/'1'")
        object.__setattr__(self, "grid", grid)


@dataclass(frozen=True)
class UnicycleTask(Task):
    """Unicycle steering to a target pose among Gaussian bumps (paper §Unicycle, eq. ``car``)."""

    kind: ClassVar[str] = "unicycle"
    x0: tuple[float, ...]
    target: tuple[float, ...]
    bumps: tuple[Bump, ...] = ()

    def __post_init__(self):
        object.__setattr__(self, "x0", _check_vector("x0", self.x0, 4))
        object.__setattr__(self, "target", _check_vector("target", self.target, 4))
        _validate_bumps(self, 2)


@dataclass(frozen=True)
class DeliveryTask(Task):
    """Free-terminal-time unicycle delivery through known walls and pedestrians (paper §MPC, App. D)."""

    kind: ClassVar[str] = "delivery"
    x0: tuple[float, ...]
    target: tuple[float, ...]
    walls: tuple[Wall, ...] = ()
    bumps: tuple[Bump, ...] = ()

    def __post_init__(self):
        object.__setattr__(self, "x0", _check_vector("x0", self.x0, 4))
        object.__setattr__(self, "target", _check_vector("target", self.target, 4))
        _validate_walls(self)
        _validate_bumps(self, 2)


@dataclass(frozen=True)
class LQRTask(Task):
    """Scalar LQR instance (paper §Scaling Laws): ``ẋ = u``, cost ``∫ q x² + r u² + λ|x(T) - ξ|``."""

    kind: ClassVar[str] = "lqr"
    x0: float
    xi: float
    q: float = 1.0
    r: float = 1.0
    lam: float = 1.0

    def __post_init__(self):
        object.__setattr__(self, "x0", _check_scalar("x0", self.x0))
        object.__setattr__(self, "xi", _check_scalar("xi", self.xi))
        object.__setattr__(self, "q", _check_scalar("q", self.q, positive=True))
        object.__setattr__(self, "r", _check_scalar("r", self.r, positive=True))
        object.__setattr__(self, "lam", _check_scalar("lam", self.lam, nonneg=True))


@dataclass(frozen=True)
class NavTask(Task):
    """One replan of a navigation MPC (:mod:`nomj.problems.navigation`), in the robot's frame, SI units.

        The robot stands at the origin heading along +x: ``x0 = (0, 0, 0, v0)``. ``heading`` is its
        heading in the map, which turns the robot frame into the map's axes (the walls stay axis-aligned
        boxes there, translated to the robot: ``boxes`` as ``[x_left, x_right, y_bottom, y_top]``, m).
        ``route`` is the global route ahead, resampled at even arc length from the robot's foot on it
        (robot frame, m); ``bumps`` the sensed pedestrians, their centres and velocities in the robot
        frame (m, m/s; a disc of ``DISC_FACTOR · σ``). ``u_prev`` is the control applied before this
        replan (rad/s, m/s²; the smoothness term's first difference), ``v_ref`` the speed reference
        (m/s), ``goal`` the arc length along ``route`` (m) at which the target lies when it is in the window
    (the plan stops there; the route goes on straight beyond it, worth no progress) or None,
        ``berth`` the comfort distance kept from a pedestrian's disc beyond the robot's, m (the controller
        narrows it when the robot has stalled among people who wait for it).
    """

    kind: ClassVar[str] = "navigation"
    x0: tuple[float, ...]
    route: tuple[tuple[float, float], ...]
    heading: float = 0.0
    boxes: tuple[tuple[float, float, float, float], ...] = ()
    bumps: tuple[Bump, ...] = ()
    u_prev: tuple[float, float] = (0.0, 0.0)
    v_ref: float = 1.0
    goal: float | None = None
    berth: float = 0.25

    def __post_init__(self):
        object.__setattr__(self, "x0", _check_vector("x0", self.x0, 4))
        object.__setattr__(self, "berth", _check_scalar("berth", self.berth, nonneg=True))
        if len(self.route) < 1:
            raise ValueError("route: needs at least one point")
        object.__setattr__(self, "route", _check_rows("route", self.route, 2))
        object.__setattr__(self, "heading", _check_scalar("heading", self.heading))
        boxes = _check_rows("boxes", self.boxes, 4)
        for i, b in enumerate(boxes):
            if not (b[0] < b[1] and b[2] < b[3]):
                raise ValueError(f"boxes[{i}]: need x_left < x_right and y_bottom < y_top, got {list(b)}")
        object.__setattr__(self, "boxes", boxes)
        object.__setattr__(self, "u_prev", _check_vector("u_prev", self.u_prev, 2))
        object.__setattr__(self, "v_ref", _check_scalar("v_ref", self.v_ref, nonneg=True))
        if self.goal is not None:
            object.__setattr__(self, "goal", _check_scalar("goal", self.goal, nonneg=True))
        _validate_bumps(self, 2)

    @classmethod
    def _from_fields(cls, d: dict):
        d = dict(d)
        d["route"] = tuple(tuple(p) for p in d.get("route", ()))
        d["boxes"] = tuple(tuple(b) for b in d.get("boxes", ()))
        return super()._from_fields(d)


TASK_CLASSES: dict[str, type[Task]] = {
    cls.kind: cls for cls in (BumpsTask, MazeTask, UnicycleTask, DeliveryTask, LQRTask, NavTask)
}


def task_from_dict(d: dict) -> Task:
    """Rebuild a task from :meth:`Task.to_dict` output; the ``kind`` field selects the class."""
    if not isinstance(d, dict):
        raise ValueError(f"task: expected a JSON object, got {type(d).__name__}")
    kind = d.get("kind")
    if kind not in TASK_CLASSES:
        raise ValueError(f"kind: unknown task kind {kind!r}; valid kinds: {sorted(TASK_CLASSES)}")
    return TASK_CLASSES[kind]._from_fields(d)


def task_from_json(s: str) -> Task:
    return task_from_dict(json.loads(s))
