"""The crowd-navigation field's classical rows, through the public controller door.

* :class:`ORCA` (``orca``) — the robot as one agent of Optimal Reciprocal Collision Avoidance (van den
  Berg, Guy, Lin and Manocha 2011), solved by the RVO2 library (``pyrvo``, its Python bindings): every
  control step the robot and the sensed pedestrians are agents (their positions and the velocities
  nomj's tracks estimate from the sensed positions, never the truth), the known walls are RVO2's
  polygonal obstacles, and the robot's preferred velocity points at the global route's carrot. The
  holonomic velocity ORCA picks is then followed as a unicycle can (:func:`heading_control`).
* :class:`SocialForce` (``social-force``) — the robot driven by the social force model (Helbing and
  Molnár 1995): relaxation toward the desired velocity along the route, the elliptical repulsion of each
  pedestrian (its step ``v Δt`` taken into account) weighted by the field of view, the exponential
  repulsion of the nearest point of each wall, the usual parameters; integrated each control step and
  followed by :func:`heading_control`.

Both plan in SI units in the map's frame. Their parameters are stated with their sources; nothing was
selected on test seeds.
"""

from __future__ import annotations

import math

import numpy as np

from nomj.api.types import Action, Observation, TaskInfo
from nomj.compute import count
from nomj.problems.paths import shortest_path


def _positive(**values) -> None:
    """Refuse any of ``values`` that is not a finite number > 0, naming it."""
    for name, v in values.items():
        if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0):
            raise ValueError(f"{name}: must be a finite number > 0, got {v!r}")


def heading_control(velocity, heading: float, gain: float, omega_max: float) -> tuple[float, float]:
    """``(v, ω)`` of a unicycle following the holonomic ``velocity`` (m/s, map frame): turn toward its
    direction at ``gain`` × the heading error (at most ``omega_max``), and drive its speed projected on
    the heading (none while facing away: ``|u| max(cos e, 0)``). The gap between the holonomic velocity
    and the one driven is the tracking error that NH-ORCA (Alonso-Mora et al. 2010) adds to the robot's
    radius; :class:`ORCA` adds it as ``safety``."""
    vx, vy = float(velocity[0]), float(velocity[1])
    speed = math.hypot(vx, vy)
    if speed < 1e-6:
        return 0.0, 0.0
    err = (math.atan2(vy, vx) - heading + math.pi) % (2 * math.pi) - math.pi
    return speed * max(math.cos(err), 0.0), float(np.clip(gain * err, -omega_max, omega_max))


def wall_polygons(walls, length: float) -> list[list[tuple[float, float]]]:
    """The known walls (``[x_left, x_right, y_bottom, y_top]``, paper units) as counter-clockwise
    polygons in metres (RVO2's solid obstacles)."""
    out = []
    for w in walls:
        xl, xr, yb, yt = (float(v) * length for v in (w.as_tuple() if hasattr(w, "as_tuple") else w))
        out.append([(xl, yb), (xr, yb), (xr, yt), (xl, yt)])
    return out


class _RouteFollower:
    """What both rows share: the global route on the known map (re-planned from the robot every
    ``route_replan_s``), the carrot ``lookahead`` metres along it, the pedestrian tracks (velocities
    from the sensed positions: :class:`nomj.controllers.nav.NavTracks`), the speed toward the target."""

    tasks = ("delivery", "maze")

    def __init__(self, speed: float, lookahead: float, heading_gain: float, route_replan_s: float):
        _positive(speed=speed, lookahead=lookahead, heading_gain=heading_gain, route_replan_s=route_replan_s)
        self.speed, self.lookahead = float(speed), float(lookahead)
        self.heading_gain, self.route_replan_s = float(heading_gain), float(route_replan_s)

    def reset(self, info: TaskInfo) -> None:
        from nomj.controllers.nav import NavTracks

        self.info, self.units = info, info.units
        self.walls = [w.as_tuple() for w in info.walls]
        self.target = np.asarray(info.target[:2], dtype=float)
        self.radius = info.robot.radius_m
        self.tracks = NavTracks(info.units)
        self.route, self._route_t = None, -math.inf

    def preferred(self, obs: Observation) -> np.ndarray:
        """The preferred velocity, m/s (map frame): ``speed`` toward the route's carrot, slowing within
        ``speed`` × 1 s of the target (at least 0.2 m/s until the goal tolerance)."""
        from nomj.controllers.baselines import carrot

        L = self.units.length
        p = np.asarray(obs.state[:2], dtype=float)
        if obs.t - self._route_t >= self.route_replan_s:
            self.route = shortest_path(p, self.target, self.walls, 0.035, bounds=(-0.5, 1.5))
            self._route_t = obs.t
        goal_m = float(np.hypot(*(self.target - p))) * L
        point, _ = carrot(self.route, p, self.lookahead / L)
        d = (point - p) * L
        n = float(np.hypot(*d))
        if n < 1e-9:
            return np.zeros(2)
        return d / n * min(self.speed, max(0.2, goal_m))

    def pedestrians(self, obs: Observation):
        """The sensed pedestrians with their tracked velocities: ``(centre m, radius m, velocity m/s)``."""
        L, speed = self.units.length, self.units.length / self.units.time
        out = []
        for b in self.tracks.update(obs.t, obs.bumps):
            v = np.asarray(b.velocity or (0.0, 0.0), dtype=float) * speed
            out.append((np.asarray(b.center, dtype=float) * L, b.disc_radius * L, v))
        return out

    def drive(self, obs: Observation, velocity) -> Action:
        robot = self.info.robot
        v, omega = heading_control(velocity, float(obs.state_si[2]), self.heading_gain, robot.turn_rate_max)
        return Action(wheel_speeds=robot.wheel_speeds(min(v, robot.speed_max), omega), clip=True)


