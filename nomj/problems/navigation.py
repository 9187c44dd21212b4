"""Receding-horizon navigation: the local problem a navigation MPC poses at every replan.

The paper's delivery problem (:mod:`.delivery`) is a one-shot free-final-time plan to a target at
rest. Navigation MPCs (MPCC-style contouring control, T-MPC++, SICNav, MJPC) pose something else at
every replan: a **fixed receding horizon** whose cost rewards progress along a global route,
penalizes effort, roughness and deviation from the route, keeps barriers to the walls near the robot
and to the pedestrians predicted from their sensed velocities, and tracks a speed reference. Its
inputs — walls within a few metres, pedestrians with velocities, the route ahead, all in the robot's
frame — look alike in every building, which is what an amortizing operator needs.

Frame and units: the robot's frame (origin at the robot, +x along its heading), SI units (m, s,
rad). The state is the paper's unicycle ``(x, y, φ, v)``, the control ``(ω, a)`` (turn rate,
acceleration; :data:`nomj.problems.dynamics.UNICYCLE`), forward Euler on ``N`` steps of
``Δt = horizon / N``. The walls stay axis-aligned boxes in the map's axes translated to the robot
(the task's ``heading`` turns a robot-frame point into them).

The cost, ``J = Σ_k Δt L(t_k, x_k, u_k, Δu_k) + M(x_N)``, written once below against
:mod:`.ops` (torch for training, numpy for the fast path, casadi for the NLP):

* ``L = w_ω ω² + w_a a²`` (effort) ``+ w_dω (Δω/Δt)² + w_da (Δa/Δt)²`` (smoothness; ``Δu_0`` from
  the control applied before the replan) ``+ w_v (v − v_ref)²`` (speed reference)
  ``+ w_c e(p)²`` (contouring) ``+ w_wall Σ_j [ρ_w − d_j(p)]₊²`` ``+ w_ped Σ_j [ρ_j(t) − |p − c_j(t)|]₊²``
  ``+ w_contact Σ_j [r_j + m_c − d_j]₊²`` (the contact zone, walls and walkers alike)
  ``+ w_lim ([v − v_max]₊² + [−v]₊²)``;
* ``M = w_cT e(p_N)² + w_go (S − s(p_N)) + w_stop·goal·v_N² + Δt·(barriers at x_N)``: the terminal
  contouring error and the **cost-to-go along the route** (``S − s``: the route length of the window
  left beyond the plan's end, in metres). When the target lies in the window (the task's ``goal``, its
  arc length), the arc lengths stop growing there (the route goes on straight past it, worth no
  progress) and the plan's end speed is penalized: the plan stops at the target.

``e(p)²`` and ``s(p)`` are a smooth projection on the route: with ``z_i = −|p − r_i|²/(2h²)`` over the
route's points ``r_i`` (arc lengths ``S_i``), ``e² = −2h² log Σ_i exp z_i`` (a soft minimum of the
squared distances) and ``s = Σ_i softmax(z)_i S_i`` (the arc length there). Both are differentiable
everywhere, cost ``K`` exponentials per point, and need no progress state: MPCC's virtual arc-length
state and its control would be one more thing an operator must output. A pedestrian's predicted centre
is ``c + v τ tanh(t/τ)`` (constant velocity, saturating after ``τ``: a sensed velocity holds for
seconds), and its berth ``ρ_j(t) = r_j + r_robot + m_p + g t`` grows with the prediction's age. The
wall distance ``d_j`` is the exact point-box distance, smoothed as ``√(dx² + dy² + ε²)``.

Every weight, margin and bound is a documented field of :class:`NavConfig` with its reason. The
weights are in the cost's own currency, J per second of horizon: one metre of route progress is worth
``w_go``, a metre-per-second of speed deficit held for a second ``w_v``.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from nomj.config import documented

from .base import Problem, _cat, _check_fields, check_common
from .dynamics import UNICYCLE
from .ops import CasadiOps, NumpyOps, ops_for
from .tasks import DISC_FACTOR, Bump, NavTask

#: token types of the operator's input (one-hot): a route point, a wall, a pedestrian
TOKEN_TYPES = ("route", "wall", "pedestrian")
#: token features after the type: route ``(x, y, S/5)``; wall ``(nearest point, centre, half sides,
#: cos φ, sin φ)``; pedestrian ``(centre, velocity, radius, centre in 1.5 s)``, robot frame, SI
TOKEN_FEATURES = 8


@dataclass(frozen=True)
class NavConfig:
    n_steps: int = documented(
        30, "Euler steps N: Δt = 0.1 s, a tenth of the time a walker at 1.3 m/s needs to cross the robot's disc"
    )
    horizon: float = documented(
        3.0,
        "the receding horizon, s (the field's 2-4 s: at 1.3 m/s it sees 4 m ahead, past the 1.5 m sensing "
        "radius and a doorway's approach, and a walker's constant-velocity prediction is still worth something)",
    )
    route_points: int = documented(16, "route points of the window (the soft projection's r_i)")
    route_spacing: float = documented(
        0.35,
        "their arc-length spacing, m: 16 x 0.35 = 5.6 m covers the farthest a plan reaches (3 s at v_max), and "
        "0.35 m against the bandwidth contour_bandwidth keeps the soft projection's ripple under 1 cm",
    )
    contour_bandwidth: float = documented(
        0.25, "h of the soft projection, m: wider than half the spacing (no ripple), narrower than a corner's turn"
    )
    max_walls: int = documented(
        16, "walls of the window (nearest first; an office layout has 15-35 walls, 16 within 4 m cover it)"
    )
    max_peds: int = documented(12, "pedestrians of the window (nearest first; the crowds have 8-12)")
    wall_window: float = documented(
        4.0, "a wall enters the window when its distance to the robot is at most this, m (a plan reaches 4.5 m)"
    )
    robot_radius: float = documented(0.18, "the robot's footprint radius, m (scenes/robot.xml)")
    wall_margin: float = documented(
        0.1,
        "the berth kept from a wall's face beyond the robot's radius, m: the tracker's error (~3 cm) and the "
        "Euler grid's chords (5 cm at 1.5 m/s in a turn) with room to spare; a 1.3 m doorway leaves 0.37 m",
    )
    ped_margin: float = documented(
        0.25,
        "the berth a controller asks by default (the task's berth: kept from a pedestrian's disc beyond the "
        "robot's radius, m; a social berth: CrowdNav's discomfort distance is 0.2 m)",
    )
    ped_margin_growth: float = documented(
        0.1, "the pedestrian's berth grows by this per second of prediction, m/s (the prediction's age)"
    )
    prediction_horizon: float = documented(
        2.0, "τ of a pedestrian's prediction c + v τ tanh(t/τ), s: the sensed velocity is trusted for ~2 s"
    )
    v_max: float = documented(
        1.5, "speed limit, m/s: above it the penalty w_lim acts (the robot's wheels allow 3.2; 1.5 is a walker's)"
    )
    omega_max: float = documented(
        2.0, "turn rate bound, rad/s (the NLP's bound, the operator's tanh range): a 90° turn in 0.8 s"
    )
    accel_max: float = documented(
        3.0,
        "acceleration bound, m/s²: braking from 1.2 m/s in 0.4 s over 0.24 m, so that a walker at 1.3 m/s met "
        "head-on at the 1.5 m sensing radius is stopped for; the wheels allow 12",
    )
    w_omega: float = documented(0.2, "effort weight of ω², per (rad/s)² s: turning is cheap, but not free")
    w_accel: float = documented(0.3, "effort weight of a², per (m/s²)² s")
    w_domega: float = documented(
        0.01, "smoothness weight of (Δω/Δt)², per (rad/s²)² s: damps the bang-bang turns a grid lets through"
    )
    w_daccel: float = documented(0.01, "smoothness weight of (Δa/Δt)², per (m/s³)² s")
    w_speed: float = documented(
        4.0,
        "speed reference weight of (v - v_ref)², per (m/s)² s: against the progress reward the plan's cruise is "
        "v_ref + w_progress / (2 w_speed) = v_ref + 0.125 m/s (with 1 and 4, every plan raced at v_max: a walker "
        "crossing ahead was passed in front at 1.5 m/s)",
    )
    w_contour: float = documented(
        1.0, "contouring weight of e², per m² s: a 0.8 m sidestep around a pedestrian for 2 s costs 1.3"
    )
    w_contour_terminal: float = documented(3.0, "terminal contouring weight of e(p_N)², per m²")
    w_progress: float = documented(
        1.0,
        "cost-to-go weight, per metre of route left beyond the plan's end (the progress reward: it picks the "
        "direction, the speed reference the pace)",
    )
    w_stop: float = documented(2.0, "terminal speed weight v_N² when the window's route ends at the target")
    w_wall: float = documented(
        2000.0,
        "wall barrier weight of [ρ_w − d]², per m² s: touching a wall (0.1 m inside the berth) costs 20 a second, "
        "5 m of progress",
    )
    w_ped: float = documented(
        1000.0,
        "pedestrian barrier weight of [ρ − d]², per m² s: touching a walker (0.25 m inside the berth) costs 62 a "
        "second, more than the whole window's progress",
    )
    contact_margin: float = documented(
        0.05,
        "the contact zone: within this of touching (robot disc against a wall or a walker's disc), m, the "
        "steep barrier w_contact acts on top of the comfort berth's",
    )
    w_contact: float = documented(
        1e5,
        "contact barrier weight of [r + contact_margin − d]², per m² s: touching costs 250 a second, more than "
        "any berth (squeezed between a walker and a wall, the soft berths alone traded the walker's for the "
        "wall's and the robot drove into the wall)",
    )
    w_limit: float = documented(100.0, "speed-limit weight of [v − v_max]² and [−v]² (driving backwards), per (m/s)² s")
    norm_eps: float = documented(1e-3, "ε of the smoothed distances √(d² + ε²), m (differentiable at 0)")
    # ---- the sampler of local instances (training, the amortization check) -----------------------
    p_office: float = documented(0.55, "sampler: the instance's map is a generated office layout with this probability")
    p_room: float = documented(0.3, "... the delivery room (its three walls), else the empty room")
    layout_seeds: tuple = documented(
        (0, 4000), "sampler: office layouts of these episode seeds [lo, hi) (office-v1's train split)"
    )
    ped_low: int = documented(0, "sampler: pedestrians ~ U{ped_low..max_peds}")
    ped_speed_high: float = documented(1.5, "sampler: a pedestrian's speed ~ U[0, this], m/s")
    speed_high: float = documented(1.5, "sampler: the robot's speed v0 ~ U[0, this], m/s")
    v_ref_low: float = documented(0.6, "sampler: v_ref ~ U[v_ref_low, v_ref_high], m/s")
    v_ref_high: float = documented(1.4, "upper end of v_ref")

    def __post_init__(self):
        self.validate()

    def validate(self):
        """Raise ValueError naming the first bad field."""
        check_common(self)
        for name in ("route_points", "max_walls", "max_peds"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"{name}: must be a positive integer, got {v!r}")
        if not isinstance(self.ped_low, int) or not 0 <= self.ped_low <= self.max_peds:
            raise ValueError(f"ped_low: must be an integer in [0, max_peds = {self.max_peds}], got {self.ped_low!r}")
        _check_fields(
            self,
            positive=(
                "route_spacing",
                "contour_bandwidth",
                "wall_window",
                "robot_radius",
                "prediction_horizon",
                "v_max",
                "omega_max",
                "accel_max",
                "norm_eps",
            ),
            nonneg=(
                "wall_margin",
                "ped_margin",
                "ped_margin_growth",
                "w_omega",
                "w_accel",
                "w_domega",
                "w_daccel",
                "w_speed",
                "w_contour",
                "w_contour_terminal",
                "w_progress",
                "w_stop",
                "w_wall",
                "w_ped",
                "w_limit",
                "ped_speed_high",
                "speed_high",
                "v_ref_low",
            ),
            unit_interval=("p_office", "p_room"),
        )
        if self.p_office + self.p_room > 1:
            raise ValueError(f"p_room: p_office + p_room must be <= 1, got {self.p_office} + {self.p_room}")
        if not (len(self.layout_seeds) == 2 and 0 <= self.layout_seeds[0] < self.layout_seeds[1]):
            raise ValueError(f"layout_seeds: must be (lo, hi) with 0 <= lo < hi, got {self.layout_seeds!r}")

    @property
    def dt(self) -> float:
        return self.horizon / self.n_steps

    @property
    def window(self) -> float:
        """The route window's length, m."""
        return (self.route_points - 1) * self.route_spacing


