"""Gymnasium API: the MuJoCo delivery task with distance-limited sensing, on nomj's one step loop.

Three ids: ``nomj/Delivery-v1`` (the ``delivery-v1`` family: Appendix D's walls, no room, the
paper's pedestrian placement), ``nomj/Delivery-v2`` (``delivery-onpath-v1``: the room, one or
two pedestrians on the way) and ``nomj/Delivery-v3`` (``delivery-onpath-v2``: the same tasks,
the cost with w3 = 1000 and its planner ``delivery-robot-v4``). Use
``gymnasium.make("nomj.envs:nomj/Delivery-v3")`` (gymnasium imports this module, which
registers the ids), or ``import nomj.envs`` first.

The scenario is an :class:`~nomj.eval.episodes.EpisodeSpec`, the same spec as ``nomj episode``
and ``nomj stress``: ``gymnasium.make(id, spec=...)`` or keyword overrides of its fields
(``sensing="lidar"``, ``physics=PhysicsParams(floor_friction=0.5)``,
``disturbances=Disturbances(observation_delay=2)``, ``pedestrian_speed=0.05`` ...). Physics,
disturbances, sensing and terminations are those of :class:`~nomj.sim.episode.Simulation`, the
loop that ``run_episode`` drives.

* ``reset(seed=s)`` samples the task of seed s (without a seed: one drawn from the env's RNG),
  builds the MuJoCo world, applies the physics and places the robot at the start.
* ``step(action)``: ``action = (u, a)``, the unicycle's steering rate and acceleration in paper
  units. The commanded speed integrates ``a``; ``(v, u)`` become wheel speeds by the
  differential-drive inverse kinematics; the loop advances one control period (0.05 s).
* observation: a ``Box`` of float32, ``8 + 3·max_bumps`` entries with finite bounds (values are
  clipped into them; headings wrapped to [-π, π]):

  ======  ==================  =============  ==================================================
  index   entry               bounds         meaning
  ======  ==================  =============  ==================================================
  0, 1    x, y                [-0.5, 1.5]    measured robot position, paper units (the room is
                                             the unit square); state noise and observation delay
                                             of the scenario apply
  2       φ                   [-π, π]        measured heading
  3       v                   [-V, V]        measured forward speed, paper units (V = 6.4, the
                                             wheels' top speed, 3.2 m/s)
  4–7     target x, y, φ, v   as 0–3         the target pose
  8+3k    c_x, c_y of slot k  [-0.5, 1.5]    a detected pedestrian: a detection takes the slot
                                             of the track it continues (within 1 m of its last
                                             position) or the first free one; a slot keeps its
                                             last position out of sight, zero until first seen
  10+3k   visible             [0, 1]         1 while slot k's pedestrian is detected
  ======  ==================  =============  ==================================================
* reward: the negative increment of the planner family's delivery cost on the robot's view of
  the task (``-(w1|u|² + w2 B(x) + w4) Δt``, and ``-w3‖x − x_T‖`` when the episode ends), so that
  the return of an episode is ``-J``.
* ``terminated`` at the target (``info["success"] = True``), on a collision, on leaving the room
  or on a non-finite state; ``truncated`` at the time limit (``spec.max_time``, 90 s when 0: the
  env solves no reference NLP). ``step`` after either raises until ``reset``; a non-finite or
  misshapen action raises ``ValueError``; wheel speeds saturate at the servo range.
"""

from __future__ import annotations

import dataclasses
import math

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces

ENV_IDS = {
    "nomj/Delivery-v1": "delivery-v1",
    "nomj/Delivery-v2": "delivery-onpath-v1",
    "nomj/Delivery-v3": "delivery-onpath-v2",
}
ENV_ID = "nomj/Delivery-v1"
V_MAX = 6.4  # paper units: 40 rad/s x 0.08 m = 3.2 m/s


