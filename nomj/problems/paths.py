"""Shortest collision-free paths among axis-aligned walls (a visibility graph), paper units.

The delivery families that put pedestrians *on the way* (``pedestrian_placement = "path"``)
need the route a planner takes through the walls-only room before it knows of any pedestrian.
Solving the NLP inside a sampler would make the problems depend on the solvers and cost a second
per task; the geometric shortest path among the walls grown by a clearance is the route the
full-information optimum follows up to its smoothing of the corners (the free-time cost weighs
time, i.e. length, against a barrier that is flat away from the walls), and it costs
microseconds.

Nodes are the start, the goal and the corners of every grown rectangle (pushed out by a hair so
that a path along an edge is not "inside"); an edge joins two nodes when the segment between
them enters no grown rectangle; Dijkstra on the graph gives the shortest path. A start or goal
inside a grown rectangle (a robot close to a wall) may leave it: edges from that endpoint see that
rectangle grown only by just less than the endpoint's own distance from the wall
(:func:`endpoint_growth`), so they may leave the margin but not pass through the wall; when that
leaves no route (an endpoint in a slot narrower than two margins) the margins are halved, twice,
and only then are the rectangles that contain the endpoint ignored (until 2026-12-24 they always
were: a replan from beside a doorway's jamb could route through the jamb).
"""

from __future__ import annotations

import heapq
import math

import numpy as np

_EPS = 1e-9


def segment_hits_box(p, q, box, eps: float = 1e-7) -> bool:
    """Whether the open segment ``p → q`` enters the open box ``[x_left, x_right, y_bottom, y_top]``
    shrunk by ``eps`` (Liang–Barsky slab clipping)."""
    x0, x1, y0, y1 = box[0] + eps, box[1] - eps, box[2] + eps, box[3] - eps
    d = (q[0] - p[0], q[1] - p[1])
    t_lo, t_hi = 0.0, 1.0
    for start, delta, lo, hi in ((p[0], d[0], x0, x1), (p[1], d[1], y0, y1)):
        if abs(delta) < _EPS:
            if not lo < start < hi:
                return False
            continue
        a, b = (lo - start) / delta, (hi - start) / delta
        if a > b:
            a, b = b, a
        t_lo, t_hi = max(t_lo, a), min(t_hi, b)
        if t_lo >= t_hi:
            return False
    return True


def segments_hit_boxes(p, q, boxes, eps: float = 1e-7) -> np.ndarray:
    """:func:`segment_hits_box` for every segment ``p[i] → q[i]`` against every box, vectorized:
    ``(S, M)`` bool for ``p``, ``q`` ``(S, 2)`` and ``boxes`` ``(M, 4)``."""
    p, q = np.asarray(p, float).reshape(-1, 2), np.asarray(q, float).reshape(-1, 2)
    b = np.asarray(boxes, float).reshape(-1, 4) + np.array([eps, -eps, eps, -eps])
    t_lo = np.zeros((len(p), len(b)))
    t_hi = np.ones((len(p), len(b)))
    ok = np.ones((len(p), len(b)), dtype=bool)
    for axis in (0, 1):
        start, delta = p[:, axis, None], (q - p)[:, axis, None]
        lo, hi = b[None, :, 2 * axis], b[None, :, 2 * axis + 1]
        parallel = np.abs(delta) < _EPS
        ok &= ~parallel | ((lo < start) & (start < hi))
        safe = np.where(parallel, 1.0, delta)
        a, c = (lo - start) / safe, (hi - start) / safe
        t_lo = np.where(parallel, t_lo, np.maximum(t_lo, np.minimum(a, c)))
        t_hi = np.where(parallel, t_hi, np.minimum(t_hi, np.maximum(a, c)))
    return ok & (t_lo < t_hi)


def _inside(p, box) -> bool:
    return box[0] < p[0] < box[1] and box[2] < p[1] < box[3]