# --------------------------------------------------------------------------------------------
# Frames: the map (paper units) <-> the robot's frame (SI)
# --------------------------------------------------------------------------------------------
def _rot(phi: float) -> np.ndarray:
    c, s = math.cos(phi), math.sin(phi)
    return np.array([[c, -s], [s, c]])


def to_robot_frame(points, pose, length: float) -> np.ndarray:
    """Map points ``(..., 2)`` (paper units) in the robot frame of ``pose = (x, y, φ)`` (SI)."""
    p = (np.asarray(points, dtype=float) - np.asarray(pose[:2], dtype=float)) * length
    return p @ _rot(float(pose[2]))  # R(φ)ᵀ p, row-wise


def plan_to_map(states_local, controls_local, pose, units) -> tuple[np.ndarray, np.ndarray]:
    """A robot-frame SI plan ``(N+1, 4)`` / ``(N, 2)`` as map states and controls in paper units."""
    s = np.asarray(states_local, dtype=float)
    xy = s[:, :2] @ _rot(float(pose[2])).T / units.length + np.asarray(pose[:2], dtype=float)
    states = np.column_stack([xy, s[:, 2] + float(pose[2]), s[:, 3] / units.speed])
    c = np.asarray(controls_local, dtype=float)
    controls = np.column_stack([c[:, 0] * units.time, c[:, 1] * units.time**2 / units.length])
    return states, controls


