"""The route search (:func:`nomj.problems.paths.shortest_path`): the all-edges-at-once search gives
the route and the work count of the edge-by-edge search it replaced, on random rooms and on the
families' own tasks (the tasks of the on-path families are drawn along it: a different route would
be a different benchmark)."""

import heapq

import numpy as np
import pytest

from nomj import compute
from nomj.problems import make
from nomj.problems.paths import _inside, segment_hits_box, shortest_path


def reference_shortest_path(start, goal, walls, clearance, bounds=(0.0, 1.0)):
    """The edge-by-edge search (nomj before 2026-12-17), returning its count, with the endpoints'
    margins of 2026-12-24: an edge from an endpoint within a wall's margin sees that wall grown by
    just less than the endpoint's distance from it; if that leaves no route the search is repeated
    with the margins halved, twice, and only then does it ignore the wall (as every such edge did
    before)."""
    tries, checks, first = [(clearance, False)], 0, True
    while tries:
        c, ignore = tries.pop(0)
        path, n, near = _reference_once(start, goal, walls, c, bounds, ignore)
        checks += n
        if path is not None:
            return path, checks
        if near and first:
            tries = [(clearance / 2, False), (clearance / 4, False), (clearance, True)]
        first = False
    return np.stack([np.asarray(start, float)[:2], np.asarray(goal, float)[:2]]), checks


def _reference_once(start, goal, walls, clearance, bounds, ignore):
    start, goal = np.asarray(start, float)[:2], np.asarray(goal, float)[:2]
    raw = [w.as_tuple() if hasattr(w, "as_tuple") else tuple(w) for w in walls]
    boxes = [(w[0] - clearance, w[1] + clearance, w[2] - clearance, w[3] + clearance) for w in raw]

    def growth(p, w, box):
        if not _inside(p, box):
            return clearance
        gap = max(w[0] - p[0], p[0] - w[1], w[2] - p[1], p[1] - w[3]) - max(1e-6, 1e-3 * clearance)
        return min(gap, clearance) if gap > 0 else -np.inf

    lo, hi = bounds
    nodes = [start, goal]
    push = 1e-6
    for b in boxes:
        for x, dx in ((b[0], -push), (b[1], push)):
            for y, dy in ((b[2], -push), (b[3], push)):
                c = np.array([x + dx, y + dy])
                if lo <= c[0] <= hi and lo <= c[1] <= hi and not any(_inside(c, o) for o in boxes):
                    nodes.append(c)
    n = len(nodes)
    checks = [0]
    g = {0: [growth(start, w, b) for w, b in zip(raw, boxes)], 1: [growth(goal, w, b) for w, b in zip(raw, boxes)]}
    near = any(x < clearance for k in (0, 1) for x in g[k])

    def free(i, j, ignore):
        checks[0] += len(boxes)
        for k, (w, b) in enumerate(zip(raw, boxes)):
            grow = min(g[e][k] if e in (i, j) else clearance for e in (0, 1))
            if grow < clearance and ignore:
                continue
            if np.isfinite(grow) and segment_hits_box(
                nodes[i], nodes[j], (w[0] - grow, w[1] + grow, w[2] - grow, w[3] + grow) if grow < clearance else b
            ):
                return False
        return True

    dist = np.full(n, np.inf)
    prev = np.full(n, -1)
    dist[0] = 0.0
    heap = [(0.0, 0)]
    done = np.zeros(n, bool)
    while heap:
        d, i = heapq.heappop(heap)
        if done[i]:
            continue
        done[i] = True
        if i == 1:
            break
        for j in range(n):
            if done[j] or j == i:
                continue
            nd = d + float(np.linalg.norm(nodes[j] - nodes[i]))
            if nd < dist[j] and free(i, j, ignore):
                dist[j], prev[j] = nd, i
                heapq.heappush(heap, (nd, j))
    if not np.isfinite(dist[1]):
        return None, checks[0], near
    path, k = [], 1
    while k != -1:
        path.append(nodes[k])
        k = prev[k]
    return np.array(path[::-1]), checks[0], near