def endpoint_growth(p, grown, clearance: float) -> np.ndarray:
    """For each box (a wall grown by ``clearance``), how far it is grown for the edges of the
    endpoint ``p``: ``clearance`` when ``p`` lies outside it; when ``p`` lies within ``clearance`` of
    the wall, just less than ``p``'s own (axis-wise) distance from the wall, so that an edge may leave
    the wall's margin but never come closer to the wall than ``p`` already is; ``-inf`` (the box is
    not seen) when ``p`` lies in the wall itself.

    Until 2026-12-24 an endpoint inside a grown box ignored that box altogether, and a replan from
    within the margin of a wall could route straight through it (163 of 270 positions within
    0.35 m of a wall in office-v2 layouts, 107 of 560 in crowd rooms; none now)."""
    p = np.asarray(p, float)[:2]
    grown = np.asarray(grown, float).reshape(-1, 4)
    inside = (grown[:, 0] < p[0]) & (p[0] < grown[:, 1]) & (grown[:, 2] < p[1]) & (p[1] < grown[:, 3])
    # the largest growth that leaves p outside: the largest of its axis gaps to the wall
    gap = np.stack(
        [
            grown[:, 0] + clearance - p[0],
            p[0] - grown[:, 1] + clearance,
            grown[:, 2] + clearance - p[1],
            p[1] - grown[:, 3] + clearance,
        ],
        1,
    ).max(1)
    keep = gap - max(1e-6, 1e-3 * clearance)
    return np.where(~inside, clearance, np.where(keep > 0.0, np.minimum(keep, clearance), -np.inf))


def _hits_grown(p, qs, grown, clearance: float, growth: np.ndarray) -> np.ndarray:
    """:func:`segments_hit_boxes` of the edges ``p → qs[i]`` against the walls grown by ``growth``
    (per box; ``-inf``: never hit) instead of ``clearance``."""
    qs = np.asarray(qs, float).reshape(-1, 2)
    shrink = np.where(np.isfinite(growth), clearance - growth, 0.0)
    boxes = grown + shrink[:, None] * np.array([1.0, -1.0, 1.0, -1.0])
    hit = segments_hit_boxes(np.repeat(np.asarray(p, float)[None, :2], len(qs), 0), qs, boxes)
    hit[:, ~np.isfinite(growth)] = False
    return hit


def _search(n: int, free, length):
    """Dijkstra from node 0 to node 1 on the visibility ``free[i][j]`` and ``length[i][j]``
    (lists): the distances, the predecessors, and how many edges it looked at."""
    looked = 0
    dist = [math.inf] * n
    prev = [-1] * n
    dist[0] = 0.0
    heap = [(0.0, 0)]
    done = [False] * n
    while heap:
        d, i = heapq.heappop(heap)
        if done[i]:
            continue
        done[i] = True
        if i == 1:
            break
        free_i, len_i = free[i], length[i]
        for j in range(n):
            if done[j] or j == i:
                continue
            nd = d + len_i[j]
            if nd < dist[j]:
                looked += 1
                if free_i[j]:
                    dist[j], prev[j] = nd, i
                    heapq.heappush(heap, (nd, j))
    return dist, prev, looked


def shortest_path(start, goal, walls, clearance: float, bounds=(0.0, 1.0)) -> np.ndarray:
    """Shortest polyline from ``start`` to ``goal`` that keeps ``clearance`` from every wall.

    Args:
        start, goal: planar points.
        walls: rectangles ``[x_left, x_right, y_bottom, y_top]`` (tuples or :class:`Wall`).
        clearance: growth of every wall (paper units).
        bounds: corners outside ``[lo, hi]²`` are not used as waypoints.

    Returns:
        ``(K, 2)`` waypoints from start to goal. When no path exists (a goal walled in), the
        straight segment is returned.

    Every edge's visibility and length are computed at once (:func:`segments_hit_boxes`: the same
    floating-point decisions as :func:`segment_hits_box`, pair for pair) and Dijkstra reads them;
    the route and the work meter's count (the boxes of every edge the search looks at) are those of
    the edge-by-edge search this replaced (tests/test_paths.py keeps it as the reference), about
    10x faster on a delivery room (docs/results.md, The route search's visibility in one pass).
    """
    start, goal = np.asarray(start, float)[:2], np.asarray(goal, float)[:2]
    raw = np.array([w.as_tuple() if hasattr(w, "as_tuple") else tuple(w) for w in walls], float).reshape(-1, 4)
    # an endpoint within a wall's margin (a replan from beside a doorway's jamb, a target by a desk):
    # its edges see that wall grown only as far as keeps the endpoint out (endpoint_growth); when that
    # leaves no route (the endpoint in a slot narrower than two margins, which the corners of grown
    # boxes do not reach), the search is repeated with the margins halved, twice, and only then do
    # the endpoint's edges ignore the wall, as every such edge did until 2026-12-24
    tries, looked, first = [(clearance, False)], 0, True
    while tries:
        c, ignore = tries.pop(0)
        path, seen, near = _route(start, goal, raw, c, bounds, ignore)
        looked += seen
        if path is not None:
            break
        if near and first:
            tries = [(clearance / 2, False), (clearance / 4, False), (clearance, True)]
        first = False
    from nomj.compute import count  # the work meter (compute = "modelled")

    count("route_searches")
    count("route_checks", looked)
    return np.stack([start, goal]) if path is None else path