def plan_to_robot(states_map, controls_map, pose, units) -> tuple[np.ndarray, np.ndarray]:
    """The inverse of :func:`plan_to_map`."""
    s = np.asarray(states_map, dtype=float)
    xy = to_robot_frame(s[:, :2], pose, units.length)
    states = np.column_stack([xy, s[:, 2] - float(pose[2]), s[:, 3] * units.speed])
    c = np.asarray(controls_map, dtype=float)
    controls = np.column_stack([c[:, 0] / units.time, c[:, 1] * units.length / units.time**2])
    return states, controls


def route_window(route, position, config: NavConfig, length: float) -> tuple[np.ndarray, float]:
    """The route ahead of ``position`` resampled for the window: ``(route_points, 2)`` map points
    (paper units) at ``route_spacing`` from the foot of ``position`` on the polyline ``route``, and the
    arc length (m) from the foot to the route's end. Past the route's end the window goes on straight
    along its last segment: the soft projection needs points beyond a target too (repeating the last
    point instead weighed the projection toward it, and a plan's progress saturated short of it)."""
    route = np.asarray(route, dtype=float).reshape(-1, 2)
    p = np.asarray(position, dtype=float)[:2]
    if len(route) == 1:
        route = np.vstack([p, route]) if np.hypot(*(route[0] - p)) > 1e-12 else np.vstack([route, route + 1e-6])
    a, b = route[:-1], route[1:]
    seg = b - a
    l2 = np.maximum((seg**2).sum(1), 1e-18)
    t = np.clip(((p - a) * seg).sum(1) / l2, 0.0, 1.0)
    foot = a + t[:, None] * seg
    k = int(np.argmin(np.hypot(*(foot - p).T)))
    cum = np.concatenate([[0.0], np.cumsum(np.sqrt(l2))])
    s0 = cum[k] + t[k] * math.sqrt(l2[k])
    s = s0 + np.arange(config.route_points) * (config.route_spacing / length)
    pts = np.column_stack([np.interp(s, cum, route[:, 0]), np.interp(s, cum, route[:, 1])])
    beyond = s > cum[-1]
    if beyond.any():
        d = seg[-1] / math.sqrt(l2[-1])
        pts[beyond] = route[-1] + (s[beyond] - cum[-1])[:, None] * d
    return pts, float((cum[-1] - s0) * length)