class ORCA(_RouteFollower):
    """The robot as an ORCA agent (module docstring), SI units.

    Args:
        speed: preferred speed, m/s (CrowdNav's v_pref of 1 m/s; the robot's top speed is 1.5).
        lookahead: the route carrot's distance, m.
        safety: added to the robot's radius and to each walker's, m: the unicycle's tracking error
            (:func:`heading_control`) and the servo's lag (NH-ORCA's ε), and the lag of a walker's
            tracked position behind it (a robot-walker pair keeps 2 ε, a wall ε).
        time_horizon: s over which velocities are kept collision-free of the other agents (CrowdNav 5 s;
            3 s: with 5 s the robot waited for walkers 5 m away in the corridors).
        time_horizon_obst: the same for the walls, s (on office-v1's selection seeds 4000-4029: 1 s
            77 %, 2 s 90 %, 3 s 83 %, 5 s 80 %; the wall collisions of 1 s were the unicycle's tracking
            error carrying it into a wall ORCA had only just begun to avoid).
        neighbor_dist: agents farther than this (m) are ignored; max_neighbors: at most this many.
        heading_gain: rad/s per rad of heading error.
        route_replan_s: the route is re-planned from the robot this often, s.

    ORCA is reciprocal: it assumes each walker takes half of the avoidance of a pair, as another ORCA
    agent would. nomj's walkers (JuPedSim) avoid what they see, and some do not see the robot; the
    field's ORCA rows make the same assumption (CrowdNav, robot-sf), and so does this one.
    """

    version = "1"

    def __init__(
        self,
        speed: float = 1.0,
        lookahead: float = 0.6,
        safety: float = 0.05,
        time_horizon: float = 3.0,
        time_horizon_obst: float = 2.0,
        neighbor_dist: float = 5.0,
        max_neighbors: int = 12,
        heading_gain: float = 2.5,
        route_replan_s: float = 1.0,
    ):
        super().__init__(speed, lookahead, heading_gain, route_replan_s)
        _positive(time_horizon=time_horizon, time_horizon_obst=time_horizon_obst, neighbor_dist=neighbor_dist)
        if not (isinstance(safety, (int, float)) and math.isfinite(safety) and safety >= 0):
            raise ValueError(f"safety: must be a finite number >= 0, got {safety!r}")
        if not (isinstance(max_neighbors, int) and not isinstance(max_neighbors, bool) and max_neighbors >= 1):
            raise ValueError(f"max_neighbors: must be an integer >= 1, got {max_neighbors!r}")
        self.safety, self.time_horizon, self.time_horizon_obst = (
            float(safety),
            float(time_horizon),
            float(time_horizon_obst),
        )
        self.neighbor_dist, self.max_neighbors = float(neighbor_dist), int(max_neighbors)

    def reset(self, info: TaskInfo) -> None:
        import pyrvo

        super().reset(info)
        self.sim = pyrvo.RVOSimulator(
            info.control_dt,
            self.neighbor_dist,
            self.max_neighbors,
            self.time_horizon,
            self.time_horizon_obst,
            self.radius + self.safety,
            self.speed,
        )
        for poly in wall_polygons(self.walls, info.units.length):
            self.sim.add_obstacle(poly)
        self.sim.process_obstacles()
        self._args = (self.neighbor_dist, self.max_neighbors, self.time_horizon, self.time_horizon_obst)
        self._robot = self.sim.add_agent((0.0, 0.0), *self._args, self.radius + self.safety, self.speed)
        self._peds: list[int] = []
        self._rng = np.random.default_rng(info.seed)

    #: the preferred velocity's random perturbation, m/s (RVO2's own examples: "perturb a little to avoid
    #: deadlocks due to perfect symmetry"; two ORCA agents met exactly head-on otherwise both slowed to
    #: a stop 0.6 m apart)
    PERTURB = 1e-2

    #: where an unused pedestrian agent waits (m): RVO2 cannot remove an agent (pyrvo's ``clear_agents``
    #: leaves its k-d tree pointing at the deleted ones), so the pool only grows and the idle wait far off
    PARKED = 1.0e5

    def velocity(self, position, velocity, preferred, pedestrians) -> np.ndarray:
        """ORCA's new velocity for the robot at ``position`` moving at ``velocity`` with ``preferred``
        (m, m/s, map frame), among ``pedestrians`` ``(centre, radius, velocity)``: one RVO2 step of the
        robot and the pedestrians as agents (each pedestrian preferring its own velocity, CrowdNav's
        convention), the walls as obstacles."""
        sim = self.sim
        while len(self._peds) < len(pedestrians):
            self._peds.append(sim.add_agent((self.PARKED, self.PARKED), *self._args, 0.1, 0.1))
        sim.set_agent_position(self._robot, tuple(map(float, position)))
        sim.set_agent_velocity(self._robot, tuple(map(float, velocity)))
        angle, size = self._rng.uniform(0.0, 2.0 * math.pi), self._rng.uniform(0.0, self.PERTURB)
        pref = (float(preferred[0]) + size * math.cos(angle), float(preferred[1]) + size * math.sin(angle))
        sim.set_agent_pref_velocity(self._robot, pref)
        for k, agent in enumerate(self._peds):
            if k < len(pedestrians):
                c, r, v = pedestrians[k]
                v = tuple(map(float, v))
                sim.set_agent_position(agent, tuple(map(float, c)))
                sim.set_agent_radius(agent, float(r) + self.safety)
                sim.set_agent_max_speed(agent, max(math.hypot(*v), 0.1))
            else:
                sim.set_agent_position(agent, (self.PARKED + 10.0 * k, self.PARKED))
                v = (0.0, 0.0)
            sim.set_agent_velocity(agent, v)
            sim.set_agent_pref_velocity(agent, v)
        sim.do_step()
        count("orca_steps")
        return np.array(sim.get_agent_velocity(self._robot).to_tuple(), dtype=float)

    def act(self, obs: Observation) -> Action:
        s = obs.state_si
        v_now = float(s[3]) * np.array([math.cos(float(s[2])), math.sin(float(s[2]))])
        new = self.velocity(s[:2], v_now, self.preferred(obs), self.pedestrians(obs))
        return self.drive(obs, new)


