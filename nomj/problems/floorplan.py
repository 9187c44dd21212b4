"""Rooms nobody drew: a seeded floor-plan generator for the delivery task, and its difficulty measures.

:func:`generate` lays out, inside the room's four boundary walls (paper units, the unit square):

* a grid of 1-3 x 1-3 rooms, cut at random positions (rooms at least ``min_room`` wide), with
  probability ``corridor_p`` one extra row as a corridor that runs the full width;
* interior walls ``wall_thickness`` thick between neighbouring spaces; a doorway
  (``door_low``..``door_high`` wide) on every edge of a random spanning tree of the spaces, and on each
  other edge with probability ``extra_door_p`` - so every space is reachable;
* furniture boxes in the rooms (``0..max_furniture`` each, sides ``box_low``..``box_high``), each
  kept ``passage`` from every wall, every other box and every doorway's approach: no gap anywhere is
  narrower than ``passage`` (1.2 m: the robot's 0.36 m plus the planners' wall growth of 0.48 m on
  each side), so furniture never cuts a room or a door off, not even in a planner's view;
* a start and a target, in different spaces when there are several, ``clearance`` from everything.

By construction the target is reachable and the start is not inside a wall; :func:`check` verifies
both with the project's route search (:func:`nomj.problems.paths.shortest_path` on the walls grown
by the robot's radius) and ``tests/test_floorplan.py`` checks 10,000 seeds.

:func:`difficulty` measures a layout along its walls-only route (BARN's measures, Perille et al.
2020, computed at the route's points rather than over every cell): the mean distance to the
closest obstacle, the dispersion (occupancy changes along 16 rays of 1.5 m, averaged), the
characteristic dimension (the mean over route points of the shortest of the four axis-aligned
free spans through it), the route's length and its turns (the sum of its heading changes).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from nomj.config import documented

from .tasks import Wall

#: the robot's footprint radius in paper units (0.18 m; nomj.sim.scene.ROBOT_RADIUS / 10 m)
ROBOT_RADIUS_PAPER = 0.018


@dataclass(frozen=True)
class FloorPlanConfig:
    rooms_x_max: int = documented(3, "rooms across ~ U{1..rooms_x_max}")
    rooms_y_max: int = documented(3, "rows of rooms ~ U{1..rooms_y_max}")
    min_room: float = documented(0.22, "narrowest room, paper units (2.2 m)")
    corridor_p: float = documented(0.5, "probability of a corridor row across the full width")
    corridor_low: float = documented(0.12, "corridor width ~ U[corridor_low, corridor_high], paper units")
    corridor_high: float = documented(0.18, "upper end of the corridor width")
    wall_thickness: float = documented(0.02, "interior wall thickness, paper units (0.2 m)")
    door_low: float = documented(
        0.13,
        "doorway width ~ U[door_low, door_high], paper units (1.3-1.8 m: the planners grow walls by 0.48 m each "
        "side, ROBOT_PLANNING_MARGIN, and a 1 m door would be shut in their view)",
    )
    door_high: float = documented(0.18, "upper end of the doorway width")
    extra_door_p: float = documented(0.3, "probability of a doorway on a wall between spaces beyond the spanning tree")
    max_furniture: int = documented(2, "furniture boxes per room ~ U{0..max_furniture}")
    box_low: float = documented(0.04, "furniture box sides ~ U[box_low, box_high], paper units")
    box_high: float = documented(0.12, "upper end of the box sides")
    passage: float = documented(
        0.12, "the narrowest gap furniture may leave, paper units (1.2 m: open in the planners' grown view too)"
    )
    clearance: float = documented(0.05, "start and target keep this distance from every wall and box")

    def __post_init__(self):
        for name in ("rooms_x_max", "rooms_y_max", "max_furniture"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= 6 or (name != "max_furniture" and v < 1):
                raise ValueError(f"{name}: must be an integer in [{0 if name == 'max_furniture' else 1}, 6], got {v!r}")
        for name in ("corridor_p", "extra_door_p"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"{name}: must lie in [0, 1], got {getattr(self, name)!r}")
        for lo, hi in (("corridor_low", "corridor_high"), ("door_low", "door_high"), ("box_low", "box_high")):
            a, b = getattr(self, lo), getattr(self, hi)
            if not 0 < a <= b < 0.5:
                raise ValueError(f"{lo}: must satisfy 0 < {lo} <= {hi} < 0.5, got {a!r} / {b!r}")
        for name in ("min_room", "wall_thickness", "passage", "clearance"):
            if not 0 < getattr(self, name) < 0.5:
                raise ValueError(f"{name}: must lie in (0, 0.5), got {getattr(self, name)!r}")
        if self.door_low < 2 * ROBOT_RADIUS_PAPER + 0.02:
            raise ValueError(f"door_low: must leave the robot (0.36 m) a passage, >= 0.056; got {self.door_low!r}")
        if self.passage < 2 * ROBOT_RADIUS_PAPER:
            raise ValueError(f"passage: must be at least the robot's diameter (0.036), got {self.passage!r}")
        if self.min_room < self.door_high + 2 * self.wall_thickness:
            raise ValueError(f"min_room: must hold a doorway, >= door_high + 2 wall_thickness; got {self.min_room!r}")


def largest_margin(config: FloorPlanConfig | None = None) -> float:
    """The wall growth (``layout_margin``) a generated layout can honour, exclusive: its doorways and
    furniture passages stay open while twice the growth is narrower than them, and its start and
    target, ``clearance`` from every wall, stay outside walls grown by less (but for a box's corner,
    :func:`swallowed`). Walls grown this much or more would swallow them or shut the doors."""
    c = config or FloorPlanConfig()
    return min(c.clearance, c.door_low / 2, c.passage / 2)


def swallowed(plan: FloorPlan, margin: float) -> str | None:
    """``'start'`` or ``'target'`` where the layout's walls grown by ``margin`` (boxes, as
    :meth:`Wall.grown` grows them: a corner reaches ``margin`` x sqrt 2) hold it, else None."""
    for name, p in (("start", plan.start), ("target", plan.target)):
        for w in plan.walls:
            g = w.grown(margin)
            if g.x_left <= p[0] <= g.x_right and g.y_bottom <= p[1] <= g.y_top:
                return name
    return None


@dataclass(frozen=True)
class FloorPlan:
    walls: tuple[Wall, ...]  # the interior walls and furniture (the boundary walls are the family's)
    furniture: int
    spaces: int
    doors: int
    start: tuple[float, float]
    target: tuple[float, float]
    start_heading: float
    target_heading: float


INNER = (0.02, 0.98)  # the boundary walls' inner faces (nomj.problems.delivery.ROOM_WALL_THICKNESS)


def _cuts(rng, n: int, lo: float, hi: float, min_size: float) -> list[float]:
    """``n - 1`` cut positions in (lo, hi) leaving every part at least ``min_size``."""
    if n <= 1:
        return []
    for _ in range(200):
        c = np.sort(rng.uniform(lo + min_size, hi - min_size, n - 1))
        edges = np.concatenate([[lo], c, [hi]])
        if np.all(np.diff(edges) >= min_size):
            return c.tolist()
    return np.linspace(lo, hi, n + 1)[1:-1].tolist()


def _box(x0, x1, y0, y1) -> Wall:
    return Wall(float(min(x0, x1)), float(max(x0, x1)), float(min(y0, y1)), float(max(y0, y1)))


def _overlap(a, b, gap: float = 0.0) -> bool:
    return a[0] - gap < b[1] and b[0] - gap < a[1] and a[2] - gap < b[3] and b[2] - gap < a[3]


def generate(rng, config: FloorPlanConfig = FloorPlanConfig()) -> FloorPlan:
    """One seeded layout (module docstring)."""
    c = config
    lo, hi = INNER
    t = c.wall_thickness / 2
    nx = int(rng.integers(1, c.rooms_x_max + 1))
    ny = int(rng.integers(1, c.rooms_y_max + 1))
    corridor = rng.uniform() < c.corridor_p
    width = float(rng.uniform(c.corridor_low, c.corridor_high)) if corridor else 0.0
    xs = [lo, *_cuts(rng, nx, lo, hi, c.min_room), hi]
    # rows: ny rooms high, and the corridor (if any) inserted at a random row boundary
    room_h = hi - lo - width
    if room_h < ny * c.min_room:
        ny = max(1, int(room_h // c.min_room))
    ys_rooms = [lo, *_cuts(rng, ny, lo, lo + room_h, c.min_room), lo + room_h]
    rows = [(ys_rooms[k], ys_rooms[k + 1], False) for k in range(ny)]
    if corridor:
        at = int(rng.integers(0, ny + 1))
        shifted = [
            (a + (width if k >= at else 0.0), b + (width if k >= at else 0.0), f) for k, (a, b, f) in enumerate(rows)
        ]
        y_c = lo + sum(rows[k][1] - rows[k][0] for k in range(at))
        rows = shifted[:at] + [(y_c, y_c + width, True)] + shifted[at:]
    # spaces: (x0, x1, y0, y1); the corridor is one space across the width
    spaces, index = [], {}
    for r, (y0, y1, is_corridor) in enumerate(rows):
        if is_corridor:
            index[(r, "c")] = len(spaces)
            spaces.append((lo, hi, y0, y1))
        else:
            for i in range(nx):
                index[(r, i)] = len(spaces)
                spaces.append((xs[i], xs[i + 1], y0, y1))
    # walls between neighbouring spaces: (space a, space b, orientation, fixed coordinate, span lo, span hi)
    edges = []
    for r, (y0, y1, is_corridor) in enumerate(rows):
        if not is_corridor:
            for i in range(nx - 1):
                edges.append((index[(r, i)], index[(r, i + 1)], "v", xs[i + 1], y0, y1))
        if r + 1 < len(rows):
            up_corridor = rows[r + 1][2]
            for i in range(nx):
                a = index[(r, "c")] if is_corridor else index[(r, i)]
                b = index[(r + 1, "c")] if up_corridor else index[(r + 1, i)]
                edges.append((a, b, "h", y1, xs[i], xs[i + 1]))
    # a random spanning tree (Kruskal on shuffled edges), then extra doors
    parent = list(range(len(spaces)))

    def find(k):
        while parent[k] != k:
            parent[k] = parent[parent[k]]
            k = parent[k]
        return k

    doors = []
    for e in rng.permutation(len(edges)):
        a, b = edges[e][:2]
        ra, rb = find(a), find(b)
        if ra != rb:
            parent[ra] = rb
            doors.append(int(e))
        elif rng.uniform() < c.extra_door_p:
            doors.append(int(e))
    walls, door_zones = [], []
    for e, (_a, _b, kind, at_, s0, s1) in enumerate(edges):
        s0, s1 = s0 + (t if s0 > lo else 0.0), s1 - (t if s1 < hi else 0.0)  # not into the crossing walls
        pieces = [(s0, s1)]
        if e in doors:
            d = float(rng.uniform(c.door_low, c.door_high))
            d = min(d, s1 - s0 - 2 * c.wall_thickness)
            u_lo = s0 + c.wall_thickness
            u = float(rng.uniform(u_lo, max(u_lo, s1 - c.wall_thickness - d)))  # equal bounds up to rounding
            pieces = [(s0, u), (u + d, s1)]
            zone = (u, u + d, at_ - t - c.passage, at_ + t + c.passage)
            door_zones.append(zone if kind == "h" else (zone[2], zone[3], zone[0], zone[1]))
        for p0, p1 in pieces:
            if p1 - p0 > 1e-6:
                walls.append(_box(p0, p1, at_ - t, at_ + t) if kind == "h" else _box(at_ - t, at_ + t, p0, p1))
    # furniture
    boundary = [(-1.0, lo, -1.0, 2.0), (hi, 2.0, -1.0, 2.0), (-1.0, 2.0, -1.0, lo), (-1.0, 2.0, hi, 2.0)]
    obstacles = [w.as_tuple() for w in walls] + boundary
    furniture = 0
    for k, (x0, x1, y0, y1) in enumerate(spaces):
        if (x1 - x0) < c.min_room - 1e-9 or any(rows[r][2] and index.get((r, "c")) == k for r in range(len(rows))):
            continue  # corridors stay clear
        for _ in range(int(rng.integers(0, c.max_furniture + 1))):
            for _attempt in range(30):
                w, h = rng.uniform(c.box_low, c.box_high, 2)
                bx = rng.uniform(x0 + t, x1 - t - w)
                by = rng.uniform(y0 + t, y1 - t - h)
                box = (bx, bx + w, by, by + h)
                if not any(_overlap(box, o, c.passage) for o in obstacles) and not any(
                    _overlap(box, z) for z in door_zones
                ):
                    obstacles.append(box)
                    walls.append(_box(*box))
                    furniture += 1
                    break

    # start and target
    def clear_point(space):
        x0, x1, y0, y1 = space
        for _ in range(500):
            p = rng.uniform((x0, y0), (x1, y1))
            if all(_dist_box(p, o) >= c.clearance for o in obstacles):
                return p
        return None

    order = rng.permutation(len(spaces))
    start = target = None
    for k in order:
        start = clear_point(spaces[k])
        if start is not None:
            s_space = k
            break
    if start is None:
        raise RuntimeError("floorplan: no free place for the start in any space; relax clearance or furniture")
    others = [k for k in order if k != s_space] or [s_space]
    far = sorted(others, key=lambda k: -math.hypot(*(np.mean(np.reshape(spaces[k], (2, 2)), 1) - start)))
    for k in far:
        target = clear_point(spaces[k])
        if target is not None and math.hypot(*(target - start)) > 0.2:
            break
    return FloorPlan(
        walls=tuple(walls),
        furniture=furniture,
        spaces=len(spaces),
        doors=len(doors),
        start=(float(start[0]), float(start[1])),
        target=(float(target[0]), float(target[1])),
        start_heading=float(rng.uniform(-math.pi, math.pi)),
        target_heading=float(rng.uniform(-math.pi, math.pi)),
    )


def _dist_box(p, b) -> float:
    dx = max(b[0] - p[0], 0.0, p[0] - b[1])
    dy = max(b[2] - p[1], 0.0, p[1] - b[3])
    return math.hypot(dx, dy)


def route(walls, start, target, clearance: float = ROBOT_RADIUS_PAPER) -> np.ndarray | None:
    """The walls-only shortest route (the project's route search, walls grown by ``clearance``), or
    None when there is none."""
    from .paths import segments_hit_boxes, shortest_path

    path = shortest_path(start, target, walls, clearance)
    boxes = [(w.x_left - clearance, w.x_right + clearance, w.y_bottom - clearance, w.y_top + clearance) for w in walls]
    for p, q in zip(path[:-1], path[1:]):
        if np.any(segments_hit_boxes(p, q, boxes)):
            return None
    return path


def check(plan: FloorPlan, boundary=()) -> str | None:
    """Why a layout is unusable (a start or target inside a wall, or no route), or None."""
    walls = tuple(boundary) + plan.walls
    for name, p in (("start", plan.start), ("target", plan.target)):
        if any(_dist_box(p, w.as_tuple()) < ROBOT_RADIUS_PAPER for w in walls):
            return f"{name} {p} inside a wall"
    if route(walls, plan.start, plan.target) is None:
        return "no route from the start to the target"
    return None


def _occupied(points, walls) -> np.ndarray:
    w = np.array([x.as_tuple() for x in walls])
    p = np.asarray(points)[..., None, :]
    inside = (w[:, 0] <= p[..., 0]) & (p[..., 0] <= w[:, 1]) & (w[:, 2] <= p[..., 1]) & (p[..., 1] <= w[:, 3])
    return (
        inside.any(-1)
        | (np.asarray(points)[..., 0] < 0)
        | (np.asarray(points)[..., 0] > 1)
        | (np.asarray(points)[..., 1] < 0)
        | (np.asarray(points)[..., 1] > 1)
    )


def difficulty(walls, path: np.ndarray, step: float = 0.02, ray_length: float = 0.15) -> dict:
    """BARN's difficulty measures along a route (module docstring), paper units."""
    path = np.asarray(path, dtype=float)
    seg = np.diff(path, axis=0)
    lengths = np.hypot(*seg.T)
    total = float(lengths.sum())
    heading = np.arctan2(seg[:, 1], seg[:, 0])
    turns = float(np.abs((np.diff(heading) + np.pi) % (2 * np.pi) - np.pi).sum()) if len(heading) > 1 else 0.0
    s = np.arange(0.0, total + 1e-12, step)
    cum = np.concatenate([[0.0], np.cumsum(lengths)])
    pts = np.stack([np.interp(s, cum, path[:, 0]), np.interp(s, cum, path[:, 1])], 1)
    w = np.array([x.as_tuple() for x in walls])
    dx = np.maximum(np.maximum(w[None, :, 0] - pts[:, None, 0], pts[:, None, 0] - w[None, :, 1]), 0.0)
    dy = np.maximum(np.maximum(w[None, :, 2] - pts[:, None, 1], pts[:, None, 1] - w[None, :, 3]), 0.0)
    closest = np.hypot(dx, dy).min(1)
    angles = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    r = np.arange(step, ray_length + 1e-12, step / 2)
    rays = (
        pts[:, None, None, :] + r[None, None, :, None] * np.stack([np.cos(angles), np.sin(angles)], 1)[None, :, None, :]
    )
    occ = _occupied(rays, walls)  # (P, 16, R)
    dispersion = float(np.mean(np.abs(np.diff(occ.astype(int), axis=2)).sum(2)))
    spans = []
    far = np.arange(step / 2, 1.0, step / 2)
    for dx_, dy_ in ((1, 0), (0, 1)):
        d = np.array([dx_, dy_], float)
        fwd = _occupied(pts[:, None, :] + far[None, :, None] * d, walls)
        back = _occupied(pts[:, None, :] - far[None, :, None] * d, walls)
        first = lambda o: np.where(o.any(1), far[np.argmax(o, 1)], 1.0)  # noqa: E731
        spans.append(first(fwd) + first(back))
    char_dim = float(np.mean(np.minimum(*spans)))
    return {
        "closest_obstacle": float(closest.mean()),
        "dispersion": dispersion,
        "characteristic_dimension": char_dim,
        "route_length": total,
        "route_turns": turns,
    }
