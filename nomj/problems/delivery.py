"""Free-terminal-time unicycle delivery in a walled room (paper §MPC, eq. free_time_loss, Appendix D)."""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from nomj.config import documented

from .barriers import BUMP_NORMALIZATIONS
from .base import (
    Problem,
    _cat,
    _check_fields,
    _empty,
    _env_barrier,
    _expand,
    _pad_bumps,
    _pad_walls,
    _sq_norm,
    check_common,
)
from .dynamics import UNICYCLE
from .tasks import DISC_FACTOR, Bump, DeliveryTask, Wall

# --------------------------------------------------------------------------------------------
# Free-terminal-time delivery (paper §MPC, eq. free_time_loss, Appendix D)
# --------------------------------------------------------------------------------------------
#: The paper's sensing range R (§MPC): a pedestrian is visible when ``‖c − x‖∞ ≤ R``, paper units (1.5 m).
SENSING_RADIUS = 0.15
#: The shortest terminal time a free-time plan may have, paper units (1 s): the NLP's lower bound
#: on T, the operators' floor on their predicted T, and where a shifted plan's remaining time stops.
T_MIN = 0.05
#: Appendix D's three fixed walls, read as [x_left, x_right, y_bottom, y_top].
DELIVERY_WALLS = ((0.1, 0.25, 0.4, 0.43), (0.5, 0.7, 0.67, 0.7), (0.6, 0.63, 0.2, 0.3))
#: Thickness of the room's boundary walls inside the unit square, paper units (0.2 m).
ROOM_WALL_THICKNESS = 0.02
#: How far the boundary walls reach outside the unit square (4 m): the room is cut out of a solid.
ROOM_WALL_OUTSIDE = 0.4
#: The room: four boundary walls whose inner faces lie ``ROOM_WALL_THICKNESS`` inside the
#: unit square, so that the paper's domain is a room a robot cannot leave (free interior
#: ``[0.02, 0.98]²``). They reach ``ROOM_WALL_OUTSIDE`` beyond it: the sigmoid barrier is flat and
#: vanishes behind a wall, and behind thin walls IPOPT found plans that left the room through them
#: (docs/results.md, The room's boundary walls).
_lo, _hi = -ROOM_WALL_OUTSIDE, 1.0 + ROOM_WALL_OUTSIDE
ROOM_WALLS = (
    (_lo, _hi, _lo, ROOM_WALL_THICKNESS),
    (_lo, _hi, 1.0 - ROOM_WALL_THICKNESS, _hi),
    (_lo, ROOM_WALL_THICKNESS, _lo, _hi),
    (1.0 - ROOM_WALL_THICKNESS, _hi, _lo, _hi),
)