class SocialForce(_RouteFollower):
    """The robot driven by the social force model (Helbing and Molnár 1995), SI units.

    Each control step the robot's velocity ``v`` (its measured speed along its heading) is moved by
    ``Δt (f₀ + Σ_β w f_β + Σ_B f_B)`` and capped at ``1.3 v₀``:

    * ``f₀ = (v₀ e − v) / τ``: relaxation toward the desired speed ``v₀`` along ``e``, the direction of
      the route's carrot (the goal attraction "along the route");
    * ``f_β = −∇_r V₀ exp(−b/σ)``, ``2b = √((‖r‖ + ‖r − v_β Δt_s e_β‖)² − (v_β Δt_s)²)``, ``r`` from the
      pedestrian to the robot: the elliptical repulsion of a pedestrian whose step ``v_β Δt_s`` is taken
      into account (its velocity the one nomj's tracks estimate, never the truth), ``∇`` by central
      differences; ``w = 1`` when the pedestrian lies within ``φ`` of the desired direction, else ``c``;
    * ``f_B = (U₀/R) exp(−‖r_B‖/R) r̂_B``: the repulsion of each wall's nearest point.

    The usual parameters (Helbing and Molnár 1995): ``τ = 0.5 s``, ``V₀ = 2.1 m²/s²``, ``σ = 0.3 m``,
    ``Δt_s = 2 s``, ``φ = 100°``, ``c = 0.5``, ``U₀ = 10 m²/s²``, ``R = 0.2 m``.

    Where nomj departs from the 1995 text: a pedestrian's ``r`` is the gap between the two bodies, not
    between their centres (shortened by the two radii, as Helbing, Farkas and Vicsek 2000 do with their
    radii sums). The 1995 model's walkers are points a body apart: with centre distances the robot stopped
    in front of a standing walker where ``(v₀ − 0)/τ = V₀ e^{−b/σ}/σ``, ``b = 0.38 m``, inside the 0.48 m
    at which nomj's robot (0.18 m) and walker (0.3 m) touch — 26 collisions in 30 static-v1 selection
    episodes (4 with the gaps). The walls keep the text's centre distance: measured from the robot's body
    they held it out of the office doors (office-v1 selection: 20 % against 73 %).
    """

    version = "1"

    def __init__(
        self,
        speed: float = 1.0,
        lookahead: float = 0.6,
        tau: float = 0.5,
        v0: float = 2.1,
        sigma: float = 0.3,
        step_s: float = 2.0,
        fov_deg: float = 100.0,
        out_of_view: float = 0.5,
        u0: float = 10.0,
        r_wall: float = 0.2,
        heading_gain: float = 2.5,
        route_replan_s: float = 1.0,
    ):
        super().__init__(speed, lookahead, heading_gain, route_replan_s)
        _positive(tau=tau, v0=v0, sigma=sigma, step_s=step_s, u0=u0, r_wall=r_wall)
        if not (0 < fov_deg <= 180):
            raise ValueError(f"fov_deg: must be in (0, 180], got {fov_deg!r}")
        if not (0 <= out_of_view <= 1):
            raise ValueError(f"out_of_view: must be in [0, 1], got {out_of_view!r}")
        self.tau, self.v0, self.sigma, self.step_s = float(tau), float(v0), float(sigma), float(step_s)
        self.cos_fov, self.out_of_view = math.cos(math.radians(fov_deg)), float(out_of_view)
        self.u0, self.r_wall = float(u0), float(r_wall)

    def reset(self, info: TaskInfo) -> None:
        super().reset(info)
        self.boxes = np.array(self.walls, dtype=float).reshape(-1, 4) * info.units.length

    def _potential(self, r: np.ndarray, step: np.ndarray) -> np.ndarray:
        """``V₀ exp(−b/σ)`` at the relative positions ``r`` ``(..., 2)`` of a pedestrian stepping ``step``."""
        n1 = np.hypot(r[..., 0], r[..., 1])
        n2 = np.hypot(r[..., 0] - step[0], r[..., 1] - step[1])
        s = float(np.hypot(*step))
        b = 0.5 * np.sqrt(np.maximum((n1 + n2) ** 2 - s**2, 1e-12))
        return self.v0 * np.exp(-b / self.sigma)

    def pedestrian_force(self, position, desired_dir, centre, velocity, radii: float = 0.0) -> np.ndarray:
        """``w f_β``: the field-of-view weighted repulsion of the pedestrian at ``centre`` moving at
        ``velocity`` on the robot at ``position`` (m, m/s) desiring ``desired_dir``; ``radii`` (m), the
        two bodies' radii, shorten ``r`` to the gap between them."""
        r = np.asarray(position, dtype=float) - np.asarray(centre, dtype=float)
        step = np.asarray(velocity, dtype=float) * self.step_s

        def potential(q):
            n = float(np.hypot(*q))
            return self._potential(q * (max(n - radii, 1e-6) / max(n, 1e-9)), step)

        h = 1e-4
        f = -np.array(
            [
                (potential(r + (h, 0.0)) - potential(r - (h, 0.0))) / (2 * h),
                (potential(r + (0.0, h)) - potential(r - (0.0, h))) / (2 * h),
            ]
        )
        # in view: the pedestrian (-r) within fov of the desired direction
        seen = float(np.dot(desired_dir, -r)) >= float(np.hypot(*r)) * self.cos_fov
        return f if seen else self.out_of_view * f

    def wall_force(self, position) -> np.ndarray:
        """``Σ_B (U₀/R) exp(−d_B/R) r̂_B`` from each wall's nearest point (``d_B`` from the robot's centre)."""
        if not len(self.boxes):
            return np.zeros(2)
        p = np.asarray(position, dtype=float)
        q = np.stack(
            [np.clip(p[0], self.boxes[:, 0], self.boxes[:, 1]), np.clip(p[1], self.boxes[:, 2], self.boxes[:, 3])], 1
        )
        away = p - q
        d = np.maximum(np.hypot(*away.T), 1e-6)
        mag = self.u0 / self.r_wall * np.exp(-d / self.r_wall)
        return (mag[:, None] * away / d[:, None]).sum(0)

    def act(self, obs: Observation) -> Action:
        s = obs.state_si
        p = np.asarray(s[:2], dtype=float)
        v = float(s[3]) * np.array([math.cos(float(s[2])), math.sin(float(s[2]))])
        pref = self.preferred(obs)
        speed = float(np.hypot(*pref))
        e = pref / speed if speed > 1e-9 else np.zeros(2)
        force = (pref - v) / self.tau + self.wall_force(p)
        for c, radius, vel in self.pedestrians(obs):
            force = force + self.pedestrian_force(p, e, c, vel, radius + self.radius)
        new = v + self.info.control_dt * force
        cap = 1.3 * self.speed
        n = float(np.hypot(*new))
        if n > cap:
            new = new * (cap / n)
        count("social_force_steps")
        return self.drive(obs, new)
