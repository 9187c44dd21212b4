"""A policy trained by reinforcement learning (PPO, stable-baselines3), through the public controller door.

The field's learned row (CrowdNav's SARL/PPO lineage, robot-sf's PPO): a policy that maps what the
robot senses, in its own frame, to a speed and a turn rate, trained by PPO on nomj's Gymnasium env
(``nomj/Delivery-v4``) with the shaped reward of :mod:`nomj.rl` — no plan, no model. It is a user's
controller as far as nomj is concerned: run it by reference, ::

    nomj suite run static-v1 --controllers nomj.controllers.ppo:PPO --episodes 10

which loads the shipped policy ``nomj/checkpoints/ppo-v1.zip`` (``nomj train-rl`` made it: its
command, steps, wall time, config and lineage are in ``ppo-v1.zip.json``); a policy of your own is
``nomj.controllers.ppo:PPO(policy='runs/rl/mine.zip', sha256='...')``, the hash ``nomj train-rl``
prints, so that the rows of one policy are never resumed for another.

**The observation** (:class:`RobotFrame`, :data:`N_FEATURES` numbers, everything in the robot's
frame — x ahead, y to its left — and SI units, scaled to about ±1): built from the
:class:`~nomj.api.TaskInfo` and the :class:`~nomj.api.Observation` a controller gets, never the
truth; the same function serves training (:class:`nomj.rl.RobotFrameEnv`) and this controller.

* the robot's measured speed and the previous command ``(v, ω)``;
* the straight-line distance to the target and the length of the route still to drive;
* the global route (the shortest path on the known map, re-planned from the robot every second, as
  the route-following rows do) at :data:`ROUTE_AHEAD` metres beyond the robot's projection on it;
* :data:`N_RAYS` ranges to the known walls and the room's edge (a virtual scan of the map; the
  walls are known to every controller), out to :data:`RAY_RANGE`;
* the :data:`N_PEDESTRIANS` nearest sensed pedestrians (by the gap between the bodies): position,
  velocity (from nomj's tracks of the sensed positions, :class:`~nomj.controllers.nav.NavTracks`),
  gap, and a 1 for a present one (0 rows for absent ones).

**The action** is ``(a_v, a_ω)`` in ``[-1, 1]²``: speed ``v`` from :data:`V_RANGE` (m/s) and turn
rate ``ω = a_ω`` × :data:`OMEGA_MAX`, turned into wheel speeds by the differential drive's inverse
kinematics, held for :data:`DECISION_S` (two control steps, the navigation MPC's replan period).
"""

from __future__ import annotations

import functools
import hashlib
import math
import os
import sys
from pathlib import Path

import numpy as np

from nomj.api.types import Action, Observation, TaskInfo
from nomj.problems.paths import shortest_path

#: metres along the route beyond the robot's projection on it, at which the route is observed
ROUTE_AHEAD = (0.5, 1.0, 1.5, 2.0, 3.0, 4.0)
#: the virtual scan of the known map: this many rays, evenly spaced from straight ahead, out to RAY_RANGE m
N_RAYS, RAY_RANGE = 24, 3.0
#: this many nearest sensed pedestrians are observed
N_PEDESTRIANS = 6
#: the commanded speed's range, m/s (a little reverse to back off; 1.5 m/s, the navigation MPC's top speed)
V_RANGE = (-0.3, 1.5)
#: the commanded turn rate's bound, rad/s
OMEGA_MAX = 2.5
#: an action is held this long, s (two control steps)
DECISION_S = 0.1
#: the route is re-planned from the robot this often, s, with this clearance from the walls (paper units)
ROUTE_REPLAN_S, ROUTE_CLEARANCE = 1.0, 0.035
#: scale of the distances to the target and along the route, m
FAR = 10.0
N_FEATURES = 3 + 2 + 2 * len(ROUTE_AHEAD) + N_RAYS + 6 * N_PEDESTRIANS

SHIPPED = Path(__file__).resolve().parents[1] / "nomj" / "checkpoints" / "ppo-v1.zip"


