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
inside a grown rectangle (a robot close to a wall) may leave it: edges from that endpoint ignore
the rectangles that contain it.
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
    boxes = []
    for w in walls:
        w = w.as_tuple() if hasattr(w, "as_tuple") else tuple(w)
        boxes.append((w[0] - clearance, w[1] + clearance, w[2] - clearance, w[3] + clearance))
    m = len(boxes)
    B = np.array(boxes, dtype=float).reshape(m, 4)
    # an endpoint inside a grown box may leave (or enter) it along its own edges, nothing else may
    own = [
        (B[:, 0] < start[0]) & (start[0] < B[:, 1]) & (B[:, 2] < start[1]) & (start[1] < B[:, 3]),
        (B[:, 0] < goal[0]) & (goal[0] < B[:, 1]) & (B[:, 2] < goal[1]) & (goal[1] < B[:, 3]),
    ]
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
    for k in (0, 1):  # edges from or to an endpoint ignore the boxes that contain it
        hits[k, :, own[k]] = False
        hits[:, k, own[k]] = False
    free = (~hits.any(2)).tolist()
    length = np.linalg.norm(Q - P, axis=1).reshape(n, n).tolist()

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
    from nomj.compute import count  # the work meter (compute = "modelled")

    count("route_searches")
    count("route_checks", looked * m)
    if not math.isfinite(dist[1]):
        return np.stack([start, goal])
    path, k = [], 1
    while k != -1:
        path.append(nodes[k])
        k = prev[k]
    return np.array(path[::-1])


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
