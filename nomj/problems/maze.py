"""Maze generation (paper Algorithm ``maze``) and conversion to wall rectangles.

The generator is the paper's randomized depth-first search with a loop factor, written with an
explicit stack (the recursive form hits Python's recursion limit near 45×45). Grid convention:
``maze[y, x] == 1`` is open (the paper's "carve" value), ``0`` is wall; row ``y = 0`` is the
bottom of the unit square. Cell ``(y, x)`` of an ``h × w`` grid covers
``[x/w, (x+1)/w] × [y/h, (y+1)/h]``. Cells at even coordinates are rooms; odd coordinates
between two rooms are the walls DFS may carve.

Departures from the pseudo-code, each because the pseudo-code would misbehave:

* the loop step samples among the wall cells that qualify (both horizontal or both vertical
  neighbours open) instead of rejection-sampling until one is found, which never terminates
  once no wall qualifies; it stops early in that case;
* "interior" means ``1 ≤ x ≤ w-2`` and ``1 ≤ y ≤ h-2``, so the neighbour test never leaves the grid.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nomj.config import documented

from .base import Problem, _cat, _check_fields, _empty, _env_barrier, _pad_walls, _QuadraticBarrierCost, check_common
from .dynamics import single_integrator_dynamics
from .tasks import MazeTask, Wall

_MOVES = ((2, 0), (-2, 0), (0, 2), (0, -2))


@dataclass(frozen=True)
class Maze:
    """A generated maze: ``grid[y, x] == 1`` open, 0 wall; start and end cells as ``(x, y)``."""

    grid: np.ndarray
    start: tuple[int, int]
    end: tuple[int, int]

    @property
    def width(self) -> int:
        return self.grid.shape[1]

    @property
    def height(self) -> int:
        return self.grid.shape[0]

    def cell_center(self, cell: tuple[int, int]) -> tuple[float, float]:
        x, y = cell
        return ((x + 0.5) / self.width, (y + 0.5) / self.height)

    def walls(self) -> list[Wall]:
        return grid_to_walls(self.grid)

    def to_maze_map(self) -> list[list]:
        """Gymnasium-Robotics ``maze_map``: 1 wall, 0 free, 'r' reset (start), 'g' goal.

        Gymnasium-Robotics lists rows top-down, so the rows are flipped from nomj's bottom-up grid.
        """
        rows = []
        for y in range(self.height - 1, -1, -1):
            row = []
            for x in range(self.width):
                if (x, y) == self.start:
                    row.append("r")
                elif (x, y) == self.end:
                    row.append("g")
                else:
                    row.append(0 if self.grid[y, x] else 1)
            rows.append(row)
        return rows

    def grid_strings(self) -> tuple[str, ...]:
        """Rows bottom-up, '1' wall and '0' free (the :class:`~nomj.problems.tasks.MazeTask` layout)."""
        return tuple("".join("0" if v else "1" for v in row) for row in self.grid)


def _snap_even(v: int, limit: int) -> int:
    v = max(0, min(int(v), limit - 1))
    return v - (v % 2)


def generate_maze(
    width: int, height: int, rng: np.random.Generator, start=None, end=None, loop_factor: float = 0.4
) -> Maze:
    """Randomized DFS maze with loops (paper Algorithm ``maze``).

    Args:
        width, height: grid size; incremented by one when even (the algorithm needs odd sizes).
        rng: numpy random generator (the only source of randomness).
        start, end: ``(x, y)`` cells, snapped to even coordinates. Defaults: the top-right room
            ``(w-1, h-1)`` as start and ``(0, 0)`` as end, matching the paper's ``x0 = (1, 1)``
            and target ``(0, 0)``.
        loop_factor: ``λ ∈ [0, 1]``; ``⌊λ·N⌋`` extra walls are opened, N = ⌊w/2⌋·⌊h/2⌋ as in the paper.

    Returns:
        The :class:`Maze`.
    """
    if width < 3 or height < 3:
        raise ValueError(f"width/height: a maze needs at least 3×3 cells, got {width}×{height}")
    if not 0.0 <= loop_factor <= 1.0:
        raise ValueError(f"loop_factor: must lie in [0, 1], got {loop_factor}")
    w = width + 1 if width % 2 == 0 else width
    h = height + 1 if height % 2 == 0 else height
    start = (w - 1, h - 1) if start is None else start
    end = (0, 0) if end is None else end
    sx, sy = _snap_even(start[0], w), _snap_even(start[1], h)
    ex, ey = _snap_even(end[0], w), _snap_even(end[1], h)

    maze = np.zeros((h, w), dtype=np.int8)
    visited = np.zeros((h, w), dtype=bool)
    # Explicit-stack DFS. Each frame holds a cell and its shuffled remaining moves, which
    # reproduces the recursive visit order exactly.
    visited[sy, sx] = True
    maze[sy, sx] = 1
    stack = [(sx, sy, list(rng.permutation(4)))]
    while stack:
        x, y, moves = stack[-1]
        while moves:
            dx, dy = _MOVES[moves.pop(0)]
            nx, ny = x + dx, y + dy
            if 0 <= nx < w and 0 <= ny < h and not visited[ny, nx]:
                maze[y + dy // 2, x + dx // 2] = 1
                visited[ny, nx] = True
                maze[ny, nx] = 1
                stack.append((nx, ny, list(rng.permutation(4))))
                break
        else:
            stack.pop()

    n_cells = (w // 2) * (h // 2)
    for _ in range(int(np.floor(loop_factor * n_cells))):
        inner = maze[1:-1, 1:-1]
        horiz = (maze[1:-1, :-2] == 1) & (maze[1:-1, 2:] == 1)
        vert = (maze[:-2, 1:-1] == 1) & (maze[2:, 1:-1] == 1)
        ys, xs = np.nonzero((inner == 0) & (horiz | vert))
        if len(ys) == 0:
            break
        i = rng.integers(len(ys))
        maze[ys[i] + 1, xs[i] + 1] = 1
    maze[sy, sx] = 1
    maze[ey, ex] = 1
    return Maze(maze, (sx, sy), (ex, ey))


def grid_to_walls(grid: np.ndarray) -> list[Wall]:
    """Merge wall cells (``grid == 0``) into few axis-aligned rectangles in ``[0, 1]²``.

    Horizontal runs of wall cells are found per row, then identical runs in consecutive rows are
    merged into one taller rectangle. The union of the rectangles is exactly the set of wall cells.
    """
    grid = np.asarray(grid)
    h, w = grid.shape
    open_runs: dict[tuple[int, int], int] = {}  # (x0, x1) -> first row of the growing rectangle
    rects: list[tuple[int, int, int, int]] = []  # (x0, x1, y0, y1) in cells, half-open
    for y in range(h + 1):
        runs = set()
        if y < h:
            x = 0
            while x < w:
                if grid[y, x] == 0:
                    x1 = x
                    while x1 < w and grid[y, x1] == 0:
                        x1 += 1
                    runs.add((x, x1))
                    x = x1
                else:
                    x += 1
        for run in list(open_runs):
            if run not in runs:
                rects.append((run[0], run[1], open_runs.pop(run), y))
        for run in runs:
            open_runs.setdefault(run, y)
    rects.sort(key=lambda r: (r[2], r[0]))
    return [Wall(x0 / w, x1 / w, y0 / h, y1 / h) for x0, x1, y0, y1 in rects]


def walls_to_grid(walls, width: int, height: int) -> np.ndarray:
    """Rasterize rectangles back to a grid (1 open, 0 wall) by cell centres; inverse of :func:`grid_to_walls`."""
    grid = np.ones((height, width), dtype=np.int8)
    xc = (np.arange(width) + 0.5) / width
    yc = (np.arange(height) + 0.5) / height
    for wall in walls:
        mx = (xc > wall.x_left) & (xc < wall.x_right)
        my = (yc > wall.y_bottom) & (yc < wall.y_top)
        grid[np.ix_(my, mx)] = 0
    return grid


def task_from_maze_map(maze_map):
    """A :class:`~nomj.problems.tasks.MazeTask` from a Gymnasium-Robotics ``maze_map`` (rows
    top-down; ``1`` wall, ``0`` free, ``'r'`` reset/start, ``'g'`` goal; ``'c'`` combined cells
    count as free). The map's cells are square: the longer side spans the unit square (10 m in
    MuJoCo), the shorter one its fraction. Start and target are the centres of the ``r`` and ``g``
    cells; the map's own border walls close the maze."""
    from .tasks import MazeTask

    rows = [list(r) for r in maze_map]
    if not rows or len({len(r) for r in rows}) != 1:
        raise ValueError("maze_map: must be a non-empty list of equally long rows")
    valid = {0, 1, "0", "1", "r", "g", "c", "R", "G", "C"}
    bad = {repr(v) for r in rows for v in r if v not in valid}
    if bad:
        raise ValueError(f"maze_map: cells must be 0, 1, 'r', 'g' or 'c', got {', '.join(sorted(bad))}")
    grid = np.array([[0 if str(v) == "1" else 1 for v in r] for r in rows[::-1]], dtype=np.int8)  # bottom-up
    h, w = grid.shape
    n = max(h, w)

    def centre(mark):
        cells = [(x, h - 1 - y) for y, r in enumerate(rows) for x, v in enumerate(r) if str(v).lower() == mark]
        if len(cells) != 1:
            raise ValueError(f"maze_map: needs exactly one {mark!r} cell, found {len(cells)}")
        x, y = cells[0]
        return ((x + 0.5) / n, (y + 0.5) / n)

    walls = tuple(
        Wall(v.x_left * w / n, v.x_right * w / n, v.y_bottom * h / n, v.y_top * h / n) for v in grid_to_walls(grid)
    )
    strings = tuple("".join("0" if v else "1" for v in row) for row in grid)
    return MazeTask(centre("r"), centre("g"), walls, strings)


