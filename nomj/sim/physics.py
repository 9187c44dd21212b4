"""What the world does differently from the model a plan was made for: the scenario's mismatch.

Two frozen dataclasses make the scenario spec of every run (``nomj episode``, ``nomj eval``,
``nomj stress``, the Gymnasium env; CLI flags are generated from the fields):

* :class:`PhysicsParams` — the MuJoCo model: floor friction, masses, wheel radius, actuator gain,
  torque limit, timestep. :meth:`PhysicsParams.apply` writes them into the model arrays (from the
  scene's stored nominal copies, so applying twice, or applying the nominal, is exact).
* :class:`Disturbances` — the loop around the model: action and observation delays, state and
  command noise, detection dropout and stuck detections, random pushes on the chassis, slippery
  floor patches. :class:`~nomj.sim.simulation.Simulation` applies them, each at one place.

Every field changes only what it names (``tests/test_stress.py`` checks each one, and that the
nominal values restore the model). The wheel-radius error is the one that needed care: MuJoCo's
broad phase uses ``geom_rbound``/``geom_aabb``, computed at compile time, so growing ``geom_size``
alone left the wheel colliding as the old bounding sphere (``sqrt(r² + h²)`` = 0.0825 m): at
+8 % the grown wheel (0.0864 m) lost and regained floor contact every few steps and the robot
barely moved (docs/results.md, The wheel-radius error). :meth:`PhysicsParams.apply` updates the bounds, the
robot's resting height and the casters' mounting (their floor clearance stays as designed) with
the radius; the result matches a model compiled with that radius to 0.5 % in rolling speed. The
rolling speed grows less than the radius (+3 % at +8 % for the same wheel speed): MuJoCo's soft
wheel-floor contact creeps, and a larger wheel creeps more; that is the simulator's physics, not
the parameter's application.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from nomj.config import documented
from nomj.fields import Range, as_floats, check_ranges


@dataclass(frozen=True)
class PhysicsParams:
    """The MuJoCo model's mismatch. Nominal values reproduce ``scenes/robot.xml``."""

    floor_friction: float = documented(1.0, "sliding friction of floor and wheels (geom_friction[:, 0] of both)")
    mass_scale: float = documented(1.0, "robot body masses and inertias times this (body_mass, body_inertia)")
    wheel_radius_error: float = documented(
        0.0,
        "true wheel radius = nominal x (1 + error); the tracker keeps the "
        "nominal one (geom_size, with the collision bounds and ride height)",
    )
    actuator_gain: float = documented(1.0, "wheel servo gain kv times this (actuator_gainprm, actuator_biasprm)")
    force_limit: float = documented(4.0, "wheel torque limit, N·m (actuator_forcerange)")
    timestep: float = documented(
        0.005, "physics timestep, s (opt.timestep); the control period must be a whole number of them"
    )

    #: the documented range of each field: beyond it the model is no robot of this kind (a 1e300 mass
    #: scale ends in NaN at the first step) or the physics grinds (1e-7 s steps: 76 s per simulated s);
    #: the timestep at most one control period
    RANGES = {
        "floor_friction": (0.0, 10.0),
        "mass_scale": (0.05, 20.0),
        "wheel_radius_error": Range(-0.5, 0.5, lo_open=True, hi_open=True),
        "actuator_gain": (0.01, 100.0),
        "force_limit": (0.01, 1000.0),
        "timestep": (1e-4, 0.05),
    }

    def __post_init__(self):  # every field within its declared range (nomj.fields)
        check_ranges(self)
        as_floats(self)

    def apply(self, scene) -> None:
        """Write these parameters into ``scene.model`` (from the nominal copies)."""
        m, nom = scene.model, scene.nominal
        self.set_friction(scene, self.floor_friction)
        robot_bodies = [b for b in range(m.nbody) if m.body_rootid[b] == scene.robot_body]
        m.body_mass[:] = nom["body_mass"]
        m.body_inertia[:] = nom["body_inertia"]
        m.body_mass[robot_bodies] *= self.mass_scale
        m.body_inertia[robot_bodies] *= self.mass_scale
        m.geom_size[:] = nom["geom_size"]
        m.geom_rbound[:] = nom["geom_rbound"]
        m.geom_aabb[:] = nom["geom_aabb"]
        m.qpos0[:] = nom["qpos0"]
        m.geom_pos[:] = nom["geom_pos"]
        scale = 1.0 + self.wheel_radius_error
        for g in scene.wheel_geoms:
            r, h = m.geom_size[g, 0] * scale, m.geom_size[g, 1]
            m.geom_size[g, 0] = r
            m.geom_rbound[g] = math.hypot(r, h)  # the broad phase's bounding sphere (cylinder)
            m.geom_aabb[g, 3:5] = r  # local box half-sizes (x, y; z is the half-height)
        # the axle rides higher (lower) by the radius error: start at rest on the wheels, and keep
        # the casters' designed floor clearance (else wheels 2.5 % smaller leave the robot on its
        # frictionless casters, wheels in the air)
        lift = float(nom["geom_size"][scene.wheel_geoms[0], 0]) * self.wheel_radius_error
        m.qpos0[scene.root_qpos + 2] += lift
        import mujoco  # here, not at import: the CLI must choose a GL backend before mujoco loads

        for name in ("caster_front", "caster_rear"):
            g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)
            if g >= 0:
                m.geom_pos[g, 2] -= lift
        m.actuator_gainprm[:] = nom["actuator_gainprm"]
        m.actuator_biasprm[:] = nom["actuator_biasprm"]
        for a in scene.wheel_actuators:
            m.actuator_gainprm[a, 0] *= self.actuator_gain
            m.actuator_biasprm[a, 2] *= self.actuator_gain
            m.actuator_forcerange[a] = (-self.force_limit, self.force_limit)
        m.opt.timestep = self.timestep

    @staticmethod
    def set_friction(scene, mu: float) -> None:
        """Sliding friction of the floor and both wheels (the robot is the only body on the floor)."""
        m = scene.model
        m.geom_friction[:] = scene.nominal["geom_friction"]
        for g in (scene._floor, *scene.wheel_geoms):
            m.geom_friction[g, 0] = mu