def local_instance(
    config: NavConfig,
    state,
    route,
    walls,
    bumps=(),
    u_prev=(0.0, 0.0),
    v_ref: float = 1.0,
    length: float = 10.0,
    time: float = 20.0,
    berth: float | None = None,
) -> NavTask:
    """The navigation task of one replan, from what the robot knows, in the map's paper units.

    Args:
        config: the family's config (window sizes).
        state: the robot's ``(x, y, φ, v)``, paper units.
        route: the global route (``(K, 2)`` map points, paper units) it follows.
        walls: the known walls (:class:`~nomj.problems.tasks.Wall` or ``[xl, xr, yb, yt]``, paper units).
        bumps: the sensed pedestrians (paper units; velocities in paper units, 0 when unknown).
        u_prev: the control applied before the replan, SI (rad/s, m/s²).
        v_ref: the speed reference, m/s.
        length, time: the paper-to-SI scales (:class:`nomj.units.Units`).
        berth: the comfort distance kept from pedestrians, m (default the config's ``ped_margin``).
    """
    x, y, phi, v = (float(c) for c in state)
    pose = (x, y, phi)
    speed = length / time
    pts, left = route_window(route, (x, y), config, length)
    goal = left if left <= config.window else None
    local_route = to_robot_frame(pts, pose, length)
    boxes = np.array([w.as_tuple() if hasattr(w, "as_tuple") else tuple(w) for w in walls], dtype=float).reshape(-1, 4)
    boxes = (boxes - np.array([x, x, y, y])) * length  # translated to the robot, map axes, m
    dx = np.maximum(np.maximum(boxes[:, 0], -boxes[:, 1]), 0.0)
    dy = np.maximum(np.maximum(boxes[:, 2], -boxes[:, 3]), 0.0)
    dist = np.hypot(dx, dy)
    near = np.argsort(dist, kind="stable")[: config.max_walls]
    near = near[dist[near] <= config.wall_window]
    peds = []
    R = _rot(phi)
    for b in bumps:
        c = to_robot_frame(np.asarray(b.center, dtype=float)[None], pose, length)[0]
        vel = np.asarray(b.velocity if b.velocity is not None else (0.0, 0.0), dtype=float) * speed @ R
        peds.append((float(np.hypot(*c)), Bump(tuple(c), b.disc_radius * length / DISC_FACTOR, 1.0, tuple(vel))))
    peds = [b for _, b in sorted(peds, key=lambda q: q[0])[: config.max_peds]]
    return NavTask(
        x0=(0.0, 0.0, 0.0, v * speed),
        route=tuple(map(tuple, local_route)),
        heading=phi,
        boxes=tuple(map(tuple, boxes[near])),
        bumps=tuple(peds),
        u_prev=tuple(u_prev),
        v_ref=v_ref,
        goal=goal,
        berth=config.ped_margin if berth is None else berth,
    )