def _same(start, goal, walls, clearance, bounds=(0.0, 1.0)):
    want, checks = reference_shortest_path(start, goal, walls, clearance, bounds)
    compute.take()
    got = shortest_path(start, goal, walls, clearance, bounds)
    work = compute.take()
    np.testing.assert_array_equal(got, want)  # bit for bit
    assert work.get("route_checks", 0) == checks and work["route_searches"] == 1
    return got


def test_random_rooms_give_the_edge_by_edge_route_bit_for_bit():
    rng = np.random.default_rng(1)
    bends = 0
    for _ in range(400):
        walls = []
        for _ in range(int(rng.integers(0, 12))):
            x, y = rng.uniform(-0.2, 1.2, 2)
            w, h = (0.02 if rng.random() < 0.3 else rng.uniform(0.01, 0.5)), rng.uniform(0.01, 0.5)
            walls.append((x, x + w, y, y + h))
        start, goal = rng.uniform(-0.1, 1.1, 2), rng.uniform(-0.1, 1.1, 2)
        if walls and rng.random() < 0.2:  # a start inside a grown wall leaves it along that wall's edges
            start = np.array([walls[0][0] + 1e-3, walls[0][2] + 1e-3])
        bounds = (0.0, 1.0) if rng.random() < 0.5 else (-0.5, 1.5)
        bends += len(_same(start, goal, walls, float(rng.choice([0.0, 0.03, 0.1])), bounds)) > 2
    assert bends > 100  # the rooms were not all trivial: most routes turn around a wall


@pytest.mark.parametrize(
    "family", ["delivery-onpath-v2", "delivery-robot-v4", "delivery-robot-office-v2", "delivery-robot-crowd-v1"]
)
def test_the_families_routes_are_unchanged(family):
    from nomj.sim.scene import ROBOT_RADIUS
    from nomj.units import DEFAULT_UNITS

    p = make(family)
    for t in p.sample_tasks(6, seed=3):
        walls = [w.as_tuple() for w in t.walls]
        _same(t.x0[:2], t.target[:2], walls, p.config.path_clearance)  # the sampler's route
        _same(t.x0[:2], t.target[:2], walls, ROBOT_RADIUS / DEFAULT_UNITS.length, (-0.5, 1.5))  # route_time's


def test_no_walls_and_a_walled_in_goal_give_the_straight_segment():
    np.testing.assert_array_equal(_same((0.1, 0.5), (0.9, 0.5), [], 0.03), [[0.1, 0.5], [0.9, 0.5]])
    box = [(0.3, 0.7, 0.3, 0.35), (0.3, 0.7, 0.65, 0.7), (0.3, 0.35, 0.3, 0.7), (0.65, 0.7, 0.3, 0.7)]
    np.testing.assert_array_equal(_same((0.1, 0.1), (0.5, 0.5), box, 0.01), [[0.1, 0.1], [0.5, 0.5]])


def test_a_start_within_a_walls_margin_goes_round_the_wall_not_through_it():
    """The bug of 2026-12-24: a start inside a grown wall ignored that wall, and the route went
    straight through it (a replan from beside a doorway's jamb)."""
    from nomj.problems.paths import segments_hit_boxes

    wall = (0.4, 0.6, 0.0, 0.8)
    for start in ((0.38, 0.4), (0.5, 0.83), (0.62, 0.1)):
        route = _same(start, (0.7, 0.4) if start[0] < 0.5 else (0.3, 0.4), [wall], 0.05)
        assert not segments_hit_boxes(route[:-1], route[1:], [wall]).any(), (start, route)
        assert len(route) > 2 and route[:, 1].max() > 0.8  # round the top
        # the route never comes closer to the wall than the start already is
        gap = max(wall[0] - start[0], start[0] - wall[1], wall[2] - start[1], start[1] - wall[3])
        shrunk = (wall[0] - 0.99 * gap, wall[1] + 0.99 * gap, wall[2] - 0.99 * gap, wall[3] + 0.99 * gap)
        assert not segments_hit_boxes(route[:-1], route[1:], [shrunk]).any()
    # inside the wall itself nothing is seen: the old behaviour, a route all the same
    assert len(_same((0.45, 0.4), (0.7, 0.4), [wall], 0.05)) >= 2
