"""Physics parameters of a run, applied to ``MjModel`` arrays without rebuilding the model."""

from __future__ import annotations

from nomj.config import documented

import math
from dataclasses import dataclass, fields





@dataclass(frozen=True)
class PhysicsParams:
    """What the world does differently from the model the plan was made for.

    Nominal values reproduce ``scenes/robot.xml``. Each field is applied by :meth:`apply` to the
    model arrays it names (from the scene's stored nominal copies, so applying twice is safe).
    """

    floor_friction: float = documented(1.0, "sliding friction of floor and wheels (geom_friction[:, 0] of both)")
    mass_scale: float = documented(1.0, "robot body masses and inertias times this (body_mass, body_inertia)")
    wheel_radius_error: float = documented(0.0, "true wheel radius = nominal x (1 + error); the tracker keeps the nominal one (geom_size)")
    actuator_gain: float = documented(1.0, "wheel servo gain kv times this (actuator_gainprm, actuator_biasprm)")
    force_limit: float = documented(4.0, "wheel torque limit, N·m (actuator_forcerange)")
    latency_steps: int = documented(0, "control latency: commands act this many control steps late")
    control_noise: float = documented(0.0, "std of Gaussian noise on wheel speed commands, rad/s")
    state_noise: float = documented(0.0, "std of Gaussian noise on the measured position (m) and heading (rad)")
    timestep: float = documented(0.005, "physics timestep, s (opt.timestep)")

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"{f.name}: must be a finite number, got {v!r}")
        positive = ("mass_scale", "actuator_gain", "force_limit", "timestep")
        for name in positive:
            if getattr(self, name) <= 0:
                raise ValueError(f"{name}: must be > 0, got {getattr(self, name)!r}")
        for name in ("floor_friction", "control_noise", "state_noise"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name}: must be >= 0, got {getattr(self, name)!r}")
        if not isinstance(self.latency_steps, int) or self.latency_steps < 0:
            raise ValueError(f"latency_steps: must be a non-negative integer, got {self.latency_steps!r}")
        if not -0.5 < self.wheel_radius_error < 0.5:
            raise ValueError(f"wheel_radius_error: must lie in (-0.5, 0.5), got {self.wheel_radius_error!r}")

    def apply(self, scene) -> None:
        """Write these parameters into ``scene.model`` (from the nominal copies)."""
        m, nom = scene.model, scene.nominal
        m.geom_friction[:] = nom["geom_friction"]
        floor = scene._floor
        for g in (floor, *scene.wheel_geoms):
            m.geom_friction[g, 0] = self.floor_friction
        robot_bodies = [b for b in range(m.nbody) if m.body_rootid[b] == scene.robot_body]
        m.body_mass[:] = nom["body_mass"]
        m.body_inertia[:] = nom["body_inertia"]
        m.body_mass[robot_bodies] *= self.mass_scale
        m.body_inertia[robot_bodies] *= self.mass_scale
        m.geom_size[:] = nom["geom_size"]
        for g in scene.wheel_geoms:
            m.geom_size[g, 0] *= 1.0 + self.wheel_radius_error
        m.actuator_gainprm[:] = nom["actuator_gainprm"]
        m.actuator_biasprm[:] = nom["actuator_biasprm"]
        for a in scene.wheel_actuators:
            m.actuator_gainprm[a, 0] *= self.actuator_gain
            m.actuator_biasprm[a, 2] *= self.actuator_gain
            m.actuator_forcerange[a] = (-self.force_limit, self.force_limit)
        m.opt.timestep = self.timestep


NOMINAL = PhysicsParams()