# --------------------------------------------------------------------------------------------
# The problem
# --------------------------------------------------------------------------------------------
class NavigationProblem(Problem):
    """The receding-horizon navigation problem (module docstring): fixed horizon, SI, robot frame."""

    dynamics = UNICYCLE
    task_type = NavTask
    free_time = False
    #: the route's pursuit (:func:`route_controls`), the operator's prior: its output is a
    #: correction of it (:class:`nomj.operators.NavOperator`); no NLP parameter
    operator_keys = ("guess",)

    @property
    def intrinsic_dim(self) -> int:
        c = self.config
        return 2 * c.route_points + 4 * c.max_walls + 5 * c.max_peds + 1

    @property
    def initial_dim(self) -> int:
        return 4  # v0, u_prev, v_ref

    def operator_recipe(self, architecture: str | None = None) -> tuple[str, dict]:
        if architecture is not None:
            raise ValueError(f"architecture: {self.family_id} has one operator architecture, got {architecture!r}")
        return "NavOperator", {"omega_max": self.config.omega_max, "accel_max": self.config.accel_max}

    # ---- batching ------------------------------------------------------------------------------
    def arrays(self, tasks, max_bumps=None, max_walls=None) -> dict[str, np.ndarray]:
        """The environment batch (fixed sizes: the window's; ``max_bumps``/``max_walls`` widen it).
        The last single task's batch is kept (copies handed out): a replan asks for it from the
        planner, the candidates' costs and the NLP's parameters (tasks are frozen)."""
        if len(tasks) == 1 and max_bumps is None and max_walls is None:
            last = _LAST_ARRAYS
            if last[0] is self and last[1] is tasks[0]:
                return {k: v.copy() for k, v in last[2].items()}
            out = self._arrays(tasks)
            _LAST_ARRAYS[:] = [self, tasks[0], out]
            return {k: v.copy() for k, v in out.items()}
        return self._arrays(tasks, max_bumps, max_walls)

    def _arrays(self, tasks, max_bumps=None, max_walls=None) -> dict[str, np.ndarray]:
        c = self.config
        tasks = [self.check_task(t) for t in tasks]
        B, K = len(tasks), c.route_points
        nw = max([c.max_walls, max_walls or 0] + [len(t.boxes) for t in tasks])
        npd = max([c.max_peds, max_bumps or 0] + [len(t.bumps) for t in tasks])
        out = {
            "x0": np.array([t.x0 for t in tasks], dtype=float),
            "u_prev": np.array([t.u_prev for t in tasks], dtype=float),
            "rot": np.array([[[math.cos(t.heading), math.sin(t.heading)]] for t in tasks], dtype=float),
            "route": np.zeros((B, K, 2)),
            "route_s": np.zeros((B, K)),
            "s_end": np.zeros((B, 1)),
            "box": np.zeros((B, nw, 4)),
            "box_w": np.zeros((B, nw)),
            "ped_c": np.zeros((B, npd, 2)),
            "ped_v": np.zeros((B, npd, 2)),
            "ped_r": np.ones((B, npd)),
            "ped_w": np.zeros((B, npd)),
            "v_ref": np.array([[t.v_ref] for t in tasks], dtype=float),
            "goal": np.array([[float(t.goal is not None)] for t in tasks], dtype=float),
            "berth": np.array([[[t.berth]] for t in tasks], dtype=float),
        }
        out["guess"] = np.stack([route_guesses(self, t)[0] for t in tasks])  # GUESS_OFFSETS[0] = 0: on the route
        for i, t in enumerate(tasks):
            r = np.asarray(t.route, dtype=float)
            if len(r) < K:
                r = np.concatenate([r, np.repeat(r[-1:], K - len(r), 0)])
            r = r[:K]
            out["route"][i] = r
            cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(r, axis=0).T))])
            out["route_s"][i] = cum if t.goal is None else np.minimum(cum, t.goal)
            out["s_end"][i, 0] = out["route_s"][i, -1]
            for j, b in enumerate(t.boxes):
                out["box"][i, j], out["box_w"][i, j] = b, 1.0
            for j, p in enumerate(t.bumps):
                out["ped_c"][i, j] = p.center
                out["ped_v"][i, j] = p.velocity if p.velocity is not None else (0.0, 0.0)
                out["ped_r"][i, j], out["ped_w"][i, j] = p.disc_radius, 1.0
        return out

    # ---- the cost (one definition: torch, numpy, casadi) ----------------------------------------
    def barrier(self, t, x, env, ops):
        """``w_wall Σ [ρ_w − d]₊² + w_ped Σ [ρ(t) − |p − c(t)|]₊²`` plus the contact zone's
        ``w_contact [r + contact_margin − d]₊²`` at the points ``x`` (ops layout)."""
        c = self.config
        px, py = ops.points(x)[:2]
        eps2 = c.norm_eps**2
        cs, sn = ops.item(env["rot"], 0), ops.item(env["rot"], 1)
        qx, qy = cs * px - sn * py, sn * px + cs * py  # the point in the map's axes (translated)
        xl, xr, yb, yt = (ops.item(env["box"], i) for i in range(4))
        dx = ops.relu(xl - qx) + ops.relu(qx - xr)
        dy = ops.relu(yb - qy) + ops.relu(qy - yt)
        d = ops.sqrt(dx**2 + dy**2 + eps2)
        rho_w, hard_w = c.robot_radius + c.wall_margin, c.robot_radius + c.contact_margin
        box_w = ops.item(env["box_w"])
        wall = ops.sum_items(box_w * (c.w_wall * ops.relu(rho_w - d) ** 2 + c.w_contact * ops.relu(hard_w - d) ** 2))
        tt = float(t) if isinstance(t, (int, float)) else ops.time_point(t)  # a grid, or the horizon's end
        tau = c.prediction_horizon
        shift = tau * (math.tanh(tt / tau) if isinstance(tt, float) else ops.tanh(tt / tau))
        cx = ops.item(env["ped_c"], 0) + ops.item(env["ped_v"], 0) * shift
        cy = ops.item(env["ped_c"], 1) + ops.item(env["ped_v"], 1) * shift
        dp = ops.sqrt((px - cx) ** 2 + (py - cy) ** 2 + eps2)
        r_ped = ops.item(env["ped_r"]) + c.robot_radius
        rho = r_ped + ops.item(env["berth"], 0) + c.ped_margin_growth * tt
        ped_w = ops.item(env["ped_w"])
        ped = ops.sum_items(
            ped_w * (c.w_ped * ops.relu(rho - dp) ** 2 + c.w_contact * ops.relu(r_ped + c.contact_margin - dp) ** 2)
        )
        return wall + ped

    def projection(self, x, env, ops):
        """``(e², s)``: the soft contouring error and arc length of the points ``x`` on the route."""
        h2 = 2.0 * self.config.contour_bandwidth**2
        px, py = ops.points(x)[:2]
        z = -((px - ops.item(env["route"], 0)) ** 2 + (py - ops.item(env["route"], 1)) ** 2) / h2
        lse = ops.logsumexp_items(z)
        s = ops.sum_items(ops.exp(z - ops.lift(lse)) * ops.item(env["route_s"]))
        return -h2 * lse, s

    def stage(self, t, x, u, du, env, ops):
        """The running cost ``L`` (module docstring) at the points ``x`` with controls ``u`` and their
        differences ``du`` (per second)."""
        c = self.config
        _, _, _, v = ops.split(x)
        om, ac = ops.split(u)
        dom, dac = ops.split(du)
        e2, _ = self.projection(x, env, ops)
        return (
            c.w_omega * om**2
            + c.w_accel * ac**2
            + c.w_domega * dom**2
            + c.w_daccel * dac**2
            + c.w_speed * (v - env["v_ref"]) ** 2
            + c.w_contour * e2
            + c.w_limit * (ops.relu(v - c.v_max) ** 2 + ops.relu(-v) ** 2)
            + self.barrier(t, x, env, ops)
        )

    def final(self, x, env, ops):
        """The terminal cost ``M`` at the points ``x`` (the plan's last state)."""
        c = self.config
        _, _, _, v = ops.split(x)
        e2, s = self.projection(x, env, ops)
        return (
            c.w_contour_terminal * e2
            + c.w_progress * (env["s_end"] - s)
            + c.w_stop * env["goal"] * v**2
            + c.dt * self.barrier(c.horizon, x, env, ops)
        )

    def integrand(self, t, x, u, env, ops):  # the base class's form; the cost needs Δu too
        raise NotImplementedError("navigation: the running cost needs the control's difference; use stage()")

    def cost(self, env: dict, u, horizon=None, return_states: bool = False):
        """J per task ``(B,)`` for controls ``u`` ``(B, N, 2)`` (torch: differentiable; numpy: the fast path)."""
        ops = ops_for(u)
        c = self.config
        n = u.shape[1]
        dt = c.horizon / n
        xs = self.dynamics.rollout(env["x0"], u, dt)
        before = _cat([env["u_prev"][:, None, :], u[:, :-1]], 1)
        du = (u - before) / dt
        t = self.time_grid(None, n, numpy=ops is NumpyOps)
        t = t.astype(u.dtype) if ops is NumpyOps else t.to(u.dtype)
        running = self.stage(t, xs[:, :-1], u, du, env, ops)
        J = dt * running.sum(-1) + self.final(xs[:, -1:], env, ops)[:, 0]
        return (J, xs) if return_states else J

    def casadi_objective(self, X, U, env: dict, horizon=None):
        """The same J for casadi states ``X`` ``(4, N+1)`` and controls ``U`` ``(2, N)``."""
        c = self.config
        n = U.shape[1]
        dt = c.horizon / n
        J = 0
        for k in range(n):
            before = env["u_prev"] if k == 0 else U[:, k - 1]
            J = J + dt * self.stage(k * dt, X[:, k], U[:, k], (U[:, k] - before) / dt, env, CasadiOps)
        return J + self.final(X[:, n], env, CasadiOps)

    def casadi_cost_function(self, arrays, n_steps=None):
        import casadi as ca

        n = n_steps or self.n_steps
        env = self.casadi_env(arrays)
        U = ca.SX.sym("U", self.nu, n)
        X = self.casadi_rollout(env["x0"], U, self.config.horizon / n)
        J = self.casadi_objective(X, U, env)
        keys = list(env)
        return ca.Function("J", [U, ca.SX.sym("T"), *[env[k] for k in keys]], [J, X], ["U", "T", *keys], ["J", "X"])

    # ---- the operator's view -------------------------------------------------------------------
    def features(self, env: dict):
        """Tokens ``(B, K + Nw + Np, 3 + 8)``: route points, walls, pedestrians (:data:`TOKEN_TYPES`,
        :data:`TOKEN_FEATURES`), robot frame, SI; the mask; global ``(v0, v_ref, u_prev, goal, berth)`` and
        the route's pursuit controls ``guess`` flattened (the operator's prior, corrected by its output).
        Written once for torch tensors and numpy arrays (the fast path)."""
        route, box, ped_c, ped_v = env["route"], env["box"], env["ped_c"], env["ped_v"]
        torch_in = hasattr(route, "new_zeros")
        cs, sn = env["rot"][:, :, 0:1], env["rot"][:, :, 1:2]  # (B, 1, 1)

        def to_robot(qx, qy):  # map axes -> robot frame: R(φ)ᵀ q
            return cs * qx + sn * qy, -sn * qx + cs * qy

        def onehot(kind, like):
            z = like[..., :1] * 0
            return _cat([z + (1.0 if i == kind else 0.0) for i in range(3)], -1)

        def clip0(lo, hi):  # the clamp of 0 to [lo, hi]
            return lo.clamp_min(0.0).minimum(hi) if torch_in else np.minimum(np.maximum(lo, 0.0), hi)

        zero = route[..., :1] * 0
        rt = _cat([onehot(0, route), route, env["route_s"][..., None] / 5.0, *([zero] * 5)], -1)
        xl, xr, yb, yt = (box[..., i : i + 1] for i in range(4))
        nearest = to_robot(clip0(xl, xr), clip0(yb, yt))
        centre = to_robot((xl + xr) / 2, (yb + yt) / 2)
        ones = xl * 0 + 1.0
        wt = _cat([onehot(1, box), *nearest, *centre, (xr - xl) / 2, (yt - yb) / 2, cs * ones, sn * ones], -1)
        wt = wt * env["box_w"][..., None]
        pt = _cat(
            [onehot(2, ped_c), ped_c, ped_v, env["ped_r"][..., None], ped_c + 1.5 * ped_v, ped_c[..., :1] * 0], -1
        )
        pt = pt * env["ped_w"][..., None]
        tokens = _cat([rt, wt, pt], 1)
        mask = _cat([route[..., 0] * 0 + 1.0, env["box_w"], env["ped_w"]], 1)
        guess = env["guess"].reshape(env["guess"].shape[0], -1)
        glob = _cat([env["x0"][:, 3:4], env["v_ref"], env["u_prev"], env["goal"], env["berth"][:, 0], guess], -1)
        return tokens, mask, glob

    # ---- the sampler of local instances -----------------------------------------------------------
    def sample(self, rng: np.random.Generator) -> NavTask:
        """A local instance as a navigation MPC meets them: a map (an office layout of the train
        split, the delivery room or the empty room), the robot on its floor with a speed and a
        heading near the route's, a route to a far point of the floor, pedestrians near the route
        ahead and around (walking head-on, across or anywhere), a speed reference."""
        from .delivery import DELIVERY_WALLS, ROOM_WALLS
        from .floorplan import ROBOT_RADIUS_PAPER
        from .paths import shortest_path

        c = self.config
        L, T = 10.0, 20.0
        u = rng.uniform()
        if u < c.p_office:
            walls = tuple(w.as_tuple() for w in _office_walls(int(rng.integers(*c.layout_seeds))))
        elif u < c.p_office + c.p_room:
            walls = tuple(ROOM_WALLS) + tuple(DELIVERY_WALLS)
        else:
            walls = tuple(ROOM_WALLS)
        bounds = np.array(walls, dtype=float).reshape(-1, 4)

        def clear(p, r):
            dx = np.maximum(np.maximum(bounds[:, 0] - p[..., :1], p[..., :1] - bounds[:, 1]), 0.0)
            dy = np.maximum(np.maximum(bounds[:, 2] - p[..., 1:], p[..., 1:] - bounds[:, 3]), 0.0)
            return np.hypot(dx, dy).min(-1) >= r

        for _attempt in range(200):
            pts = rng.uniform(0.03, 0.97, (64, 2))
            ok = pts[clear(pts, ROBOT_RADIUS_PAPER + 0.005)]
            if len(ok) >= 2 and np.hypot(*(ok[1] - ok[0])) > 0.1:
                start, goal = ok[0], ok[1]
                break
        route = shortest_path(start, goal, walls, 0.035, bounds=(-0.5, 1.5))
        d = route[min(1, len(route) - 1)] - start
        along = math.atan2(d[1], d[0])
        phi = along + rng.normal(0.0, 0.5) if rng.uniform() < 0.8 else rng.uniform(-math.pi, math.pi)
        v0 = rng.uniform(0.0, c.speed_high) / (L / T)
        pts, _ = route_window(route, start, c, L)
        n = int(rng.integers(c.ped_low, c.max_peds + 1))
        peds = []
        for _ in range(n):
            for _attempt in range(50):
                if rng.uniform() < 0.6:  # near the route ahead
                    k = int(rng.integers(1, len(pts)))
                    p = pts[k] + rng.normal(0.0, 0.06, 2)
                else:
                    p = start + rng.uniform(-0.5, 0.5, 2)
                if clear(p[None], 0.035)[0] and np.hypot(*(p - start)) > 0.03 + ROBOT_RADIUS_PAPER + 0.005:
                    break
            else:
                continue
            k = min(int(np.argmin(np.hypot(*(pts - p).T))) + 1, len(pts) - 1)
            tang = pts[k] - pts[k - 1]
            head = math.atan2(tang[1], tang[0]) if np.hypot(*tang) > 1e-9 else along
            mode = rng.uniform()
            ang = head + math.pi + rng.normal(0, 0.3) if mode < 0.4 else head + rng.choice([-1, 1]) * math.pi / 2 + rng.normal(0, 0.3) if mode < 0.7 else rng.uniform(-math.pi, math.pi)  # fmt: skip
            speed = rng.uniform(0.0, c.ped_speed_high) / (L / T)
            vel = np.array([speed * math.cos(ang), speed * math.sin(ang)])
            # not one that walks into the robot before it could move (within the contact zone of a robot
            # at rest within 1 s): no plan avoids it, and its cost would swamp the batch's mean
            t = np.linspace(0.0, 0.05, 11)  # 1 s, paper time
            reach = np.hypot(*(p[None] + t[:, None] * vel - start[None]).T).min()
            if reach < 0.03 + ROBOT_RADIUS_PAPER + c.contact_margin / L + 0.005:
                continue
            peds.append(Bump(tuple(p), 0.02, 1.0, tuple(vel)))
        u_prev = (rng.normal(0.0, 0.3), rng.normal(0.0, 0.5))
        v_ref = rng.uniform(c.v_ref_low, c.v_ref_high)
        left = route_window(route, start, c, L)[1]
        if left <= c.window:  # as a controller slows toward its target (nomj.controllers.nav.NavMPC)
            v_ref = min(v_ref, max(0.4, left))
        berth = c.ped_margin if rng.uniform() < 0.5 else rng.uniform(0.0, c.ped_margin)
        state = (start[0], start[1], phi, v0)
        return local_instance(c, state, route, walls, peds, u_prev, v_ref, L, T, berth=berth)

    # ---- plans -----------------------------------------------------------------------------------
    def rollout_plan(self, task: NavTask, controls) -> np.ndarray:
        """The Euler states ``(N+1, 4)`` of ``controls`` from the task's ``x0``."""
        return self.dynamics.rollout_numpy(task.x0, np.asarray(controls, dtype=float), self.config.dt)

    def costs(self, task: NavTask, controls_list) -> np.ndarray:
        """J of each of ``controls_list`` (each ``(N, 2)``) on ``task``, float64 numpy."""
        env = self.arrays([task])
        u = np.asarray(controls_list, dtype=float).reshape(-1, self.n_steps, 2)
        env = {k: np.repeat(v, len(u), 0) for k, v in env.items()}
        return self.cost(env, u)