def action_to_command(action) -> tuple[float, float]:
    """``(v, ω)`` (m/s, rad/s) of a policy's action in ``[-1, 1]²`` (clipped first)."""
    a = np.clip(np.asarray(action, dtype=float).reshape(2), -1.0, 1.0)
    lo, hi = V_RANGE
    return lo + 0.5 * (a[0] + 1.0) * (hi - lo), float(a[1]) * OMEGA_MAX


def ray_ranges(origin, heading: float, boxes: np.ndarray, room: tuple[float, float] | None) -> np.ndarray:
    """Distances (m, at most :data:`RAY_RANGE`) from ``origin`` along :data:`N_RAYS` rays (the first
    along ``heading``) to the boxes ``(W, 4)`` ``[x_left, x_right, y_bottom, y_top]`` (m) and to the
    edge of the square ``room`` ``(low, high)``; 0 for a ray that starts inside a box."""
    ang = heading + np.arange(N_RAYS) * (2 * math.pi / N_RAYS)
    d = np.stack([np.cos(ang), np.sin(ang)], 1)
    d = np.where(np.abs(d) < 1e-12, 1e-12, d)
    o = np.asarray(origin, dtype=float)
    best = np.full(N_RAYS, RAY_RANGE)
    if len(boxes):
        inv = 1.0 / d  # (R, 2)
        tx1 = (boxes[None, :, 0] - o[0]) * inv[:, :1]
        tx2 = (boxes[None, :, 1] - o[0]) * inv[:, :1]
        ty1 = (boxes[None, :, 2] - o[1]) * inv[:, 1:]
        ty2 = (boxes[None, :, 3] - o[1]) * inv[:, 1:]
        t_in = np.maximum(np.minimum(tx1, tx2), np.minimum(ty1, ty2))
        t_out = np.minimum(np.maximum(tx1, tx2), np.maximum(ty1, ty2))
        hit = t_out >= np.maximum(t_in, 0.0)
        t = np.where(hit, np.maximum(t_in, 0.0), np.inf)
        best = np.minimum(best, t.min(1))
    if room is not None:
        lo, hi = room
        tx = np.where(d[:, 0] > 0, (hi - o[0]) / d[:, 0], (lo - o[0]) / d[:, 0])
        ty = np.where(d[:, 1] > 0, (hi - o[1]) / d[:, 1], (lo - o[1]) / d[:, 1])
        best = np.minimum(best, np.maximum(np.minimum(tx, ty), 0.0))
    return best


def _along(route: np.ndarray, p: np.ndarray, ahead) -> tuple[np.ndarray, float, float]:
    """The points of ``route`` (m) ``ahead`` metres beyond the projection of ``p`` on it, the route's
    length beyond the projection, and ``p``'s distance to the route."""
    a, b = route[:-1], route[1:]
    seg = b - a
    length2 = np.maximum((seg**2).sum(1), 1e-18)
    t = np.clip(((p - a) * seg).sum(1) / length2, 0.0, 1.0)
    foot = a + t[:, None] * seg
    dist = np.hypot(*(foot - p).T)
    k = int(np.argmin(dist))
    cum = np.concatenate([[0.0], np.cumsum(np.sqrt(length2))])
    s0 = cum[k] + t[k] * math.sqrt(length2[k])
    s = np.minimum(s0 + np.asarray(ahead, dtype=float), cum[-1])
    j = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(route) - 2)
    span = np.maximum(cum[j + 1] - cum[j], 1e-12)
    u = np.clip((s - cum[j]) / span, 0.0, 1.0)
    return route[j] + u[:, None] * (route[j + 1] - route[j]), float(cum[-1] - s0), float(dist[k])


