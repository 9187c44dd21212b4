"""Gymnasium API: the MuJoCo delivery task with distance-limited sensing, on nomj's one step loop.

Ids (``gymnasium.make("nomj.envs:ID")``, or ``import nomj.envs`` first):

=====================  ====================  ===============================================
id                     family (default)      interface
=====================  ====================  ===============================================
``nomj/Delivery-v4``   delivery-onpath-v2    ``Dict`` observation, wheel-speed actions
``nomj/Delivery-v3``   delivery-onpath-v2    ``Box`` observation, ``(u, a)`` actions
``nomj/Delivery-v2``   delivery-onpath-v1    as v3
``nomj/Delivery-v1``   delivery-v1           as v3 (the paper's open floor)
=====================  ====================  ===============================================

The scenario is an :class:`~nomj.eval.episode.runner.EpisodeSpec`, the same spec as ``nomj episode``
and ``nomj eval``: ``gymnasium.make(id, spec=EpisodeSpec(...))`` or keyword overrides of its
fields (``sensing="lidar"``, ``pedestrian_speed=0.25``, ``physics=PhysicsParams(floor_friction=0.5)``,
``disturbances=Disturbances(observation_delay=2)``, ``max_time=60`` ...). The id's family is a
default only: a spec's family wins, and a spec together with a different ``family=`` is refused.
Physics, disturbances, sensing, terminations and the **time limit** are those of ``nomj eval``
(``max(95 s, 1.5 T* + 20 s)``, T* the full-information NLP's optimum, unless ``max_time`` is set;
T* is cached in ``$NOMJ_CACHE``), so one controller gives the same episode here and there.

* ``reset(seed=s)`` samples the task of seed s (an ``int`` ≥ 0; without one, a seed drawn from the
  env's RNG). ``info["task_info"]`` is the :class:`nomj.api.TaskInfo` a controller gets at reset.
* ``step(action)``:

  - v4 (``action="wheels"``): the two wheel speeds, rad/s, in ``±RobotLimits.wheel_speed_max``
    (40 rad/s, the servos' range) — exactly a controller's :class:`nomj.api.Action`;
  - v1–v3 (``action="unicycle"``): ``(u, a)``, the unicycle's steering rate and acceleration in
    paper units, bounded by what the robot can do (turn rate 18.8 rad/s, acceleration 12.7 m/s²:
    :class:`~nomj.api.RobotLimits`); the commanded speed integrates ``a`` and the differential-drive
    inverse kinematics turns ``(v, u)`` into wheel speeds.

  ``info["observation"]`` is the :class:`nomj.api.Observation` a controller would get, so a
  controller runs through the env as ``ctrl.act(info["observation"]).wheel_speeds``.
* observation, v4: a ``Dict`` (paper units, float64):

  ================== =============== ==================================================
  key                shape           meaning
  ================== =============== ==================================================
  ``t``              (1,)            simulated time, s
  ``state``          (4,)            measured (x, y, φ, v); noise and delay of the scenario apply
  ``target``         (4,)            the target pose
  ``walls``          (W, 4)          the known walls ``[x_left, x_right, y_bottom, y_top]``
  ``wall_mask``      (W,)            1 for a wall, 0 for padding
  ``pedestrians``    (P, 3)          sensed pedestrians ``[c_x, c_y, disc radius]`` (nearest first)
  ``pedestrian_mask`` (P,)           1 for a sensed pedestrian, 0 for padding
  ================== =============== ==================================================

  ``W`` = :data:`MAX_WALLS`, ``P`` = :data:`MAX_SENSED` (more sensed pedestrians than that: the
  nearest ``P``; ``info["dropped_pedestrians"]`` counts the rest).
* observation, v1–v3: the ``Box`` of before (``8 + 3·max_bumps`` entries: state, target, and per
  pedestrian slot ``c_x, c_y, visible``).
* reward: the negative increment of the planner family's delivery cost on the robot's view of the
  task (``-(w1|u|² + w2 B(x) + w4) Δt``, and ``-w3‖x − x_T‖`` when the episode ends), so that the
  return of an episode is ``-J``; with ``reward="none"``, 0.0 (a wrapper's own shaping).
* ``terminated`` at the target, on a collision, on leaving the room, a fault or a non-finite state;
  ``truncated`` at the time limit. The last ``info["episode"]`` holds the metrics ``nomj eval``
  reports (success, termination, time to goal, T*, score, path length, min clearance, interaction,
  first detection, ...). ``step`` after the end raises until ``reset``; a non-finite or misshapen
  action raises ``ValueError``; wheel speeds saturate at the servo range.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import numbers

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces

ENV_IDS = {
    "nomj/Delivery-v1": ("delivery-v1", "unicycle"),
    "nomj/Delivery-v2": ("delivery-onpath-v1", "unicycle"),
    "nomj/Delivery-v3": ("delivery-onpath-v2", "unicycle"),
    "nomj/Delivery-v4": ("delivery-onpath-v2", "wheels"),
}
V_MAX = 6.4  # paper units: 40 rad/s x 0.08 m = 3.2 m/s
#: v4 observation: padded rows of walls and of sensed pedestrians
MAX_WALLS, MAX_SENSED = 16, 16
ACTIONS = ("wheels", "unicycle")
#: ``reward=``: the family's cost (module docstring), or none (0.0 every step) for a wrapper that
#: shapes its own (:class:`nomj.rl.RobotFrameEnv`; the cost's barrier is a sixth of a step's time)
REWARDS = ("cost", "none")


class DeliveryEnv(gym.Env):
    """See the module docstring."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(
        self,
        spec=None,
        render_mode: str | None = None,
        action: str = "wheels",
        u_max: float | None = None,
        a_max: float | None = None,
        default_family: str = "delivery-onpath-v2",
        reward: str = "cost",
        **overrides,
    ):
        from nomj.api import robot_limits
        from nomj.eval.episode.spec import EpisodeSpec, scenario_of
        from nomj.problems import make
        from nomj.units import DEFAULT_UNITS

        if action not in ACTIONS:
            raise ValueError(f"action: must be one of {', '.join(ACTIONS)}, got {action!r}")
        if reward not in REWARDS:
            raise ValueError(f"reward: must be one of {', '.join(REWARDS)}, got {reward!r}")
        self.reward_kind = reward
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode: must be None or 'rgb_array', got {render_mode!r}")
        self.units, self.robot = DEFAULT_UNITS, robot_limits()
        # the robot's own limits, in paper units: turn rate x time, acceleration x time² / length
        u_top = self.robot.turn_rate_max * self.units.time
        a_top = self.robot.accel_max * self.units.time**2 / self.units.length
        u_max = u_top if u_max is None else u_max
        a_max = a_top if a_max is None else a_max
        for name, v in (("u_max", u_max), ("a_max", a_max)):
            if isinstance(v, bool) or not (isinstance(v, numbers.Real) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name}: must be a finite number > 0, got {v!r}")
        if isinstance(spec, dict):
            spec = EpisodeSpec.from_dict({"video": False, **spec})
        if spec is None:
            spec = EpisodeSpec(**{"family": default_family, "video": False, **overrides})
        else:
            if not isinstance(spec, EpisodeSpec):
                raise ValueError(f"spec: must be an EpisodeSpec or a dict, got {type(spec).__name__}")
            if "family" in overrides and overrides["family"] != spec.family:
                raise ValueError(
                    f"family: the spec says {spec.family!r} and family= says {overrides['family']!r}; give one"
                )
            spec = dataclasses.replace(spec, **overrides) if overrides else spec
        spec.validate()
        if spec.compute != "free":
            raise ValueError(
                "compute: in the Gym env your code runs the loop; measured compute applies to nomj's runner "
                "(nomj episode / eval / stress / leaderboard)"
            )
        self.scenario = spec
        self.problem = make(spec.family)
        if not self.problem.free_time:
            raise ValueError(f"family: the env runs the free-time delivery families, not {spec.family!r}")
        self.cost_problem = make(scenario_of(spec).planner_id)
        self.action_type = action
        self.render_mode = render_mode
        self.max_bumps = self.problem.config.max_bumps
        if action == "wheels":
            w = self.robot.wheel_speed_max
            self.action_space = spaces.Box(-w, w, (2,), np.float64)
        else:
            self.action_space = spaces.Box(np.array([-u_max, -a_max]), np.array([u_max, a_max]), dtype=np.float64)
        if action == "wheels":
            box = lambda shape, lo=-np.inf, hi=np.inf: spaces.Box(lo, hi, shape, np.float64)  # noqa: E731
            self.observation_space = spaces.Dict(
                {
                    "t": box((1,), 0.0),
                    "state": box((4,)),
                    "target": box((4,)),
                    "walls": box((MAX_WALLS, 4)),
                    "wall_mask": box((MAX_WALLS,), 0.0, 1.0),
                    "pedestrians": box((MAX_SENSED, 3)),
                    "pedestrian_mask": box((MAX_SENSED,), 0.0, 1.0),
                }
            )
        else:
            pose_lo, pose_hi = [-0.5, -0.5, -math.pi, -V_MAX], [1.5, 1.5, math.pi, V_MAX]
            low = np.array(pose_lo * 2 + [-0.5, -0.5, 0.0] * self.max_bumps, np.float32)
            high = np.array(pose_hi * 2 + [1.5, 1.5, 1.0] * self.max_bumps, np.float32)
            self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self._renderer = None
        self.scene = None

    # ---------------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        from nomj.eval.episode.limits import cached_time_limit
        from nomj.eval.episode.runner import build_world
        from nomj.eval.episode.spec import planning_view, scenario_of
        from nomj.sim.simulation import Simulation

        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0):
            raise ValueError(f"seed: must be an integer >= 0 or None, got {seed!r}")
        if options:
            raise ValueError(f"options: the env takes none, got {sorted(options)}")
        super().reset(seed=None if seed is None else int(seed))
        spec = self.scenario
        task_seed = int(seed) if seed is not None else int(self.np_random.integers(2**31))
        spec = dataclasses.replace(spec, seed=task_seed)
        self.task = scenario_of(spec).task
        self.view = planning_view(spec)(self.task)
        self.env_t = self.cost_problem.tensors([self.view], dtype=torch.float64)
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        self.max_time, self.t_ref = cached_time_limit(spec, self.problem, self.task)
        world = build_world(scenario_of(spec), self.max_time, controller_calls=False)
        self.scene = world.scene
        self.sim = Simulation(
            self.scene, spec.physics, spec.disturbances, world.config, world.sensor, world.pedestrian_motion
        )
        self.v_cmd = 0.0
        self.slots = np.zeros((self.max_bumps, 3))
        self._state = np.asarray(self.task.x0, dtype=float)  # until the first observation
        self._obs = self.sim.reset()
        self._done = False
        info = self._info()
        # the agent's own copy: the env scores from its task and the simulation, never from what it handed out
        info["task_info"] = copy.deepcopy(world.task_info)
        return self._observe(), info

    def _observe(self):
        obs = self._obs
        if obs is not None:  # a copy: the agent may write into the observation it is handed
            self._state = np.array(obs.state, dtype=float)
        if self.action_type == "wheels":
            return self._observe_dict(obs)
        if obs is not None:
            self.slots[:, 2] = 0.0
            for b in obs.bumps:
                c = np.asarray(b.center, dtype=float)
                known = [k for k in range(self.max_bumps) if self.slots[k].any()]
                d = [np.hypot(*(self.slots[k, :2] - c)) for k in known]
                if d and min(d) < 0.1:
                    k = known[int(np.argmin(d))]
                else:
                    free = [k for k in range(self.max_bumps) if not self.slots[k].any()]
                    if not free:
                        continue
                    k = free[0]
                self.slots[k] = (c[0], c[1], 1.0)
        out = np.concatenate([self._state, np.asarray(self.task.target), self.slots.ravel()])
        out[[2, 6]] = (out[[2, 6]] + math.pi) % (2 * math.pi) - math.pi
        return np.clip(out, self.observation_space.low, self.observation_space.high).astype(np.float32)

    def _observe_dict(self, obs):
        walls = np.zeros((MAX_WALLS, 4))
        wall_mask = np.zeros(MAX_WALLS)
        for i, w in enumerate(self.task.walls[:MAX_WALLS]):
            walls[i], wall_mask[i] = w.as_tuple(), 1.0
        peds = np.zeros((MAX_SENSED, 3))
        ped_mask = np.zeros(MAX_SENSED)
        self._dropped = 0
        if obs is not None:
            x = np.asarray(obs.state[:2])
            sensed = sorted(obs.bumps, key=lambda b: float(np.hypot(*(np.asarray(b.center) - x))))
            self._dropped = max(0, len(sensed) - MAX_SENSED)
            for k, b in enumerate(sensed[:MAX_SENSED]):
                peds[k], ped_mask[k] = (b.center[0], b.center[1], b.disc_radius), 1.0
        return {
            "t": np.array([float(self.sim.data.time)]),
            "state": np.array(self._state, dtype=float),
            "target": np.asarray(self.task.target, dtype=float),
            "walls": walls,
            "wall_mask": wall_mask,
            "pedestrians": peds,
            "pedestrian_mask": ped_mask,
        }

    def _info(self):
        s = self._state  # the last observed state (set by every _observe)
        info = {
            "success": self.sim.termination == "goal",
            "termination": self.sim.termination,
            "collision_with": self.sim.collision_with,
            "collision_fault": self.sim.collision_fault,
            "distance": math.hypot(s[0] - self.task.target[0], s[1] - self.task.target[1]),
            "time": float(self.sim.data.time),
            "observation": self._obs,
        }
        if getattr(self, "_dropped", 0):
            info["dropped_pedestrians"] = self._dropped
        return info

    def step(self, action):
        from nomj.eval.episode.limits import route_time, score, t_star_ratio
        from nomj.problems.ops import TorchOps
        from nomj.sim.tracking import diff_drive_ik

        if self.scene is None or getattr(self, "_done", True):
            raise RuntimeError("step: the episode has ended (or was never started); call reset() first")
        try:
            a = np.asarray(action, dtype=float)
        except (TypeError, ValueError):
            a = np.full(1, np.nan)
        what = "wheel speeds, rad/s" if self.action_type == "wheels" else "steering rate, acceleration"
        if a.shape != (2,) or not np.all(np.isfinite(a)):
            raise ValueError(f"action: must be 2 finite numbers ({what}), got {action!r}")
        a = np.clip(a, self.action_space.low, self.action_space.high)
        dt_paper = float(self.units.to_paper_time(self.sim.control_dt))
        x_before = torch.as_tensor(np.asarray(self._state)[None, None], dtype=torch.float64)
        if self.action_type == "wheels":
            wheels = a
            r, h = self.robot.wheel_radius_m, self.robot.half_track_m
            v = 0.5 * r * (a[0] + a[1]) / self.units.speed  # paper units
            u = (r * (a[1] - a[0]) / (2 * h)) * self.units.time
            acc = (v - self.v_cmd) / dt_paper
            self.v_cmd = v
            effort = u * u + acc * acc
        else:
            self.v_cmd = float(np.clip(self.v_cmd + a[1] * dt_paper, -V_MAX, V_MAX))
            wheels = diff_drive_ik(self.v_cmd * self.units.speed, a[0] / self.units.time)
            effort = float(a @ a)
        self._obs = self.sim.step(wheels, clip=True)
        obs = self._observe()
        c = self.cost_problem.config
        reward = 0.0
        if self.reward_kind == "cost":
            t_before = torch.tensor([[float(self.units.to_paper_time(self.sim.data.time - self.sim.control_dt))]])
            B = float(self.cost_problem.barrier(t_before.double(), x_before, self.env_t, TorchOps)[0, 0])
            reward = -(c.w1 * effort + c.w2 * B + c.w4) * dt_paper
        end = self.sim.termination
        truncated = end == "timeout"
        terminated = end is not None and not truncated
        info = self._info()
        if end is not None:
            self._done = True
            true_state = np.asarray(self.sim.records[-1]["state"])
            err = true_state - np.asarray(self.task.target)
            if self.reward_kind == "cost":
                reward -= c.w3 * math.sqrt(float(err @ err) + c.norm_eps**2)
            m = self.sim.metrics()
            t_route = route_time(self.task)
            m.update(
                reference_time_s=self.t_ref,
                max_time_s=self.max_time,
                route_time_s=t_route,
                score=score(m["success"], m["time_to_goal_s"], t_route),
                t_star_ratio=t_star_ratio(m["success"], m["time_to_goal_s"], self.t_ref),
                n_pedestrians=len(self.task.bumps),
            )
            info["episode"] = m
        return obs, float(reward), terminated, truncated, info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        from nomj.render import EpisodeRenderer

        if self._renderer is None:
            self._renderer = EpisodeRenderer(self.scene, 640, 480)
        path = [np.asarray(r["qpos"][:2]) for r in self.sim.records]
        return self._renderer.frame(
            self.sim.data.qpos,
            path_xy=path,
            target_xy=np.asarray(self.task.target[:2]) * self.units.length,
            sensing_radius=self.scenario.sensing_radius * self.units.length,
        )

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def register() -> None:
    """Register the ids of :data:`ENV_IDS` with gymnasium (idempotent). No step limit: the
    episode's own time limit (``nomj eval``'s) truncates it."""
    for env_id, (family, action) in ENV_IDS.items():
        if env_id not in gym.registry:
            gym.register(
                id=env_id,
                entry_point="nomj.envs:DeliveryEnv",
                max_episode_steps=None,
                kwargs={"default_family": family, "action": action},
            )


register()