def _route(start, goal, raw, clearance, bounds, ignore: bool):
    """One visibility-graph search with the walls ``raw`` grown by ``clearance``: the route or None,
    the work (edges looked at × boxes), and whether an endpoint lies within a wall's margin."""
    m = len(raw)
    B = raw + clearance * np.array([-1.0, 1.0, -1.0, 1.0])
    growth = [endpoint_growth(start, B, clearance), endpoint_growth(goal, B, clearance)]
    near = m > 0 and bool((growth[0] < clearance).any() or (growth[1] < clearance).any())
    lo, hi = bounds
    push = 1e-6
    # the corners, box by box in the order (x0, y0), (x0, y1), (x1, y0), (x1, y1), pushed out a hair
    cx = np.stack([B[:, 0] - push, B[:, 0] - push, B[:, 1] + push, B[:, 1] + push], 1).reshape(-1)
    cy = np.stack([B[:, 2] - push, B[:, 3] + push, B[:, 2] - push, B[:, 3] + push], 1).reshape(-1)
    inside = (
        (B[None, :, 0] < cx[:, None])
        & (cx[:, None] < B[None, :, 1])
        & (B[None, :, 2] < cy[:, None])
        & (cy[:, None] < B[None, :, 3])
    ).any(1)
    keep = (lo <= cx) & (cx <= hi) & (lo <= cy) & (cy <= hi) & ~inside
    nodes = np.concatenate([np.stack([start, goal]), np.stack([cx[keep], cy[keep]], 1)])
    n = len(nodes)
    P, Q = np.repeat(nodes, n, axis=0), np.tile(nodes, (n, 1))  # edge i -> j at row i * n + j
    hits = segments_hit_boxes(P, Q, B).reshape(n, n, m) if m else np.zeros((n, n, 0), bool)
    if near:
        g = [np.where(x < clearance, -np.inf, x) for x in growth] if ignore else growth
        for k in (0, 1):
            hits[k] = hits[:, k] = _hits_grown(nodes[k], nodes, B, clearance, g[k])
        hits[0, 1] = hits[1, 0] = _hits_grown(nodes[0], nodes[1:2], B, clearance, np.minimum(*g))[0]
    length = np.linalg.norm(Q - P, axis=1).reshape(n, n).tolist()
    dist, prev, looked = _search(n, (~hits.any(2)).tolist(), length)
    if not math.isfinite(dist[1]):
        return None, looked * m, near
    path, k = [], 1
    while k != -1:
        path.append(nodes[k])
        k = prev[k]
    return np.array(path[::-1]), looked * m, near


def point_at_fraction(path: np.ndarray, s: float) -> tuple[np.ndarray, np.ndarray]:
    """The point at arc-length fraction ``s`` ∈ [0, 1] of a polyline, and the unit tangent there."""
    seg = np.diff(path, axis=0)
    lengths = np.linalg.norm(seg, axis=1)
    total = float(lengths.sum())
    if total <= 0:
        return path[0].copy(), np.array([1.0, 0.0])
    target = s * total
    k = int(np.searchsorted(np.cumsum(lengths), target, side="left"))
    k = min(k, len(lengths) - 1)
    before = float(lengths[:k].sum())
    tangent = seg[k] / max(lengths[k], _EPS)
    return path[k] + (target - before) * tangent, tangent


def distance_to_path(point, path: np.ndarray) -> float:
    """Euclidean distance from a point to a polyline."""
    p = np.asarray(point, float)[:2]
    a, b = path[:-1], path[1:]
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), _EPS), 0.0, 1.0)
    return float(np.min(np.linalg.norm(a + t[:, None] * ab - p, axis=1)))