class DeliveryEnv(gym.Env):
    """See the module docstring."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(
        self, spec=None, u_max: float = 10.0, a_max: float = 10.0, render_mode: str | None = None, **overrides
    ):
        from nomj.eval.episodes import EpisodeSpec, planner_family
        from nomj.problems import make
        from nomj.units import DEFAULT_UNITS

        for name, v in (("u_max", u_max), ("a_max", a_max)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name}: must be a finite number > 0, got {v!r}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode: must be None or 'rgb_array', got {render_mode!r}")
        if spec is None:
            spec = EpisodeSpec(**{"family": "delivery-v1", "video": False, **overrides})
        elif isinstance(spec, dict):
            spec = EpisodeSpec.from_dict({**spec, **overrides})
        elif overrides:
            spec = dataclasses.replace(spec, **overrides)
        spec.validate()
        self.scenario = spec
        self.problem = make(spec.family)
        if not self.problem.free_time:
            raise ValueError(f"family: the env runs the free-time delivery families, not {spec.family!r}")
        self.cost_problem = make(planner_family(spec))
        self.units = DEFAULT_UNITS
        self.max_time = spec.max_time or 90.0
        self.render_mode = render_mode
        self.max_bumps = self.problem.config.max_bumps
        self.action_space = spaces.Box(np.array([-u_max, -a_max], np.float32), np.array([u_max, a_max], np.float32))
        pose_lo, pose_hi = [-0.5, -0.5, -math.pi, -V_MAX], [1.5, 1.5, math.pi, V_MAX]
        low = np.array(pose_lo * 2 + [-0.5, -0.5, 0.0] * self.max_bumps, np.float32)
        high = np.array(pose_hi * 2 + [1.5, 1.5, 1.0] * self.max_bumps, np.float32)
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self._renderer = None
        self.scene = None

    # ---------------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        from nomj.eval.episodes import make_sensor, pedestrian_motion, planning_view, sample_task
        from nomj.sim.episode import EpisodeConfig, Simulation
        from nomj.sim.scene import SceneOptions, build_scene

        spec = self.scenario
        task_seed = int(seed) if seed is not None else int(self.np_random.integers(2**31))
        spec = dataclasses.replace(spec, seed=task_seed)
        _, self.task = sample_task(spec)
        self.view = planning_view(spec)(self.task)
        self.env_t = self.cost_problem.tensors([self.view], dtype=torch.float64)
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        options_ = SceneOptions(
            lidar_rays=spec.lidar_rays if spec.sensing == "lidar" else 0,
            lidar_range=spec.sensing_radius * self.units.length,
        )
        self.scene = build_scene(self.task, self.units, options_)
        config = EpisodeConfig(
            control_dt=spec.control_dt, max_time=self.max_time, goal_tolerance=spec.goal_tolerance, seed=task_seed
        )
        self.sim = Simulation(
            self.scene,
            spec.physics,
            spec.disturbances,
            config,
            make_sensor(spec),
            pedestrian_motion(self.task, self.units),
        )
        self.v_cmd = 0.0
        self.slots = np.zeros((self.max_bumps, 3))
        self._state = np.asarray(self.task.x0, dtype=float)  # until the first observation
        self._obs = self.sim.reset()
        self._done = False
        return self._observe(), self._info()

    def _observe(self):
        obs = self._obs
        if obs is not None:
            self._state = np.asarray(obs.state, dtype=float)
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

    def _info(self):
        s = self._state  # the last observed state (set by every _observe)
        return {
            "success": self.sim.termination == "goal",
            "termination": self.sim.termination,
            "collision_with": self.sim.collision_with,
            "distance": math.hypot(s[0] - self.task.target[0], s[1] - self.task.target[1]),
            "time": float(self.sim.data.time),
        }

    def step(self, action):
        from nomj.problems.ops import TorchOps
        from nomj.sim.tracking import diff_drive_ik

        if self.scene is None or getattr(self, "_done", True):
            raise RuntimeError("step: the episode has ended (or was never started); call reset() first")
        a = np.asarray(action, dtype=float)
        if a.shape != (2,) or not np.all(np.isfinite(a)):
            raise ValueError(f"action: must be 2 finite numbers (steering rate, acceleration), got {action!r}")
        a = np.clip(a, self.action_space.low, self.action_space.high)
        dt_paper = float(self.units.to_paper_time(self.sim.control_dt))
        self.v_cmd = float(np.clip(self.v_cmd + a[1] * dt_paper, -V_MAX, V_MAX))
        wheels = diff_drive_ik(self.v_cmd * self.units.speed, a[0] / self.units.time)
        x_before = torch.as_tensor(np.asarray(self._state)[None, None], dtype=torch.float64)
        self._obs = self.sim.step(wheels, clip=True)
        obs = self._observe()
        c = self.cost_problem.config
        B = float(self.cost_problem.barrier(0.0, x_before, self.env_t, TorchOps)[0, 0])
        reward = -(c.w1 * float(a @ a) + c.w2 * B + c.w4) * dt_paper
        end = self.sim.termination
        truncated = end == "timeout"
        terminated = end is not None and not truncated
        if end is not None:
            self._done = True
            true_state = np.asarray(self.sim.records[-1]["state"])
            err = true_state - np.asarray(self.task.target)
            reward -= c.w3 * math.sqrt(float(err @ err) + c.norm_eps**2)
        return obs, float(reward), terminated, truncated, self._info()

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
    """Register the ids of :data:`ENV_IDS` with gymnasium (idempotent)."""
    for env_id, family in ENV_IDS.items():
        if env_id not in gym.registry:
            gym.register(
                id=env_id, entry_point="nomj.envs:DeliveryEnv", max_episode_steps=1800, kwargs={"family": family}
            )


register()