class RobotFrame:
    """The policy's observation (module docstring): :meth:`reset` at an episode's start, then
    :meth:`features` of each observation (``(N_FEATURES,)`` float32) after :meth:`commanded` has been
    told the command in force. :attr:`to_go` is the distance to go (m): the route still to drive
    plus the robot's distance to it (an observation only: the progress reward of :mod:`nomj.rl` is
    measured on a geodesic field, a function of the position, which a re-planned route is not)."""

    def reset(self, info: TaskInfo) -> None:
        from nomj.controllers.nav import NavTracks

        self.info, self.units = info, info.units
        L = info.units.length
        self.walls = [w.as_tuple() for w in info.walls]
        self.boxes = np.array(self.walls, dtype=float).reshape(-1, 4) * L
        self.room = (0.0, L) if info.task.kind == "delivery" else None
        self.target = np.asarray(info.target[:2], dtype=float)
        self.radius = info.robot.radius_m
        self.tracks = NavTracks(info.units)
        self.route, self._route_t = None, -math.inf
        self.command = (0.0, 0.0)
        self.to_go = math.inf
        self.nearest_gap = math.inf

    def commanded(self, v: float, omega: float) -> None:
        self.command = (float(v), float(omega))

    def features(self, obs: Observation) -> np.ndarray:
        L, T = self.units.length, self.units.time
        s = np.asarray(obs.state_si, dtype=float)
        p = np.asarray(obs.state[:2], dtype=float)
        if obs.t - self._route_t >= ROUTE_REPLAN_S or self.route is None:
            route = shortest_path(p, self.target, self.walls, ROUTE_CLEARANCE, bounds=(-0.5, 1.5))
            self.route = np.asarray(route, dtype=float).reshape(-1, 2)
            if len(self.route) < 2:
                self.route = np.stack([p, self.target])
            self._route_t = obs.t
        c, sn = math.cos(float(s[2])), math.sin(float(s[2]))
        rot = np.array([[c, sn], [-sn, c]])  # map -> robot frame

        ahead, rest, off = _along(self.route, p, np.asarray(ROUTE_AHEAD) / L)
        self.to_go = (rest + off) * L
        route_xy = ((ahead - p) * L) @ rot.T / ROUTE_AHEAD[-1]
        goal = float(np.hypot(*(self.target - p))) * L

        rays = ray_ranges(s[:2], float(s[2]), self.boxes, self.room) / RAY_RANGE

        peds = np.zeros((N_PEDESTRIANS, 6))
        rows = []
        for b in self.tracks.update(obs.t, obs.bumps):
            centre = np.asarray(b.center, dtype=float) * L
            rel = centre - s[:2]
            gap = float(np.hypot(*rel)) - b.disc_radius * L - self.radius
            vel = np.asarray(b.velocity or (0.0, 0.0), dtype=float) * (L / T)
            rows.append((gap, rel, vel))
        rows.sort(key=lambda r: r[0])
        self.nearest_gap = rows[0][0] if rows else math.inf
        for k, (gap, rel, vel) in enumerate(rows[:N_PEDESTRIANS]):
            peds[k, :2] = np.clip(rot @ rel / RAY_RANGE, -3.0, 3.0)
            peds[k, 2:4] = np.clip(rot @ vel / 1.5, -3.0, 3.0)
            peds[k, 4] = np.clip(gap / RAY_RANGE, -1.0, 3.0)
            peds[k, 5] = 1.0
        out = np.concatenate(
            [
                [s[3] / V_RANGE[1], self.command[0] / V_RANGE[1], self.command[1] / OMEGA_MAX],
                [min(goal, 2 * FAR) / FAR, min(self.to_go, 4 * FAR) / FAR],
                np.clip(route_xy, -2.0, 2.0).ravel(),
                rays,
                peds.ravel(),
            ]
        )
        return out.astype(np.float32)


