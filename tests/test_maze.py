"""Maze generator (paper Algorithm maze): perfect mazes, loops, rectangles, maze_map export."""

from collections import deque

import numpy as np
import pytest

from nomj.problems import generate_maze, grid_to_walls, walls_to_grid


def _rooms(maze):
    h, w = maze.grid.shape
    return [(x, y) for y in range(0, h, 2) for x in range(0, w, 2)]


def _passages(grid):
    """Open connector cells between two rooms (odd on exactly one axis)."""
    h, w = grid.shape
    return sum(1 for y in range(h) for x in range(w) if grid[y, x] and (x % 2) + (y % 2) == 1)


def _reachable(grid, start):
    h, w = grid.shape
    seen = {start}
    q = deque([start])
    while q:
        x, y = q.popleft()
        for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            n = (x + dx, y + dy)
            if 0 <= n[0] < w and 0 <= n[1] < h and grid[n[1], n[0]] and n not in seen:
                seen.add(n)
                q.append(n)
    return seen


@pytest.mark.parametrize("size", [5, 7, 9, 15])
def test_loop_factor_zero_gives_a_perfect_maze(size):
    for seed in range(5):
        maze = generate_maze(size, size, np.random.default_rng(seed), loop_factor=0.0)
        rooms = _rooms(maze)
        assert all(maze.grid[y, x] == 1 for x, y in rooms)
        assert set(rooms) <= _reachable(maze.grid, maze.start)  # connected
        assert _passages(maze.grid) == len(rooms) - 1  # a spanning tree: no loops
        assert maze.grid[1::2, 1::2].sum() == 0  # pillars stay walls


def test_loops_appear_with_positive_loop_factor():
    rng = np.random.default_rng(3)
    maze = generate_maze(9, 9, rng, loop_factor=0.4)
    rooms = _rooms(maze)
    opened = int(maze.grid.sum()) - (2 * len(rooms) - 1)  # beyond the spanning tree
    assert opened == int(0.4 * (9 // 2) ** 2)  # ⌊λN⌋ walls opened, N = ⌊w/2⌋⌊h/2⌋ = 16 → 6
    assert _passages(maze.grid) > len(rooms) - 1  # so the room graph has cycles
    assert set(rooms) <= _reachable(maze.grid, maze.start)


def test_start_end_open_sizes_odd_and_seeded():
    a = generate_maze(8, 6, np.random.default_rng(11))
    assert a.grid.shape == (7, 9)  # even sizes incremented
    assert a.grid[a.start[1], a.start[0]] == 1 and a.grid[a.end[1], a.end[0]] == 1
    assert a.start == (8, 6) and a.end == (0, 0)
    b = generate_maze(8, 6, np.random.default_rng(11))
    c = generate_maze(8, 6, np.random.default_rng(12))
    assert np.array_equal(a.grid, b.grid)
    assert not np.array_equal(a.grid, c.grid)


def test_51x51_generates_without_recursion_limit():
    maze = generate_maze(51, 51, np.random.default_rng(0), loop_factor=0.0)
    assert _passages(maze.grid) == 26 * 26 - 1
    assert set(_rooms(maze)) <= _reachable(maze.grid, maze.start)


@pytest.mark.parametrize("size", [5, 9, 21])
def test_rectangles_cover_exactly_the_walls_and_are_few(size):
    maze = generate_maze(size, size, np.random.default_rng(size), loop_factor=0.4)
    walls = grid_to_walls(maze.grid)
    assert np.array_equal(walls_to_grid(walls, size, size), maze.grid)
    n_wall_cells = int((maze.grid == 0).sum())
    assert len(walls) < 0.6 * n_wall_cells  # merging runs beats one box per cell
    for w in walls:
        assert 0 <= w.x_left < w.x_right <= 1 and 0 <= w.y_bottom < w.y_top <= 1


def test_maze_map_export_matches_gymnasium_robotics_convention():
    maze = generate_maze(5, 5, np.random.default_rng(0))
    mm = maze.to_maze_map()
    assert len(mm) == 5 and all(len(r) == 5 for r in mm)
    assert mm[0][4] == "r"  # start (4, 4) is in the top row, listed first
    assert mm[4][0] == "g"  # goal (0, 0) bottom-left, listed last
    for y in range(5):
        for x in range(5):
            v = mm[4 - y][x]
            if v in ("r", "g"):
                continue
            assert v == (0 if maze.grid[y, x] else 1)


def test_bad_maze_arguments_name_the_field():
    with pytest.raises(ValueError, match="loop_factor"):
        generate_maze(5, 5, np.random.default_rng(0), loop_factor=1.5)
    with pytest.raises(ValueError, match="width/height"):
        generate_maze(1, 5, np.random.default_rng(0))