@dataclass(frozen=True)
class DeliveryConfig:
    n_steps: int = documented(80, "Euler steps N_t (paper App. D: 80)")
    w1: float = documented(1.0, "weight of ∫|u|^2 (paper: 1)")
    w2: float = documented(400.0, "weight of ∫B (paper: 400)")
    w3: float = documented(200.0, "weight of ||x(T) - x_T|| (paper: 200)")
    w4: float = documented(2.0, "weight of T (paper: 2)")
    walls: tuple = documented(
        DELIVERY_WALLS, "known walls [x_left, x_right, y_bottom, y_top] (paper App. D: three walls)"
    )
    max_bumps: int = documented(2, "number of pedestrians ~ U{0..max_bumps} (paper: up to 2)")
    sigma: float = documented(0.02, "pedestrian bump std (paper: 0.02)")
    center_low: float = documented(0.25, "pedestrian centres ~ U([center_low, center_high]^2) (paper: [0.25, 0.8])")
    center_high: float = documented(0.8, "upper end of the centre box")
    wall_clearance: float = documented(
        3.0,
        "a pedestrian overlaps a wall (and is resampled) when its centre is within wall_clearance*sigma of it (the paper does not define overlap; nomj: 3 sigma)",
    )
    sharpness: float = documented(100.0, "sigmoid sharpness lambda of the walls (not stated; nomj: 100)")
    bump_normalization: str = documented(
        "density", "'density' (paper eq. gauss, peak 1/(2 pi sigma^2) ≈ 398) or 'peak' (peak 1)"
    )
    start_low: tuple[float, float] = documented(
        (0.0, 0.0), "start (x, y) ~ U(start_low, start_high) (not stated; nomj: [0, 0.1]^2), v0 = 0"
    )
    start_high: tuple[float, float] = documented((0.1, 0.1), "upper corner of the start box")
    goal_low: tuple[float, float] = documented(
        (0.9, 0.9), "target (x, y) ~ U(goal_low, goal_high) (not stated; nomj: [0.9, 1]^2), v_T = 0"
    )
    goal_high: tuple[float, float] = documented((1.0, 1.0), "upper corner of the target box")
    bump_height: float = documented(1.0, "pedestrian bump height h (paper: 1)")
    near_start: float = documented(
        0.0,
        "probability that a pedestrian is placed near the start, "
        "||c - x0||_inf <= near_start_radius (outside its 1.5 sigma disc) instead of "
        "U([center_low, center_high]^2): the situation MPC replans in, where a "
        "pedestrian is visible only when it is near (0 = the paper's placement)",
    )
    near_start_radius: float = documented(
        SENSING_RADIUS, "half-width of the box around the start for near-start pedestrians (the sensing range R)"
    )
    near_start_placement: str = documented(
        "box",
        "near-start pedestrians: 'box' (uniform in the box around the "
        "start) or 'ahead' (on the straight line to the target, U[1.5 sigma, "
        "near_start_radius] from the start, offset sideways by U[-path_offset, "
        "path_offset]; the full reference path costs ~1 ms a task, too slow for "
        "training batches)",
    )
    start_region: str = documented(
        "box",
        "'box': start (x, y) ~ U(start_low, start_high); 'free': uniform over the unit square away "
        "from walls and pedestrians (start_clearance), headings U[-pi, pi] — the states an MPC "
        "controller replans from; 'mixed': each task draws 'box' or 'free' with probability 1/2",
    )
    start_speed_high: float = documented(0.0, "start speed v0 ~ U[0, start_speed_high] (default 0: at rest)")
    start_clearance: float = documented(0.03, "'free' starts keep this distance from walls and pedestrian centres")
    heading_low: float = documented(0.0, "start and target headings ~ U[heading_low, heading_high] (nomj: [0, pi/2])")
    heading_high: float = documented(math.pi / 2, "upper end of the headings")
    norm_eps: float = documented(
        1e-3,
        "||e|| is evaluated as sqrt(|e|^2 + eps^2): differentiable at e = 0, and IPOPT converges "
        "(with eps = 1e-6 it stalls at its iteration limit on most tasks); changes J by at most w3*eps = 0.2",
    )
    min_bumps: int = documented(0, "number of pedestrians ~ U{min_bumps..max_bumps} (paper: 0)")
    pedestrian_placement: str = documented(
        "box",
        "'box': centres ~ U([center_low, center_high]^2) (the paper); 'path': on the way — at an arc-length "
        "fraction U[path_fraction_low, path_fraction_high] of the shortest path from start to target among "
        "the walls grown by path_clearance (nomj.problems.paths), offset sideways by U[-path_offset, path_offset]",
    )
    path_clearance: float = documented(
        0.06,
        "'path' placement: the reference path keeps this distance from every wall "
        "(the robot radius plus a planner's berth, 0.6 m)",
    )
    path_offset: float = documented(
        0.03,
        "'path' placement: largest sideways offset of a pedestrian from the reference "
        "path (0.3 m: the pedestrian's disc still covers the path)",
    )
    path_fraction_low: float = documented(0.2, "'path' placement: pedestrians stand beyond this fraction of the path")
    path_fraction_high: float = documented(0.85, "'path' placement: ... and before this one")
    hidden_radius: float = documented(
        0.0,
        "pedestrians keep ||c - x0||_inf > hidden_radius (with the sensing range "
        "R = 0.15 below it, no pedestrian is visible from the start; 0 = no constraint)",
    )
    target_clearance: float = documented(0.0, "pedestrians keep this distance from the target position (0 = none)")
    horizon_max: float = documented(
        20.0,
        "upper bound of T in the NLP baselines. The Euler grid (N steps) sees the "
        "walls only at its nodes: with T large, one step of length v T/N jumps a wall at no "
        "barrier cost, and IPOPT found such plans (T = 13, through a wall; delivery-robot-v3)",
    )
    layout: str = documented(
        "fixed",
        "'fixed': the walls of this config; 'floorplan': a generated floor plan inside them "
        "(nomj.problems.floorplan: rooms, corridor, doorways, furniture, start and target), new every task",
    )
    layout_margin: float = documented(
        0.0,
        "'floorplan': the generated walls grown by this, paper units (a planner family's view: "
        "ROBOT_PLANNING_MARGIN, as nomj.sim.scene.robot_view grows an episode's walls)",
    )
    layout_target: str = documented(
        "layout",
        "'floorplan': 'layout' = the layout's own target; 'local' = a point in straight sight of the start, "
        "local_low..local_high away and clear of the walls, at rest, heading the way there +- pi/4: the subgoals "
        "a route on the known map hands the planner (nomj.eval.episode.spec.RouteGuide)",
    )
    local_low: float = documented(0.1, "'local' targets: nearest, paper units (1 m)")
    local_high: float = documented(0.4, "'local' targets: farthest, paper units (4 m)")
    layout_seeds: tuple = documented(
        (),
        "'floorplan': (lo, hi) — each task's layout is the one of the task family's episode seed k ~ U{lo..hi-1} "
        "(training on a fixed set of layouts, e.g. office-v1's train split 0-3999; the start, the "
        "pedestrians and their velocities are drawn anew); () = a new layout from the task's own stream",
    )
    moving_pedestrians: bool = documented(
        False,
        "pedestrians move at constant velocity in J (the paper's moving bumps, eq. moving_gauss): every task "
        "carries velocities (0 when unknown) and the operator's pedestrian tokens take them (2 more features)",
    )
    prediction_horizon: float = documented(
        0.0,
        "moving pedestrians: their predicted displacement saturates as v tau tanh(t / tau), tau in paper time "
        "(0 = the paper's c + v t for the whole plan; nomj.problems.barriers.gaussian_bumps)",
    )
    pedestrian_speed_high: float = documented(
        0.0,
        "moving pedestrians, the sampler: each walks in a uniform direction at a speed ~ U[0, this], paper "
        "units (2.6 = 1.3 m/s)",
    )
    free_low: float = documented(0.0, "'free' starts: (x, y) ~ U([free_low, free_high]^2) away from obstacles")
    free_high: float = documented(1.0, "upper end of the 'free' start square")

    def __post_init__(self):
        self.validate()

    def validate(self):
        """Raise ValueError naming the first bad field."""
        check_common(self)
        c = self
        for i, w in enumerate(c.walls):
            Wall(*w).validated(f"walls[{i}]")
        if not isinstance(c.max_bumps, int) or c.max_bumps < 0:
            raise ValueError(f"max_bumps: must be a non-negative integer, got {c.max_bumps!r}")
        _check_fields(
            c,
            positive=("sigma", "sharpness", "norm_eps", "bump_height", "near_start_radius", "horizon_max"),
            nonneg=("w1", "w2", "w3", "w4", "wall_clearance", "near_start"),
        )
        if c.bump_normalization not in BUMP_NORMALIZATIONS:
            raise ValueError(f"bump_normalization: must be one of {BUMP_NORMALIZATIONS}, got {c.bump_normalization!r}")
        if c.start_region not in ("box", "free", "mixed"):
            raise ValueError(f"start_region: must be 'box', 'free' or 'mixed', got {c.start_region!r}")
        if c.near_start_placement not in ("box", "ahead"):
            raise ValueError(f"near_start_placement: must be 'box' or 'ahead', got {c.near_start_placement!r}")
        if c.layout not in ("fixed", "floorplan"):
            raise ValueError(f"layout: must be 'fixed' or 'floorplan', got {c.layout!r}")
        if c.layout_seeds != () and not (
            len(c.layout_seeds) == 2
            and all(isinstance(k, int) and not isinstance(k, bool) for k in c.layout_seeds)
            and 0 <= c.layout_seeds[0] < c.layout_seeds[1]
        ):
            raise ValueError(f"layout_seeds: must be () or (lo, hi) with integers 0 <= lo < hi, got {c.layout_seeds!r}")
        if c.layout_target not in ("layout", "local"):
            raise ValueError(f"layout_target: must be 'layout' or 'local', got {c.layout_target!r}")
        if not 0 < c.local_low <= c.local_high:
            raise ValueError(f"local_low: must satisfy 0 < local_low <= local_high, got {c.local_low} / {c.local_high}")
        if c.pedestrian_placement not in ("box", "path"):
            raise ValueError(f"pedestrian_placement: must be 'box' or 'path', got {c.pedestrian_placement!r}")
        if not isinstance(c.min_bumps, int) or isinstance(c.min_bumps, bool) or not 0 <= c.min_bumps <= c.max_bumps:
            raise ValueError(f"min_bumps: must be an integer in [0, max_bumps = {c.max_bumps}], got {c.min_bumps!r}")
        _check_fields(
            c,
            nonneg=(
                "path_clearance",
                "path_offset",
                "hidden_radius",
                "target_clearance",
                "prediction_horizon",
                "pedestrian_speed_high",
                "layout_margin",
            ),
            unit_interval=("path_fraction_low", "path_fraction_high", "free_low", "free_high"),
        )
        from .floorplan import largest_margin

        if not c.layout_margin < largest_margin():
            raise ValueError(
                f"layout_margin: must be < {largest_margin():g}, the clearance a generated layout keeps its start "
                f"and target from every wall (a wider growth swallows them), got {c.layout_margin!r}"
            )
        if not c.path_fraction_low <= c.path_fraction_high:
            raise ValueError(
                f"path_fraction_low: must be <= path_fraction_high = {c.path_fraction_high}, got {c.path_fraction_low}"
            )
        if not c.free_low < c.free_high:
            raise ValueError(f"free_low: must be < free_high = {c.free_high}, got {c.free_low}")
        _check_fields(c, unit_interval=("near_start",))
        for lo, hi in (("start_low", "start_high"), ("goal_low", "goal_high")):
            a, b = getattr(c, lo), getattr(c, hi)
            if not all(0 <= x <= 1 for x in (*a, *b)):
                raise ValueError(f"{lo}/{hi}: must lie in the unit square [0, 1]^2, got {a} / {b}")
            if not all(x <= y for x, y in zip(a, b)):
                raise ValueError(f"{lo}: must be <= {hi} = {b} componentwise, got {a}")