@dataclass(frozen=True)
class Disturbances:
    """The loop's mismatch: what happens between the model and the controller. All off by default."""

    action_delay: int = documented(0, "wheel commands act this many control steps late (zeros before)")
    observation_delay: int = documented(
        0, "the controller sees the state and detections of this many control steps ago"
    )
    state_noise: float = documented(0.0, "std of Gaussian noise on the measured position (m) and heading (rad)")
    command_noise: float = documented(0.0, "std of Gaussian noise on the applied wheel speeds, rad/s")
    detection_dropout: float = documented(
        0.0, "probability that a detected pedestrian is missing from a control step's detections"
    )
    detection_stuck: float = documented(
        0.0, "probability that a detected pedestrian is reported at its previously reported position (a stuck track)"
    )
    push_rate: float = documented(0.2, "pushes per second (Poisson), when push_force > 0")
    push_force: float = documented(
        0.0, "horizontal force of a push on the chassis, N, random direction (xfrc_applied; 0 = no pushes)"
    )
    push_duration: float = documented(0.1, "duration of a push, s (rounded to whole control steps, at least one)")
    slip_friction: float = documented(0.0, "floor friction inside the slippery patches (0 = no patches)")
    slip_patches: int = documented(3, "number of slippery square patches, centred on the walls-only route")
    slip_patch_size: float = documented(0.15, "side of a slippery patch, paper units")

    #: documented ranges (a push as large as 1e9 N is allowed: it is the test of the loop's
    #: physics-health check, which ends such an episode as a fault naming the instability)
    RANGES = {
        "state_noise": (0.0, 10.0),
        "command_noise": (0.0, 1000.0),
        "push_rate": (0.0, 100.0),
        "push_force": (0.0, 1e12),
        "push_duration": (1e-3, 60.0),
        "slip_friction": (0.0, 10.0),
        "slip_patch_size": (1e-3, 1.0),
        "action_delay": (0, 1000),
        "observation_delay": (0, 1000),
        "slip_patches": (0, 100),
        "detection_dropout": Range(0.0, 1.0, hi_open=True),
        "detection_stuck": Range(0.0, 1.0, hi_open=True),
    }

    def __post_init__(self):  # every field within its declared range (nomj.fields)
        check_ranges(self)
        as_floats(self)


NOMINAL = PhysicsParams()
CLEAN = Disturbances()
