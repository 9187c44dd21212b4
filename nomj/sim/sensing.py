"""Distance-limited obstacle sensing: which pedestrians can the robot see?

Walls are the known map; pedestrians are unknown until sensed. Two sensors share one interface,
``sensor(scene, data, state_si) -> (visible bumps, detections)``, with bumps in paper units (what a
planner consumes) and a JSON-able ``detections`` record:

* :class:`RadiusSensor` — the paper's rule: pedestrian j is visible when
  ``‖c_j − x‖∞ ≤ R`` (paper §MPC, set ``S_k``), read from the MuJoCo bodies;
* :class:`LidarSensor` — a ring of MuJoCo rangefinders (:class:`~nomj.sim.scene.SceneOptions`
  ``lidar_rays``, ``lidar_range``) with optional Gaussian range noise and dropped returns; floor
  returns and hits on known walls are discarded, the rest are clustered, and each cluster becomes
  a pedestrian estimate — exactly what the planner receives.

Both record a per-pedestrian state for the renderer: ``active`` (visible now), ``inactive``
(seen before, not visible now), ``unseen``.
"""

from __future__ import annotations

import mujoco
import numpy as np

from nomj.problems.delivery import SENSING_RADIUS
from nomj.problems.tasks import DISC_FACTOR, Bump

from .scene import Scene


class _Memory:
    def __init__(self):
        self.seen: set[int] = set()
        self._last: tuple | None = None

    def states(self, n: int, visible_ids) -> dict[int, str]:
        """Each pedestrian's state for the record. While nothing changes (the same pedestrians in
        view, none newly seen) this is the previous step's dict again: records share it, and nothing
        mutates a record's detections."""
        key = (n, tuple(visible_ids))
        if self._last is not None and self._last[0] == key:
            return self._last[1]
        vis = set(visible_ids)
        self.seen |= vis
        out = {j: ("active" if j in vis else "inactive" if j in self.seen else "unseen") for j in range(n)}
        self._last = (key, out)
        return out


class RadiusSensor:
    """Paper sensing: a pedestrian is visible when ``‖c − x‖∞ ≤ R`` (R in paper units)."""

    kind = "radius"

    def __init__(self, radius: float = SENSING_RADIUS):
        if not radius > 0:
            raise ValueError(f"sensing radius: must be > 0, got {radius!r}")
        self.radius = radius
        self.memory = _Memory()
        self._rows = None

    def reset(self):
        self.memory = _Memory()
        self._rows = None

    def __call__(self, scene: Scene, data: mujoco.MjData, state_si):
        L = scene.units.length
        bumps = scene.task.bumps  # the task's own bumps: σ and h of each pedestrian
        x, y = float(state_si[0]) / L, float(state_si[1]) / L
        visible, ids = [], []
        if not scene.pedestrian_mocap:
            return visible, {"visible": ids, "states": self.memory.states(len(bumps), ids)}
        # one read of every pedestrian's position (mjData's arrays cost a view per access)
        if self._rows is None or self._rows[0] is not data:
            self._rows = (data, data.mocap_pos, list(scene.pedestrian_mocap))
        _, mocap_pos, rows = self._rows
        mocap = mocap_pos.tolist()  # plain floats: cheaper than numpy's fancy indexing for a few rows
        for j, r in enumerate(rows):
            cx, cy = mocap[r][0] / L, mocap[r][1] / L
            if max(abs(cx - x), abs(cy - y)) <= self.radius:  # ‖c − x‖∞ ≤ R
                ids.append(j)
                visible.append(Bump((cx, cy), bumps[j].sigma, bumps[j].height))
        return visible, {"visible": ids, "states": self.memory.states(len(bumps), ids)}


def fit_circle(points: np.ndarray, viewpoint: np.ndarray, radius: float, iterations: int = 10) -> np.ndarray:
    """Centre of a circle of known ``radius`` through ``points`` seen from ``viewpoint`` (least squares).

    Starts from the nearest hit pushed one radius away from the viewpoint (the nearest hit lies on
    the line of sight to the centre) and refines ``Σ (|p_i − c| − r)²`` by Gauss–Newton.
    """
    nearest = points[np.argmin(np.linalg.norm(points - viewpoint, axis=1))]
    away = nearest - viewpoint
    c = nearest + radius * away / max(np.linalg.norm(away), 1e-9)
    if len(points) < 3:
        return c
    for _ in range(iterations):
        diff = c - points
        dist = np.maximum(np.linalg.norm(diff, axis=1), 1e-9)
        residual = dist - radius
        jac = diff / dist[:, None]
        step, *_ = np.linalg.lstsq(jac, -residual, rcond=None)
        c = c + step
        if np.linalg.norm(step) < 1e-6:
            break
    return c


