"""A small classical controller from outside nomj: route, pure pursuit, repulsion.

It uses only nomj's public API (``nomj.api``) and the route search nomj ships for anyone
(``nomj.problems.paths.shortest_path``):

1. at reset, the shortest route from start to target around the known walls, kept
   ``clearance`` (paper units) from them;
2. every step, pure pursuit (Coulter 1992) of the route point ``lookahead`` ahead of the robot's
   projection on it, at ``speed`` m/s, slowing near the target;
3. a repulsive field (Khatib 1986) from every pedestrian the sensor reports within ``influence``
   of the robot's disc bends the pursued heading away from it and slows the robot down.

Its parameters are round numbers picked by reasoning, not tuned on any seed of nomj's tables.
Run it::

    nomj episode --controller examples/pursuit.py:PursuitController
    nomj eval delivery --controller "examples/pursuit.py:PursuitController(speed=0.6)" --episodes 20
"""

from __future__ import annotations

import math

import numpy as np

from nomj.api import Action, Observation, TaskInfo
from nomj.problems.paths import shortest_path


class PursuitController:
    """Route + pure pursuit + repulsion (module docstring). Lengths in paper units, speed in m/s."""

    #: the row key of a sweep holds this: change it when the behaviour changes
    version = "1"
    tasks = ("delivery", "maze", "unicycle")

    def __init__(
        self,
        speed: float = 0.8,
        lookahead: float = 0.06,
        clearance: float = 0.035,
        influence: float = 0.08,
        repulsion: float = 1.0,
    ):
        for name, v in (("speed", speed), ("lookahead", lookahead), ("influence", influence)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name}: must be a finite number > 0, got {v!r}")
        self.speed, self.lookahead, self.clearance = float(speed), float(lookahead), float(clearance)
        self.influence, self.repulsion = float(influence), float(repulsion)

    def reset(self, info: TaskInfo) -> None:
        self.info = info
        self.route = shortest_path(info.x0[:2], info.target[:2], info.walls, self.clearance, bounds=(0.0, 1.0))
        self.robot_r = info.robot.radius_m / info.units.length

    def _carrot(self, p: np.ndarray) -> np.ndarray:
        """The route point ``lookahead`` beyond the robot's projection on the route."""
        route = self.route
        best, best_s, s_total, cum = math.inf, 0.0, 0.0, [0.0]
        for a, b in zip(route[:-1], route[1:]):
            seg = b - a
            length = float(np.hypot(*seg))
            t = 0.0 if length == 0 else float(np.clip(np.dot(p - a, seg) / length**2, 0.0, 1.0))
            d = float(np.hypot(*(a + t * seg - p)))
            if d < best:
                best, best_s = d, s_total + t * length
            s_total += length
            cum.append(s_total)
        s = min(best_s + self.lookahead, s_total)
        k = max(0, min(int(np.searchsorted(cum, s)) - 1, len(route) - 2))
        seg_len = cum[k + 1] - cum[k]
        t = 0.0 if seg_len == 0 else (s - cum[k]) / seg_len
        return route[k] + t * (route[k + 1] - route[k])

    def act(self, obs: Observation) -> Action:
        info = self.info
        p, heading = np.asarray(obs.state[:2], dtype=float), float(obs.state[2])
        goal = np.asarray(obs.target[:2], dtype=float)
        direction = self._carrot(p) - p
        direction /= max(float(np.hypot(*direction)), 1e-9)
        slow = 1.0
        for b in obs.bumps:  # what the sensor reports, nothing else
            away = p - np.asarray(b.center, dtype=float)
            dist = float(np.hypot(*away))
            gap = dist - b.disc_radius - self.robot_r
            if gap < self.influence and dist > 1e-9:
                w = self.repulsion * (1.0 / max(gap, 1e-3) - 1.0 / self.influence) * self.lookahead
                direction = direction + w * away / dist
                slow = min(slow, max(gap / self.influence, 0.25))
        desired = math.atan2(direction[1], direction[0])
        err = (desired - heading + math.pi) % (2 * math.pi) - math.pi
        distance = float(np.hypot(*(goal - p))) * info.units.length  # m
        v = self.speed * slow * min(1.0, distance / 0.6) * max(0.0, math.cos(err))  # turn first, then drive
        omega = 2.0 * err  # rad/s: a proportional heading loop
        wheels = info.robot.wheel_speeds(v, omega)
        return Action(wheel_speeds=wheels, clip=True)