def _task_grid(task, size: int) -> np.ndarray:
    """The task's cell grid (rows bottom-up, True free); rasterized from its walls when it has none."""
    if task.grid:
        return np.array([[ch == "0" for ch in row] for row in task.grid], dtype=bool)
    return walls_to_grid(task.walls, size, size).astype(bool)


def grid_route(grid: np.ndarray, start, goal) -> np.ndarray:
    """The fewest-cells route through a maze grid (4-connected breadth-first search), as a polyline.

    Args:
        grid: ``(h, w)`` bool, True where free (rows bottom-up); cells are squares of side
            ``1 / max(h, w)`` from the origin (the convention of :func:`task_from_maze_map`).
        start, goal: planar points (paper units).

    Returns:
        ``(M, 2)``: ``start``, the centres of the cells the route passes after the start's own cell
        (collinear centres merged), and ``goal``. A point in a wall cell (a robot against a wall)
        starts from the nearest free cell; a goal that cannot be reached gives the straight segment.
    """
    grid = np.asarray(grid, dtype=bool)
    h, w = grid.shape
    cell = 1.0 / max(h, w)
    free = np.argwhere(grid)  # (y, x)

    def cell_of(p):
        x, y = int(np.clip(p[0] // cell, 0, w - 1)), int(np.clip(p[1] // cell, 0, h - 1))
        if grid[y, x]:
            return x, y
        centres = (free[:, ::-1] + 0.5) * cell
        k = int(np.argmin(np.hypot(*(centres - np.asarray(p)[:2]).T)))
        return int(free[k, 1]), int(free[k, 0])

    start, goal = np.asarray(start, float)[:2], np.asarray(goal, float)[:2]
    (sx, sy), (ex, ey) = cell_of(start), cell_of(goal)
    # breadth-first search on flat cell indices (y * w + x); prev[i] = the cell it was reached from
    free_flat = grid.ravel().tolist()
    s, e = sy * w + sx, ey * w + ex
    prev = [-2] * (h * w)
    prev[s] = -1
    frontier = [s]
    while frontier and prev[e] == -2:
        nxt = []
        for c in frontier:
            x = c % w
            for n, ok in ((c + 1, x + 1 < w), (c - 1, x > 0), (c + w, c + w < h * w), (c - w, c >= w)):
                if ok and prev[n] == -2 and free_flat[n]:
                    prev[n] = c
                    nxt.append(n)
        frontier = nxt
    if prev[e] == -2:
        return np.stack([start, goal])
    cells = []
    c = e
    while c != -1:
        cells.append(c)
        c = prev[c]
    cells = cells[::-1][1:-1]  # between the start's cell and the goal's
    pts = [start] + [np.array([(c % w + 0.5) * cell, (c // w + 0.5) * cell]) for c in cells] + [goal]
    keep = [pts[0]]
    for i in range(1, len(pts) - 1):  # drop centres on a straight line between their neighbours
        a, b, q = keep[-1], pts[i], pts[i + 1]
        if abs((b[0] - a[0]) * (q[1] - a[1]) - (b[1] - a[1]) * (q[0] - a[0])) > 1e-12:
            keep.append(b)
    keep.append(pts[-1])
    return np.stack(keep)


def resample(path, n: int) -> np.ndarray:
    """``n + 1`` points equally spaced in arc length along the polyline ``path``."""
    path = np.asarray(path, float)
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(path, axis=0).T))])
    arc = np.linspace(0.0, cum[-1], n + 1)
    return np.stack([np.interp(arc, cum, path[:, 0]), np.interp(arc, cum, path[:, 1])], 1)


def route_features(grid: np.ndarray, route: np.ndarray) -> np.ndarray:
    """Per route point: its position, and the 3x3 cells around its cell (1 free, 0 wall or outside),
    the local geometry a corner is cut in: ``(K + 1, 2 + 9)``."""
    grid = np.asarray(grid, dtype=bool)
    h, w = grid.shape
    cell = 1.0 / max(h, w)
    padded = np.zeros((h + 2, w + 2), dtype=float)
    padded[1:-1, 1:-1] = grid
    cx = np.clip((route[:, 0] // cell).astype(int), 0, w - 1) + 1
    cy = np.clip((route[:, 1] // cell).astype(int), 0, h - 1) + 1
    patch = padded[cy[:, None] + _PATCH_DY, cx[:, None] + _PATCH_DX]  # (K + 1, 9), rows dy = -1, 0, 1
    return np.concatenate([route, patch], 1)


_PATCH_DY, _PATCH_DX = np.repeat([-1, 0, 1], 3)[None], np.tile([-1, 0, 1], 3)[None]


# --------------------------------------------------------------------------------------------
# Maze (paper §Maze Navigation, eq. Loss_maze)
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class MazeConfig:
    size: int = documented(5, "maze width = height (odd; paper: 5, 7, 9)")
    loop_factor: float = documented(0.4, "loop coefficient of Algorithm maze (paper: 0.4)")
    n_steps: int = documented(500, "Euler steps N_t (paper Table hyper: 500)")
    horizon: float = documented(1.0, "terminal time T (not stated by the paper; nomj: 1)")
    w_r: float = documented(1.0, "weight of the kinetic energy (not stated; nomj: 1)")
    w_B: float = documented(100.0, "weight of the wall barrier ('large'; not stated; nomj: 100)")
    w_T: float = documented(100.0, "weight of |x(T)|^2 ('large'; not stated; nomj: 100)")
    sharpness: float = documented(100.0, "sigmoid sharpness lambda of eq. wall (not stated; nomj: 100)")
    start: str = documented(
        "corner",
        "'corner': x0 = (1, 1), target (0, 0) (the paper); 'free': x0 uniform in a free cell (jitter "
        "+-0.25 cell), target the centre of room (0, 0), and the maze closed by boundary walls (a room "
        "the robot cannot leave; nomj maze*-v2, for closed-loop replanning from anywhere)",
    )

    route_knots: int = documented(
        0,
        "0: the operator sees the walls (and x0), as the paper's App. C; K > 0: it also sees the "
        "fewest-cells route through the maze at K + 1 points and bends it (nomj's MazeRouteOperator, maze*-v3)",
    )

    def __post_init__(self):
        self.validate()

    def validate(self):
        """Raise ValueError naming the first bad field."""
        check_common(self)
        c = self
        if not isinstance(c.route_knots, int) or isinstance(c.route_knots, bool) or c.route_knots < 0:
            raise ValueError(f"route_knots: must be an integer >= 0, got {c.route_knots!r}")
        if not isinstance(c.size, int) or c.size < 3:
            raise ValueError(f"size: must be an integer >= 3, got {c.size!r}")
        _check_fields(c, positive=("sharpness",), nonneg=("w_r", "w_B", "w_T"), unit_interval=("loop_factor",))
        if c.start not in ("corner", "free"):
            raise ValueError(f"start: must be 'corner' or 'free', got {c.start!r}")


#: Boundary walls of the ``start='free'`` mazes: inner faces 0.005 inside the unit square (the maze
#: grid fills it), 0.4 deep outside (as the delivery room, :data:`ROOM_WALLS`).
MAZE_ROOM_WALLS = ((-0.4, 1.4, -0.4, 0.005), (-0.4, 1.4, 0.995, 1.4), (-0.4, 0.005, -0.4, 1.4), (0.995, 1.4, -0.4, 1.4))


class MazeProblem(_QuadraticBarrierCost, Problem):
    """Single integrator through a random maze (paper eq. ``Loss_maze``, Algorithm ``maze``).

    * state ``x ∈ [0,1]²``, control ``u = ẋ``; start ``x0 = (1, 1)``, target ``(0, 0)`` (paper);
    * cost ``J = w_r ∫ ½|u|² dt + w_B ∫ B(x) dt + w_T |x(T)|²``, B the sum of sigmoid walls;
    * tasks: a ``size × size`` maze (Algorithm ``maze``, loop factor 0.4) merged into rectangles;
    * the paper gives no weights, horizon or sharpness for this task: nomj uses ``w_r = 1``,
      ``w_B = w_T = 100``, ``T = 1``, ``λ = 100`` (wall transition width 0.01, a tenth of a 9×9
      cell), and ``N_t = 500`` (Table ``hyper``).
    """

    task_type = MazeTask

    #: environment keys only the operator reads (the NLP takes no parameters for them)
    operator_keys = ("route",)

    def features(self, env):
        """Token ``[x_left, x_right, y_bottom, y_top]`` per wall; no global (start and target are
        fixed, as in the paper), except free-start mazes (``start='free'``): global ``x0``; with
        ``route_knots`` K > 0 the global also holds the route's K + 1 points, each with its 3x3 cells
        (:func:`route_features`), flattened."""
        B = env["x0"].shape[0]
        parts = [env["x0"] if self.config.start == "free" else _empty(env["x0"], B, 0)]
        if self.config.route_knots:
            parts.append(env["route"].reshape(B, -1))
        return env["wall"], env["wall_w"], _cat(parts, -1)

    def operator_recipe(self, architecture=None):
        """Appendix C: Fourier time features and self-attention over the walls; with
        ``route_knots``, nomj's route-conditioned form of it (:class:`~nomj.operators.MazeRouteOperator`)."""
        super().operator_recipe(architecture)
        if self.config.route_knots:
            return "MazeRouteOperator", {"knots": self.config.route_knots, "horizon": self.config.horizon}
        return "MazeOperator", {}

    def route(self, task) -> np.ndarray:
        """The task's fewest-cells route (:func:`grid_route`) at ``route_knots + 1`` points equally
        spaced in arc length, with their 3x3 cells: ``(K + 1, 11)``."""
        grid = _task_grid(task, self.config.size)
        return route_features(grid, resample(grid_route(grid, task.x0, task.target), self.config.route_knots))

    dynamics = single_integrator_dynamics(2)

    #: the most merged wall rectangles of a maze of each size: the maximum over 20,000 seeded
    #: mazes (seed 2026) plus one; the NLP baseline pads its wall parameters to it (seed 0's maze
    #: has 12 walls at 9x9, held-out mazes up to 16)
    MAX_WALLS = {5: 5, 7: 10, 9: 17}

    @property
    def max_walls(self) -> int:
        """Wall rectangles a task of this family can have (sizes outside :data:`MAX_WALLS`: the
        bound pillars + uncarved connectors of the grid, which every merged rectangle contains)."""
        n = self.config.size
        extra = len(MAZE_ROOM_WALLS) if self.config.start == "free" else 0
        if n in self.MAX_WALLS:
            return self.MAX_WALLS[n] + extra
        rooms, pillars = ((n + 1) // 2) ** 2, ((n - 1) // 2) ** 2
        connectors = 2 * ((n + 1) // 2) * ((n - 1) // 2)
        return pillars + connectors - (rooms - 1) + extra

    @property
    def intrinsic_dim(self) -> int:
        # A maze is discrete: count the room-connecting wall cells that DFS may carve.
        n = self.config.size // 2 + 1
        return 2 * n * (n - 1)

    @property
    def initial_dim(self) -> int:
        return 0

    def sample(self, rng) -> MazeTask:
        c = self.config
        maze = generate_maze(c.size, c.size, rng, loop_factor=c.loop_factor)
        if c.start == "corner":
            return MazeTask((1.0, 1.0), (0.0, 0.0), tuple(maze.walls()), maze.grid_strings())
        grid = maze.grid_strings()  # rows bottom-up, '0' free
        free = [(x, y) for y, row in enumerate(grid) for x, ch in enumerate(row) if ch == "0" and (x, y) != (0, 0)]
        cx, cy = free[int(rng.integers(len(free)))]
        jx, jy = rng.uniform(-0.25, 0.25, 2)
        n = c.size
        x0 = ((cx + 0.5 + jx) / n, (cy + 0.5 + jy) / n)
        walls = tuple(maze.walls()) + tuple(Wall(*w) for w in MAZE_ROOM_WALLS)
        return MazeTask(x0, (0.5 / n, 0.5 / n), walls, grid)

    def arrays(self, tasks, max_bumps=None, max_walls=None):
        tasks = [self.check_task(t) for t in tasks]
        out = {"x0": np.array([t.x0 for t in tasks]), "target": np.array([t.target for t in tasks])}
        out.update(_pad_walls(tasks, max_walls))
        if self.config.route_knots:
            out["route"] = np.stack([self.route(t) for t in tasks])
        return out

    def barrier(self, t, x, env, ops):
        return _env_barrier(t, x, env, ops, 2, "density", self.config.sharpness)

    def weights(self):
        return self.config.w_r, self.config.w_B, self.config.w_T