class LidarSensor:
    """Rangefinder ring -> ground-filtered, clustered hits -> pedestrian estimates.

    What a real planar lidar pipeline does with a scan, no more: it knows the map (the walls) and
    its own pose, not which object a return came from. Returns that lie on the floor (a tilted
    ring sees it; hit height below ``ground_height``) or on a known wall are discarded; the rest are
    clustered along the ring, and every cluster is handed to the planner as a pedestrian of the
    assumed size. The record keeps the same estimates the planner gets; attributing each to the
    nearest true pedestrian (``visible``) or to none (``phantoms``) is for the record and the
    renderer only and never reaches the controller. ``returns`` counts the rays that returned off
    the floor, ``hits`` those left after the walls were discarded.

    Args:
        noise: std of Gaussian range noise, meters.
        dropout: probability that a ray returns nothing (a missed return), independently per ray.
        cluster_gap: hits closer than this (m) along the ring belong to one object; default
            ``0.25 + 3 · noise`` (a fixed gap splits one noisy pedestrian into estimates whose number
            changes every step, each change a replan; docs/results.md, The lidar's defaults).
        wall_tolerance: hits within this distance (m) of a known wall are the wall; default
            ``max(0.05, 3 · noise)``: a return off a wall lands within three standard deviations of
            its face (a fixed tolerance turns noisy wall returns into phantom pedestrians; docs/results.md,
            The lidar's defaults).
        ground_height: hits lower than this (m, world z) are the floor.
        assumed_sigma: σ (paper units) given to each estimate; the sensor cannot measure the
            pedestrian's true extent from one side, so it assumes the delivery family's σ.
        seed: noise seed.
    """

    kind = "lidar"

    def __init__(
        self,
        noise: float = 0.0,
        dropout: float = 0.0,
        cluster_gap: float | None = None,
        wall_tolerance: float | None = None,
        ground_height: float = 0.05,
        assumed_sigma: float = 0.02,
        pedestrian_radius_factor: float = DISC_FACTOR,
        seed: int = 0,
    ):
        if not (np.isfinite(noise) and noise >= 0):
            raise ValueError(f"lidar_noise: must be a finite number >= 0 (m), got {noise!r}")
        if not 0 <= dropout < 1:
            raise ValueError(f"lidar_dropout: must lie in [0, 1), got {dropout!r}")
        if cluster_gap is None:
            cluster_gap = 0.25 + 3.0 * noise
        if wall_tolerance is None:
            wall_tolerance = max(0.05, 3.0 * noise)
        self.noise, self.dropout, self.cluster_gap, self.wall_tolerance = noise, dropout, cluster_gap, wall_tolerance
        self.ground_height = ground_height
        self.assumed_sigma, self.k = assumed_sigma, pedestrian_radius_factor
        self.rng = np.random.default_rng(seed)
        self.memory = _Memory()

    def reset(self):
        self.memory = _Memory()

    def hits(self, scene: Scene, data: mujoco.MjData) -> np.ndarray:
        """World-frame (x, y) of every ray return that is not the floor, meters, in ring order."""
        if not scene.lidar_sensors:
            raise ValueError("lidar: the scene has no rangefinders; build it with SceneOptions(lidar_rays=...)")
        m = scene.model
        pts = []
        for sid in scene.lidar_sensors:
            r = float(data.sensordata[m.sensor_adr[sid]])
            if r < 0 or r >= m.sensor_cutoff[sid] - 1e-9:  # no hit (-1), or a far hit clamped to the cutoff
                continue
            if self.dropout and self.rng.uniform() < self.dropout:
                continue
            if self.noise:
                r += self.rng.normal(0.0, self.noise)
            site = m.sensor_objid[sid]
            origin = data.site_xpos[site]
            direction = data.site_xmat[site].reshape(3, 3)[:, 2]
            point = origin + r * direction
            if point[2] < self.ground_height:  # a floor return: the ring is tilted
                continue
            pts.append(point[:2])
        return np.array(pts).reshape(-1, 2)

    def __call__(self, scene: Scene, data: mujoco.MjData, state_si):
        pts = self.hits(scene, data)
        returns = len(pts)
        if len(scene.wall_boxes) and len(pts):
            b = scene.wall_boxes
            dx = np.maximum(np.maximum(b[None, :, 0] - pts[:, None, 0], 0), pts[:, None, 0] - b[None, :, 1])
            dy = np.maximum(np.maximum(b[None, :, 2] - pts[:, None, 1], 0), pts[:, None, 1] - b[None, :, 3])
            pts = pts[np.hypot(dx, dy).min(1) > self.wall_tolerance]
        clusters: list[list[np.ndarray]] = []
        for p in pts:  # ring order: consecutive hits on one object are adjacent (wrap-around merged below)
            if clusters and np.linalg.norm(p - clusters[-1][-1]) < self.cluster_gap:
                clusters[-1].append(p)
            else:
                clusters.append([p])
        if len(clusters) > 1 and np.linalg.norm(clusters[0][0] - clusters[-1][-1]) < self.cluster_gap:
            clusters[0] = clusters.pop() + clusters[0]
        L = scene.units.length
        robot = np.asarray(state_si[:2])
        radius_m = self.k * self.assumed_sigma * L
        estimates = [fit_circle(np.array(c), robot, radius_m) for c in clusters]
        visible = [Bump((float(e[0] / L), float(e[1] / L)), self.assumed_sigma, 1.0) for e in estimates]
        # attribute estimates to true pedestrians for the record and the renderer only
        ids, phantoms = [], 0
        for e in estimates:
            if scene.pedestrian_mocap:
                d = [np.linalg.norm(data.mocap_pos[mc, :2] - e) for mc in scene.pedestrian_mocap]
                j = int(np.argmin(d))
                if d[j] < 1.0:
                    ids.append(j)
                    continue
            phantoms += 1
        n = len(scene.pedestrian_mocap)
        return visible, {
            "visible": sorted(set(ids)),
            "estimates": [e.tolist() for e in estimates],
            "phantoms": phantoms,
            "states": self.memory.states(n, ids),
            "returns": returns,
            "hits": int(len(pts)),
        }