def file_sha256(path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


@functools.lru_cache(maxsize=4)
def load_policy(path: str, sha256: str):
    """The SB3 PPO model of ``path`` (CPU), loaded once per process; refuses a file whose SHA-256
    does not begin with ``sha256``, or whose spaces are not this module's (a policy trained on
    another observation)."""
    from stable_baselines3 import PPO as SB3PPO

    got = file_sha256(path)
    if not got.startswith(sha256):
        raise ValueError(f"sha256: the policy {path} hashes to {got[:16]}..., not {sha256!r}")
    model = SB3PPO.load(path, device="cpu")
    obs, act = model.observation_space.shape, model.action_space.shape
    if obs != (N_FEATURES,) or act != (2,):
        raise ValueError(
            f"policy: {path} observes {obs} and acts {act}; this observation has {N_FEATURES} numbers and 2 actions"
        )
    return model


def _shipped_sha() -> str | None:
    try:
        return file_sha256(SHIPPED)
    except OSError:
        return None


#: the shipped policy's SHA-256, read once: what :attr:`PPO.version` holds is what ``PPO()`` loads
SHIPPED_SHA = _shipped_sha()


def _version() -> str:
    """``ppo-v1-<hash>`` of the shipped policy's bytes and of the code of this module and of the
    pedestrian tracks (:mod:`nomj.controllers.nav`), without docstrings: a retrained ``ppo-v1.zip`` or a
    changed observation never resumes the old rows (the route's code, :mod:`nomj.problems`, is in
    every row's world digest)."""
    from nomj.controllers import nav
    from nomj.controllers.registry import _code_hash

    code = [_code_hash(Path(m.__file__).read_text()) for m in (sys.modules[__name__], nav)]
    return "ppo-v1-" + hashlib.sha256(" ".join([str(SHIPPED_SHA), *code]).encode()).hexdigest()[:12]


class PPO:
    """The PPO policy as a controller (module docstring).

    Args:
        policy: an SB3 PPO ``.zip`` made by ``nomj train-rl``; default: the shipped ``ppo-v1.zip``.
        sha256: the start (≥ 12 hex digits) of that file's SHA-256, which ``nomj train-rl`` prints;
            required with ``policy``: a row key holds the reference, so the hash in it is what ties
            the rows to the weights (the shipped policy's hash is in :attr:`version`).
        deterministic: act on the policy's mean (True, how it is scored) or sample from it.
    """

    tasks = ("delivery", "maze")
    #: the shipped policy's and the code's hash (:func:`_version`)
    version = _version()

    def __init__(self, policy: str | None = None, sha256: str | None = None, deterministic: bool = True):
        if policy is None:
            if sha256 is not None:
                raise ValueError("sha256: give it with policy= (the shipped policy's hash is the controller's version)")
            if SHIPPED_SHA is None:
                raise ValueError(
                    f"policy: the shipped {SHIPPED.name} is missing; train one (nomj train-rl) and give policy="
                )
            policy, sha256 = str(SHIPPED), SHIPPED_SHA  # the bytes this process's version was made of
        else:
            if not isinstance(policy, str):
                raise ValueError(f"policy: give a file name, got {policy!r}")
            # relative to where the user ran nomj (a Ray worker runs elsewhere: NOMJ_WORKDIR), as module references are
            path = Path(policy)
            policy = str(path if path.is_absolute() else Path(os.environ.get("NOMJ_WORKDIR") or os.getcwd()) / path)
            if not Path(policy).is_file():
                raise ValueError(f"policy: no such file {str(path)!r}")
            if not (isinstance(sha256, str) and len(sha256) >= 12 and all(c in "0123456789abcdef" for c in sha256)):
                raise ValueError(
                    f"sha256: give the first 12+ hex digits of the policy's SHA-256 (nomj train-rl prints it), got {sha256!r}"
                )
        if not isinstance(deterministic, bool):
            raise ValueError(f"deterministic: must be True or False, got {deterministic!r}")
        self.model = load_policy(str(policy), sha256)
        self.deterministic = deterministic
        self.frame = RobotFrame()

    def reset(self, info: TaskInfo) -> None:
        self.frame.reset(info)
        self.robot = info.robot
        self._decided = -math.inf
        self._wheels = np.zeros(2)
        if not self.deterministic:  # SB3 samples from torch's generator: the episode's seed makes it repeatable
            import torch

            torch.manual_seed(info.seed)

    def act(self, obs: Observation) -> Action:
        # a decision every DECISION_S of simulated time, as in training (by the clock, not by calls: with
        # compute charged, calls come at the pace the controller's own compute allows)
        if obs.t - self._decided >= DECISION_S - 1e-9:
            x = self.frame.features(obs)
            a, _ = self.model.predict(x, deterministic=self.deterministic)
            v, omega = action_to_command(a)
            self.frame.commanded(v, omega)
            self._wheels = self.robot.wheel_speeds(v, omega)
            self._decided = obs.t
        return Action(wheel_speeds=np.array(self._wheels), clip=True)