class DeliveryProblem(Problem):
    """Free-terminal-time unicycle delivery (paper eq. ``free_time_loss``, Appendix D).

    * state ``(x, y, φ, v)``, control ``(u, a)``, and the terminal time ``T > 0`` is a decision
      variable (``Δt = T/N``, ``N = 80``);
    * cost ``J = w1 ∫|u|² dt + w2 ∫B dt + w3 ‖x(T) - x_T‖ + w4 T`` with ``w1 = 1``, ``w2 = 400``,
      ``w3 = 200``, ``w4 = 2`` (paper). Note the paper writes ``|u|²`` without the ½ of eq. ``car``
      and a non-squared norm over the full state; nomj keeps both, smoothing the norm as
      ``√(|e|² + ε²)`` with ε = 1e-3: the exact norm has a kink at the target where the optimum
      sits, and IPOPT hit its iteration limit on 5 of 6 sampled tasks with ε = 1e-6 but converged on
      all of them with ε = 1e-3 (the smoothing changes J by at most ``w3·ε = 0.2``);
    * B: the three fixed walls of Appendix D (sigmoid, λ = 100) plus up to two pedestrians,
      ``c ~ U([0.25, 0.8]²)``, ``σ = 0.02``, resampled while within 3σ of a wall;
      ``bump_normalization`` selects the paper's density or a peak-1 bump (see ``delivery-robot-v1``
      in :mod:`nomj.problems.registry`);
    * start and target are not stated by the paper: nomj draws the start in ``[0, 0.1]²`` and the
      target in ``[0.9, 1]²``, headings ``U[0, π/2]``, zero speeds;
    * the room families (``delivery-v2``, ``delivery-onpath-v1``, ``delivery-robot-v3``) add the
      four boundary walls :data:`ROOM_WALLS` and move start and target inside the room;
      ``pedestrian_placement = 'path'`` stands pedestrians on the walls-only shortest route
      (:meth:`reference_path`), where the robot meets them.
    """

    task_type = DeliveryTask
    #: where the velocity features sit in a moving-pedestrian token (``nomj train --init`` widens a
    #: fixed-pedestrian operator's tokens there, :func:`nomj.operators.widen_tokens`)
    TOKEN_INSERT = 4

    def features(self, env):
        """Appendix D's 12-d token for every wall and visible pedestrian, ``[centre (2), width,
        height, x0 (4), target (4)]`` (a pedestrian is its 4σ box); global ``[x0, target]``. With
        ``moving_pedestrians`` the token is 14-d: ``[centre, width, height, velocity (2), x0,
        target]`` (walls: velocity 0)."""
        w = env["wall"]
        wall_geom = _cat(
            [
                (w[..., :1] + w[..., 1:2]) / 2,
                (w[..., 2:3] + w[..., 3:]) / 2,
                w[..., 1:2] - w[..., :1],
                w[..., 3:] - w[..., 2:3],
            ],
            -1,
        )
        s4 = 4.0 * env["bump_sigma"][..., None]
        geom = _cat([wall_geom, _cat([env["bump_c"], s4, s4], -1)], 1)
        if self.config.moving_pedestrians:  # [..., vx, vy]: walls stand still
            geom = _cat([geom, _cat([_empty(w, *w.shape[:2], 2), env["bump_v"]], 1)], -1)
        states = _cat([env["x0"], env["target"]], -1)
        B, M = geom.shape[:2]
        tok = _cat([geom, _expand(states[:, None, :], B, M, states.shape[-1])], -1)
        return tok, _cat([env["wall_w"], env["bump_mask"]], 1), states

    def operator_recipe(self, architecture=None):
        """``"deepsets"`` (default): a DeepSets grid operator with a terminal-time output and
        time-scaled controls (g2: 2 x 128, g1: 4 x 256); ``"attention"``: Appendix D's ControlNet +
        TerminalTimeNet. Why nomj departs from Appendix D: README, departures."""
        architecture = architecture or "deepsets"
        if architecture == "attention":
            return "DeliveryOperator", {}
        if architecture != "deepsets":
            raise ValueError(f"architecture: must be 'deepsets' or 'attention', got {architecture!r}")
        return "DeepSetsOperator", dict(
            enc_width=128,
            enc_layers=2,
            head_width=256,
            head_layers=4,
            time_mode="grid",
            free_time=True,
            u_bound=10.0,
            time_scaled=True,
        )

    dynamics = UNICYCLE
    free_time = True

    @property
    def intrinsic_dim(self) -> int:
        # 2 per pedestrian centre (σ and h are fixed; the walls are fixed)
        return 2 * self.config.max_bumps

    @property
    def initial_dim(self) -> int:
        return 6  # start (x, y, φ) and target (x, y, φ)

    @property
    def walls(self) -> tuple[Wall, ...]:
        return tuple(Wall(*w) for w in self.config.walls)

    def overlaps_wall(self, center) -> bool:
        limit = self.config.wall_clearance * self.config.sigma
        return any(w.distance(center) < limit for w in self.walls)

    def sample(self, rng) -> DeliveryTask:
        task = self._sample(rng)
        return self._with_velocities(task, rng)

    def _sample(self, rng) -> DeliveryTask:
        c = self.config
        if c.layout == "floorplan":
            return self._sample_floorplan(rng)
        goal = rng.uniform(c.goal_low, c.goal_high)
        target = (goal[0], goal[1], rng.uniform(c.heading_low, c.heading_high), 0.0)
        if c.pedestrian_placement == "path":
            return self._sample_on_path(rng, target)
        if c.near_start > 0:  # the start first, then pedestrians that may stand near it
            x0 = self._sample_start(rng, ())
            bumps = self._place_pedestrians(rng, np.asarray(x0[:2]), goal, self.overlaps_wall)
            return DeliveryTask(x0, target, self.walls, bumps)
        bumps = []
        for _ in range(int(rng.integers(c.min_bumps, c.max_bumps + 1))):
            for _attempt in range(10_000):
                center = rng.uniform(c.center_low, c.center_high, 2)
                if not self.overlaps_wall(center):
                    break
            else:
                raise RuntimeError("delivery sampler: no pedestrian position clear of the walls")
            bumps.append(Bump(tuple(center), c.sigma, c.bump_height))
        return DeliveryTask(self._sample_start(rng, bumps), target, self.walls, tuple(bumps))

    def _place_pedestrians(self, rng, start, goal, overlaps_wall) -> tuple[Bump, ...]:
        """U{min_bumps..max_bumps} pedestrians clear of the walls (``overlaps_wall(centre)``) and of the
        start: with probability ``near_start`` near the start (``near_start_placement``), else in the
        paper's box ``U([center_low, center_high]^2)``."""
        c = self.config
        bumps = []
        heading = (goal - start) / max(float(np.hypot(*(goal - start))), 1e-9)
        for _ in range(int(rng.integers(c.min_bumps, c.max_bumps + 1))):
            near = rng.uniform() < c.near_start
            for attempt in range(10_000):
                if near and c.near_start_placement == "ahead" and attempt < 200:  # on the way (else: box)
                    d = rng.uniform(DISC_FACTOR * c.sigma, c.near_start_radius)
                    center = (
                        start
                        + d * heading
                        + rng.uniform(-c.path_offset, c.path_offset) * np.array([-heading[1], heading[0]])
                    )
                    ok = (
                        bool(np.all((center >= 0) & (center <= 1)))
                        and np.hypot(*(center - goal)) > DISC_FACTOR * c.sigma
                    )
                elif near:
                    center = start + rng.uniform(-c.near_start_radius, c.near_start_radius, 2)
                    ok = bool(np.all((center >= 0) & (center <= 1)))
                else:
                    center = rng.uniform(c.center_low, c.center_high, 2)
                    ok = True
                if ok and not overlaps_wall(center) and np.hypot(*(center - start)) > DISC_FACTOR * c.sigma:
                    break
            else:
                raise RuntimeError("delivery sampler: no pedestrian position clear of the walls and the start")
            bumps.append(Bump(tuple(center), c.sigma, c.bump_height))
        return tuple(bumps)

    def _sample_floorplan(self, rng) -> DeliveryTask:
        """A generated layout (:func:`nomj.problems.floorplan.generate`; with ``layout_seeds`` the one of
        an episode seed of the pool) inside the config's walls, grown by ``layout_margin``, its start and
        target. A task family (``max_bumps = 0``) has no pedestrians of its own: a crowd model
        (``EpisodeSpec.crowd``) brings them. A planner family draws 'free' starts on the layout's floor
        (``start_region``) and pedestrians as the room's sampler does, clear of the layout's walls."""
        from .floorplan import ROBOT_RADIUS_PAPER, generate, swallowed

        c = self.config
        task_family = c.max_bumps == 0 and c.start_region == "box" and c.start_speed_high == 0
        for _attempt in range(100):
            fp = _pool_layout(int(rng.integers(*c.layout_seeds))) if c.layout_seeds else generate(rng)
            # a task family's walls are the episode's: its start and target must lie outside them (a
            # planner family's grown walls are a planning berth the robot may stand in)
            if not (task_family and c.layout_margin and swallowed(fp, c.layout_margin)):
                break
        else:
            raise RuntimeError(
                f"delivery sampler: walls grown by layout_margin = {c.layout_margin} hold the layout's start or target"
            )
        layout = tuple(w.grown(c.layout_margin) for w in fp.walls) if c.layout_margin else fp.walls
        walls = self.walls + layout
        target = (*fp.target, fp.target_heading, 0.0)
        if task_family:  # its draws
            return DeliveryTask((*fp.start, fp.start_heading, 0.0), target, walls, ())
        region = c.start_region
        if region == "mixed":
            region = "free" if rng.uniform() < 0.5 else "box"
        if region == "free":  # on the floor: outside every true wall by the robot's radius
            bounds = np.array([w.as_tuple() for w in fp.walls]).reshape(-1, 4)
            for _attempt in range(10_000):
                start = rng.uniform(c.free_low, c.free_high, 2)
                dx = np.maximum(np.maximum(bounds[:, 0] - start[0], start[0] - bounds[:, 1]), 0.0)
                dy = np.maximum(np.maximum(bounds[:, 2] - start[1], start[1] - bounds[:, 3]), 0.0)
                if np.hypot(dx, dy).min(initial=np.inf) >= max(c.start_clearance, ROBOT_RADIUS_PAPER):
                    break
            heading = rng.uniform(-math.pi, math.pi)
        else:
            start, heading = np.asarray(fp.start), fp.start_heading
        speed = rng.uniform(0.0, c.start_speed_high) if c.start_speed_high > 0 else 0.0
        if c.layout_target == "local":
            target = self._local_target(rng, np.asarray(start, dtype=float), walls) or target
        bumps = self._floorplan_pedestrians(rng, start, np.asarray(target[:2]), walls)
        return DeliveryTask((float(start[0]), float(start[1]), heading, speed), target, walls, bumps)

    def _local_target(self, rng, start, walls) -> tuple | None:
        """A ``'local'`` target (``layout_target``): in straight sight of ``start`` past every wall (the
        walls that hold the start aside), ``local_low..local_high`` away; None when 64 draws find none."""
        from .paths import segments_hit_boxes

        c = self.config
        bounds = np.array([w.as_tuple() for w in walls])
        inside = (
            (bounds[:, 0] < start[0])
            & (start[0] < bounds[:, 1])
            & (bounds[:, 2] < start[1])
            & (start[1] < bounds[:, 3])
        )
        boxes = bounds[~inside]
        for _ in range(2):
            ang = rng.uniform(-math.pi, math.pi, 32)
            d = rng.uniform(c.local_low, c.local_high, 32)
            pts = start + d[:, None] * np.stack([np.cos(ang), np.sin(ang)], 1)
            dx = np.maximum(np.maximum(bounds[:, 0] - pts[:, :1], pts[:, :1] - bounds[:, 1]), 0.0)
            dy = np.maximum(np.maximum(bounds[:, 2] - pts[:, 1:], pts[:, 1:] - bounds[:, 3]), 0.0)
            ok = (np.hypot(dx, dy).min(1) > 0.005) & ~segments_hit_boxes(np.repeat(start[None], 32, 0), pts, boxes).any(
                1
            )
            hit = np.flatnonzero(ok)
            if len(hit):
                k = hit[0]
                heading = ang[k] + rng.uniform(-math.pi / 4, math.pi / 4)
                return (float(pts[k, 0]), float(pts[k, 1]), float((heading + math.pi) % (2 * math.pi) - math.pi), 0.0)
        return None

    def _floorplan_pedestrians(self, rng, start, goal, walls) -> tuple[Bump, ...]:
        """The planner's pedestrians on a floor plan: :meth:`_place_pedestrians`'s placements, drawn 32
        candidates at a time and checked against all walls at once (a layout's 15-35 walls leave
        about half the floor clear of their grown faces; one candidate at a time cost 25 ms a task)."""
        c = self.config
        bounds = np.array([w.as_tuple() for w in walls])
        limit = c.wall_clearance * c.sigma
        disc = DISC_FACTOR * c.sigma
        heading = (goal - start) / max(float(np.hypot(*(goal - start))), 1e-9)
        side = np.array([-heading[1], heading[0]])

        def first_clear(centers):
            dx = np.maximum(np.maximum(bounds[:, 0] - centers[:, :1], centers[:, :1] - bounds[:, 1]), 0.0)
            dy = np.maximum(np.maximum(bounds[:, 2] - centers[:, 1:], centers[:, 1:] - bounds[:, 3]), 0.0)
            ok = (
                (np.hypot(dx, dy).min(1) >= limit)
                & np.all((centers >= 0) & (centers <= 1), 1)
                & (np.hypot(*(centers - start).T) > disc)
            )
            hit = np.flatnonzero(ok)
            return centers[hit[0]] if len(hit) else None

        bumps = []
        for _ in range(int(rng.integers(c.min_bumps, c.max_bumps + 1))):
            near, center = rng.uniform() < c.near_start, None
            if near and c.near_start_placement == "ahead":
                d = rng.uniform(disc, c.near_start_radius, 32)
                cand = start + d[:, None] * heading + rng.uniform(-c.path_offset, c.path_offset, (32, 1)) * side
                cand = cand[np.hypot(*(cand - goal).T) > disc]
                center = first_clear(cand)
            if near and center is None:
                center = first_clear(start + rng.uniform(-c.near_start_radius, c.near_start_radius, (32, 2)))
            for _attempt in range(100):
                if center is not None:
                    break
                center = first_clear(rng.uniform(c.center_low, c.center_high, (32, 2)))
            else:
                raise RuntimeError("delivery sampler: no pedestrian position clear of the layout's walls")
            bumps.append(Bump(tuple(float(v) for v in center), c.sigma, c.bump_height))
        return tuple(bumps)

    def reference_path(self, x0, target) -> np.ndarray:
        """The walls-only route from ``x0`` to ``target`` that ``'path'`` placement puts pedestrians on:
        the shortest path among the walls grown by ``path_clearance`` (:mod:`nomj.problems.paths`)."""
        from .paths import shortest_path

        return shortest_path(x0[:2], target[:2], self.walls, self.config.path_clearance)

    def _sample_on_path(self, rng, target) -> DeliveryTask:
        """Pedestrians on the way (``pedestrian_placement = 'path'``): each on the reference path, hidden
        from the start, clear of the walls, the target and each other. A start whose path offers no
        such place (it runs along walls) is drawn again."""
        from .paths import point_at_fraction

        c = self.config
        goal = np.asarray(target[:2])
        for _task_attempt in range(1000):
            x0 = self._sample_start(rng, ())
            start = np.asarray(x0[:2])
            path = self.reference_path(start, goal)
            bumps: list[Bump] = []
            for _ in range(int(rng.integers(c.min_bumps, c.max_bumps + 1))):
                for _attempt in range(200):
                    point, tangent = point_at_fraction(path, rng.uniform(c.path_fraction_low, c.path_fraction_high))
                    center = point + rng.uniform(-c.path_offset, c.path_offset) * np.array([-tangent[1], tangent[0]])
                    ok = (
                        bool(np.all((center >= 0) & (center <= 1)))
                        and not self.overlaps_wall(center)
                        and np.max(np.abs(center - start)) > c.hidden_radius
                        and np.hypot(*(center - goal)) > c.target_clearance
                        and all(np.hypot(*(center - np.asarray(b.center))) > 4 * c.sigma for b in bumps)
                    )
                    if ok:
                        bumps.append(Bump(tuple(float(v) for v in center), c.sigma, c.bump_height))
                        break
                else:
                    break  # this path has no room for the pedestrian: draw another start
            else:
                return DeliveryTask(x0, target, self.walls, tuple(bumps))
        raise RuntimeError(
            "delivery sampler: no start whose path has room for its pedestrians (clear of the walls, "
            "the start and the target); relax wall_clearance, hidden_radius or target_clearance"
        )

    def _sample_start(self, rng, bumps) -> tuple:
        c = self.config
        region = c.start_region
        if region == "mixed":
            region = "free" if rng.uniform() < 0.5 else "box"
        if region == "free":
            for _attempt in range(10_000):
                start = rng.uniform(c.free_low, c.free_high, 2)
                clear = all(w.distance(start) >= c.start_clearance for w in self.walls) and all(
                    np.hypot(*(start - np.asarray(b.center))) >= c.start_clearance + 2 * c.sigma for b in bumps
                )
                if clear:
                    break
            heading = rng.uniform(-math.pi, math.pi)
        else:
            start = rng.uniform(c.start_low, c.start_high)
            heading = rng.uniform(c.heading_low, c.heading_high)
        speed = rng.uniform(0.0, c.start_speed_high) if c.start_speed_high > 0 else 0.0
        return (start[0], start[1], heading, speed)

    def arrays(self, tasks, max_bumps=None, max_walls=None):
        tasks = [self.check_task(t) for t in tasks]
        out = {"x0": np.array([t.x0 for t in tasks]), "target": np.array([t.target for t in tasks])}
        out.update(_pad_walls(tasks, max_walls))
        out.update(
            _pad_bumps(
                tasks,
                2,
                max_bumps if max_bumps is not None else self.config.max_bumps,
                moving=self.config.moving_pedestrians or any(b.velocity is not None for t in tasks for b in t.bumps),
            )
        )
        return out

    def barrier(self, t, x, env, ops):
        c = self.config
        return _env_barrier(t, x, env, ops, 2, c.bump_normalization, c.sharpness, c.prediction_horizon)

    def _with_velocities(self, task: DeliveryTask, rng) -> DeliveryTask:
        """The sampler's pedestrians walking (``pedestrian_speed_high`` > 0): uniform directions, speeds."""
        c = self.config
        if not (c.moving_pedestrians and c.pedestrian_speed_high > 0 and task.bumps):
            return task
        bumps = []
        for b in task.bumps:
            ang, speed = rng.uniform(-math.pi, math.pi), rng.uniform(0.0, c.pedestrian_speed_high)
            bumps.append(Bump(b.center, b.sigma, b.height, (speed * math.cos(ang), speed * math.sin(ang))))
        return DeliveryTask(task.x0, task.target, task.walls, tuple(bumps))

    def integrand(self, t, x, u, env, ops):
        c = self.config
        return c.w1 * _sq_norm(ops.split(u)) + c.w2 * self.barrier(t, x, env, ops)

    def terminal(self, x_final, env, horizon, ops):
        c = self.config
        dist = ops.sqrt(_sq_norm(ops.split(x_final - env["target"])) + c.norm_eps**2)
        return c.w3 * dist + c.w4 * horizon


@functools.cache
def _pool_layout(seed: int):
    """The layout of a floor-plan task family's episode seed ``seed`` (the first draws of its stream)."""
    from .floorplan import generate

    return generate(np.random.default_rng(seed))
