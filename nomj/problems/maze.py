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

from .tasks import Wall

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


def generate_maze(width: int, height: int, rng: np.random.Generator, start=None, end=None,
                  loop_factor: float = 0.4) -> Maze:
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

    walls = tuple(Wall(v.x_left * w / n, v.x_right * w / n, v.y_bottom * h / n, v.y_top * h / n)
                  for v in grid_to_walls(grid))
    strings = tuple("".join("0" if v else "1" for v in row) for row in grid)
    return MazeTask(centre("r"), centre("g"), walls, strings)