@functools.lru_cache(maxsize=4096)
def _office_walls(seed: int):
    """The walls of the office layout of episode seed ``seed`` (office-v1's layouts, as
    ``delivery-office-v1`` draws them: the room's boundary walls and the generated ones)."""
    from .delivery import ROOM_WALLS, _pool_layout
    from .tasks import Wall

    return tuple(Wall(*w) for w in ROOM_WALLS) + tuple(_pool_layout(seed).walls)


#: the lateral offsets (m) of the route guesses (:func:`route_guesses`): a pedestrian standing on a straight
#: route is a saddle of J for a guess along it (the gradient across the route vanishes by symmetry),
#: and IPOPT drove through it; one guess on each side breaks the tie
GUESS_OFFSETS = (0.0, -0.7, 0.7)


#: the route pursuit's speed loop, 1/s (:func:`_pursuit_loop`)
SPEED_GAIN = 3.0


def route_controls(problem, task, lookahead: float = 1.0, gain: float = 2.0, offset: float = 0.0) -> np.ndarray:
    """Controls ``(N, 2)`` that pursue the task's route at ``v_ref`` (pure pursuit, ``lookahead`` m;
    within the control bounds), the route shifted ``offset`` m to its left (eased in over the first
    metre): the NLP's cold starts and candidates of every navigation MPC."""
    return _route_pursuits(problem, task, (offset,), lookahead, gain)[0]


