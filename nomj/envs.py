"""Gymnasium API: ``nomj/Delivery-v1``, the MuJoCo delivery task with distance-limited sensing.

Use ``gymnasium.make("nomj.envs:nomj/Delivery-v1")`` (gymnasium imports this module, which
registers the id), or ``import nomj.envs`` and then ``gymnasium.make("nomj/Delivery-v1")``.

* ``reset(seed=s)`` samples the ``delivery-v1`` task of seed s (walls of Appendix D, up to two
  pedestrians), builds the MuJoCo world and places the robot at the start.
* ``step(action)``: ``action = (u, a)``, the unicycle's steering rate and acceleration in paper
  units. The commanded speed integrates ``a``; ``(v, u)`` are turned into wheel speeds by the
  differential-drive inverse kinematics; MuJoCo advances one control period (0.05 s).
* observation (float32, 14): robot state ``(x, y, φ, v)``, target ``(x, y, φ, v)``, then per
  pedestrian slot ``(c_x, c_y, visible)``; a slot is zero until its pedestrian is within
  ``‖c − x‖∞ ≤ R`` (the paper's sensing rule), and keeps the last seen position afterwards.
* reward: the negative increment of the delivery cost functional on the robot's view of the task
  (``delivery-robot-v2``: ``-(w1|u|² + w2 B(x) + w4) Δt``, and ``-w3‖x − x_T‖`` when the episode
  ends), so that the return of an episode is ``-J``.
* ``terminated`` at the target (``info["success"] = True``) or on a collision; ``truncated`` at
  the time limit.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces

ENV_ID = "nomj/Delivery-v1"


class DeliveryEnv(gym.Env):
    """See the module docstring."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(self, sensing_radius: float = 0.15, max_time: float = 90.0, control_dt: float = 0.05,
                 goal_tolerance: float = 0.03, u_max: float = 10.0, a_max: float = 10.0,
                 render_mode: str | None = None):
        from nomj.problems import make
        from nomj.units import DEFAULT_UNITS

        self.problem = make("delivery-v1")
        self.cost_problem = make("delivery-robot-v2")
        self.units = DEFAULT_UNITS
        self.sensing_radius, self.max_time, self.control_dt = sensing_radius, max_time, control_dt
        self.goal_tolerance, self.render_mode = goal_tolerance, render_mode
        self.max_bumps = self.problem.config.max_bumps
        self.action_space = spaces.Box(np.array([-u_max, -a_max], np.float32), np.array([u_max, a_max], np.float32))
        n = 8 + 3 * self.max_bumps
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(n,), dtype=np.float32)
        self._renderer = None
        self.scene = None

    # ---------------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        import mujoco

        from nomj.sim.physics import NOMINAL
        from nomj.sim.scene import build_scene, robot_view
        from nomj.sim.sensing import RadiusSensor

        self.task = self.problem.sample(self.np_random)
        self.view = robot_view(self.task)
        self.env_t = self.cost_problem.tensors([self.view], dtype=torch.float64)
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        self.scene = build_scene(self.task, self.units)
        NOMINAL.apply(self.scene)
        self.data = mujoco.MjData(self.scene.model)
        mujoco.mj_forward(self.scene.model, self.data)
        self.sensor = RadiusSensor(self.sensing_radius)
        self.substeps = max(1, round(self.control_dt / self.scene.model.opt.timestep))
        self.v_cmd = 0.0
        self.seen = np.zeros((self.max_bumps, 3))
        self.path = []
        return self._observe(), self._info(False, None)

    def _state_si(self):
        from nomj.sim.episode import robot_state
        return robot_state(self.scene, self.data)

    def _observe(self):
        s_si = self._state_si()
        state = self.units.state_to_paper(s_si)
        visible, det = self.sensor(self.scene, self.data, s_si)
        self.seen[:, 2] = 0.0
        for j in det["visible"]:
            c = self.data.mocap_pos[self.scene.pedestrian_mocap[j], :2] / self.units.length
            self.seen[j] = (c[0], c[1], 1.0)
        self._state = state
        return np.concatenate([state, np.asarray(self.task.target), self.seen.ravel()]).astype(np.float32)

    def _info(self, success, collision_with):
        d = math.hypot(self._state_or_x0()[0] - self.task.target[0], self._state_or_x0()[1] - self.task.target[1])
        return {"success": bool(success), "collision_with": collision_with, "distance": d,
                "time": float(self.data.time)}

    def _state_or_x0(self):
        return getattr(self, "_state", np.asarray(self.task.x0))

    def step(self, action):
        import mujoco

        from nomj.problems.ops import TorchOps
        from nomj.sim.episode import robot_contacts
        from nomj.sim.tracking import diff_drive_ik

        a = np.clip(np.asarray(action, dtype=float), self.action_space.low, self.action_space.high)
        dt_paper = float(self.units.to_paper_time(self.control_dt))
        self.v_cmd += a[1] * dt_paper
        omega = a[0] / self.units.time
        wheels = diff_drive_ik(self.v_cmd * self.units.speed, omega)
        self.data.ctrl[list(self.scene.wheel_actuators)] = wheels
        x_before = torch.as_tensor(self._state[None, None], dtype=torch.float64)
        mujoco.mj_step(self.scene.model, self.data, nstep=self.substeps)
        obs = self._observe()
        c = self.cost_problem.config
        B = float(self.cost_problem.barrier(0.0, x_before, self.env_t, TorchOps)[0, 0])
        reward = -(c.w1 * float(a @ a) + c.w2 * B + c.w4) * dt_paper
        contacts = robot_contacts(self.scene, self.data)
        dist = math.hypot(self._state[0] - self.task.target[0], self._state[1] - self.task.target[1])
        success = dist <= self.goal_tolerance
        collision = contacts[0][1] if contacts else None
        terminated = bool(success or collision)
        truncated = bool(not terminated and self.data.time >= self.max_time)
        if terminated or truncated:
            err = self._state - np.asarray(self.task.target)
            reward -= c.w3 * math.sqrt(float(err @ err) + c.norm_eps ** 2)
        self.path.append(self.data.qpos[:2].copy())
        return obs, float(reward), terminated, truncated, self._info(success, collision)

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        from nomj.render import EpisodeRenderer
        if self._renderer is None:
            self._renderer = EpisodeRenderer(self.scene, 640, 480)
        return self._renderer.frame(self.data.qpos, path_xy=self.path,
                                    target_xy=np.asarray(self.task.target[:2]) * self.units.length,
                                    sensing_radius=self.sensing_radius * self.units.length)

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def register() -> None:
    """Register ``nomj/Delivery-v1`` with gymnasium (idempotent)."""
    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point="nomj.envs:DeliveryEnv", max_episode_steps=1800)


register()