def _route_pursuits(problem, task, offsets, lookahead: float = 1.0, gain: float = 2.0) -> np.ndarray:
    """:func:`route_controls` of each offset, ``(len(offsets), N, 2)``: the routes shifted in numpy, the
    pursuit's 30-step loop compiled (:func:`_pursuit_kernel`; the numpy loop it replaced cost 1.5 ms a
    replan, the whole of the rest of a navigation replan)."""
    route_pursuit = _pursuit_kernel()

    c = problem.config
    base = np.asarray(task.route, dtype=float)
    tangent = np.gradient(base, axis=0) if len(base) > 1 else np.array([[1.0, 0.0]])
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], 1) / np.maximum(np.hypot(*tangent.T), 1e-9)[:, None]
    ease = np.minimum(np.hypot(base[:, 0] - base[0, 0], base[:, 1] - base[0, 1]), 1.0)
    off = np.asarray(offsets, dtype=float)
    routes = np.ascontiguousarray(base[None] + off[:, None, None] * (ease[:, None] * normal)[None])  # (M, K, 2)
    goal = -1.0 if task.goal is None else float(task.goal)
    return route_pursuit(
        routes,
        np.asarray(task.x0, dtype=float),
        float(task.v_ref),
        goal,
        float(lookahead),
        float(gain),
        SPEED_GAIN,
        float(c.omega_max),
        float(c.accel_max),
        float(c.dt),
        int(c.n_steps),
    )


_LAST_GUESSES: list = [None, None, None]  # (problem, task, guesses) of the last call
_LAST_ARRAYS: list = [None, None, None]  # (problem, task, arrays) of the last single-task batch


def route_guesses(problem, task) -> list[np.ndarray]:
    """:func:`route_controls` at each of :data:`GUESS_OFFSETS` (the last task's kept: a replan asks for
    them three times, as candidates, as the NLP's starts and as the operator's prior)."""
    if _LAST_GUESSES[0] is problem and _LAST_GUESSES[1] is task:
        return [g.copy() for g in _LAST_GUESSES[2]]
    out = list(_route_pursuits(problem, task, GUESS_OFFSETS))
    _LAST_GUESSES[:] = [problem, task, out]
    return [g.copy() for g in out]


@functools.cache
def _pursuit_kernel():
    """The compiled pursuit (numba, imported at the first guess: the problems import without it)."""
    import numba

    return numba.njit(cache=True)(_pursuit_loop)


def _pursuit_loop(
    routes, x0, v_ref, goal, lookahead, gain, speed_gain, omega_max, accel_max, dt, n
):  # pragma: no cover
    """Pure pursuit of each of ``routes`` ``(M, K, 2)`` from ``x0`` for ``n`` Euler steps: the controls
    ``(M, n, 2)`` of :func:`route_controls` (``goal`` < 0: no target in the window), step for step as the
    numpy loop of tests/test_navigation.py (its reference); compiled by :func:`_pursuit_kernel`.

    Each step: the robot's foot on the polyline (its arc length ``s₀``, continuous), the carrot
    ``lookahead`` beyond it, the turn rate ``gain`` × the heading error, the speed goal ``v_ref cos⁺(e)``
    (at most the braking speed ``√(a_max (goal − s₀))`` toward a target), reached at ``speed_gain`` 1/s.
    The pursuit this replaced took the nearest route point (0.35 m apart) for ``s₀`` and closed the
    speed error in one step: its speed goal jumped point to point and its accelerations jumped with it,
    braking at the bound in a plan's last steps — on 500 views from episodes its J was 2.5 × the NLP's
    (median; 5.6 × with the target in the window), this one's 2.0 × (2.9 ×)."""
    M, K = routes.shape[0], routes.shape[1]
    u = np.zeros((M, n, 2))
    for m in range(M):
        cum = np.zeros(K)
        for i in range(1, K):
            cum[i] = cum[i - 1] + np.hypot(routes[m, i, 0] - routes[m, i - 1, 0], routes[m, i, 1] - routes[m, i - 1, 1])
        x, y, phi, v = x0[0], x0[1], x0[2], x0[3]
        for k in range(n):
            best, s0 = np.inf, 0.0
            for i in range(K - 1):  # the foot on each segment, the nearest kept
                ax, ay = routes[m, i, 0], routes[m, i, 1]
                dx, dy = routes[m, i + 1, 0] - ax, routes[m, i + 1, 1] - ay
                l2 = dx * dx + dy * dy
                t = ((x - ax) * dx + (y - ay) * dy) / l2 if l2 > 1e-18 else 0.0
                t = min(max(t, 0.0), 1.0)
                d = np.hypot(ax + t * dx - x, ay + t * dy - y)
                if d < best:
                    best, s0 = d, cum[i] + t * (cum[i + 1] - cum[i])
            s = min(s0 + lookahead, cum[K - 1])
            i = 0
            for q in range(K):
                if cum[q] <= s:
                    i = q
            i = min(max(i, 0), K - 2)
            span = cum[i + 1] - cum[i]
            w = (s - cum[i]) / span if span > 1e-12 else 0.0
            w = min(max(w, 0.0), 1.0)
            tx = routes[m, i, 0] + w * (routes[m, i + 1, 0] - routes[m, i, 0])
            ty = routes[m, i, 1] + w * (routes[m, i + 1, 1] - routes[m, i, 1])
            err = (np.arctan2(ty - y, tx - x) - phi + np.pi) % (2 * np.pi) - np.pi
            v_goal = v_ref * max(np.cos(err), 0.0)
            if goal >= 0.0:  # stop at the target: brake at half the bound over the route left
                v_goal = min(v_goal, np.sqrt(2.0 * accel_max * 0.5 * max(0.0, goal - s0)))
            om = min(max(gain * err, -omega_max), omega_max)
            ac = min(max(speed_gain * (v_goal - v), -accel_max), accel_max)
            u[m, k, 0], u[m, k, 1] = om, ac
            x, y, phi, v = x + dt * v * np.cos(phi), y + dt * v * np.sin(phi), phi + dt * om, v + dt * ac
    return u
