"""The stress axes: each names one field of the scenario spec and its four levels (nominal, then
the presets ``easy``, ``medium``, ``hard``); the table ``nomj stress --list`` prints. Used by
``nomj stress`` (:mod:`nomj.eval.sweeps.stress`), the sweep rows (every row carries each axis's value)
and the reports.

An axis may apply only where a crowd walks (the walkers' attention), only where none does (the
pedestrians' own speed, which a crowd model sets itself), or (modelled compute) only to a
controller its calibration models. A preset, and a sweep of "every axis", take each axis where it
applies to the base spec and controller; an axis named explicitly where it cannot apply is an
error.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

PRESETS = ("easy", "medium", "hard")


@dataclass(frozen=True)
class Axis:
    """One mismatch axis: the spec field it sets and its levels (nominal, easy, medium, hard)."""

    name: str
    target: str  # "physics.<field>", "disturbances.<field>" or an EpisodeSpec field
    levels: tuple
    unit: str
    doc: str
    crowd: bool | None = None
    """True: meaningful only where a crowd walks; False: only where none does; None: everywhere."""

    @property
    def nominal(self):
        return self.levels[0]

    def applies_to(self, spec) -> bool:
        """Whether the axis means anything on ``spec`` (see :attr:`crowd`)."""
        return self.crowd is None or self.crowd == spec.crowd.active

    def value(self, spec):
        group, name = self._path
        return getattr(getattr(spec, group) if group else spec, name)

    def require(self, spec) -> None:
        """Raise ValueError, saying why, if the axis cannot apply to ``spec``."""
        if not self.applies_to(spec):
            raise ValueError(
                f"axes: {self.name} stresses a crowd; give --crowd-model jupedsim (e.g. --family delivery-crowd-v1)"
                if self.crowd
                else f"axes: {self.name} does not apply where a crowd walks (the crowd model moves the pedestrians)"
            )

    def apply(self, spec, value):
        """``spec`` with the axis at ``value``; a spec the axis cannot apply to is refused."""
        self.require(spec)
        group, name = self._path
        if group:
            return dataclasses.replace(spec, **{group: dataclasses.replace(getattr(spec, group), **{name: value})})
        return dataclasses.replace(spec, **{name: value})

    #: part of the presets (a preset sets every such axis at once)
    in_presets = True

    @property
    def _path(self) -> tuple[str, str]:
        """``("physics", "floor_friction")``; ``("", field)`` for a field of the episode spec itself."""
        group, _, name = self.target.rpartition(".")
        return group, name


class ComputeAxis(Axis):
    """Compute honesty: level 0 is ``compute = "free"`` (the world waits for the controller), a level
    s > 0 is ``compute_scale = s`` in the base spec's compute mode, ``modelled`` (deterministic: the
    calibrated cost of each call, :mod:`nomj.compute`) unless the base is ``measured`` (its wall
    time): that cost x s passes in simulated time before a command takes effect. Not part of the
    presets (they stress the physics; this axis stresses the machine)."""

    in_presets = False

    def applies_to(self, spec) -> bool:
        """Measured compute times any controller; modelled compute prices only a controller its
        calibration models (a user's controller is priced by a calibration of its own)."""
        if spec.compute == "measured":
            return True
        from nomj.compute import load
        from nomj.eval.episode.spec import resolve_controller

        return resolve_controller(spec.controller).canonical in load(spec.compute_calibration or None)["controllers"]

    def require(self, spec) -> None:
        if not self.applies_to(spec):
            raise ValueError(
                f"axes: compute prices each call by a calibration that has no model of {spec.controller!r}; run "
                f"`nomj compute calibrate --controllers '{spec.controller}' --out FILE` and give "
                "--compute-calibration FILE (or --compute measured)"
            )

    def value(self, spec):
        return 0.0 if spec.compute == "free" else float(spec.compute_scale)

    def apply(self, spec, value):
        if not value:
            return dataclasses.replace(spec, compute="free", compute_scale=1.0)
        self.require(spec)
        mode = spec.compute if spec.compute != "free" else "modelled"
        return dataclasses.replace(spec, compute=mode, compute_scale=float(value))


class CrowdAxis(Axis):
    """A field of the crowd model (``crowd.<field>``): meaningful only where a crowd walks. Not part
    of the presets (they stress the physics)."""

    in_presets = False


AXES = {
    a.name: a
    for a in (
        Axis("friction", "physics.floor_friction", (1.0, 0.7, 0.5, 0.3), "μ", "floor and wheel sliding friction"),
        Axis("mass", "physics.mass_scale", (1.0, 1.25, 1.5, 2.0), "x", "robot masses and inertias scaled"),
        Axis(
            "wheel_radius",
            "physics.wheel_radius_error",
            (0.0, 0.02, 0.05, 0.08),
            "rel.",
            "true wheel radius error; the controller keeps the nominal radius",
        ),
        Axis("actuator_gain", "physics.actuator_gain", (1.0, 0.75, 0.5, 0.3), "x", "wheel velocity-servo gain scaled"),
        Axis("force_limit", "physics.force_limit", (4.0, 2.5, 1.5, 1.0), "N·m", "wheel torque limit"),
        Axis("timestep", "physics.timestep", (0.005, 0.01, 0.0125, 0.025), "s", "physics timestep"),
        Axis(
            "action_delay",
            "disturbances.action_delay",
            (0, 1, 2, 4),
            "steps",
            "wheel commands act k control steps late",
        ),
        Axis(
            "observation_delay",
            "disturbances.observation_delay",
            (0, 1, 2, 4),
            "steps",
            "state and detections reach the controller k control steps late",
        ),
        Axis(
            "state_noise",
            "disturbances.state_noise",
            (0.0, 0.01, 0.02, 0.05),
            "m, rad",
            "Gaussian noise on the measured position and heading",
        ),
        Axis(
            "command_noise",
            "disturbances.command_noise",
            (0.0, 0.5, 1.0, 2.0),
            "rad/s",
            "Gaussian noise on the applied wheel speeds",
        ),
        Axis(
            "detection_dropout",
            "disturbances.detection_dropout",
            (0.0, 0.1, 0.3, 0.5),
            "p",
            "a detected pedestrian is missing from a step's detections",
        ),
        Axis(
            "detection_stuck",
            "disturbances.detection_stuck",
            (0.0, 0.1, 0.3, 0.5),
            "p",
            "a detected pedestrian keeps its previously reported position (matters for moving pedestrians "
            "and noisy lidar)",
        ),
        Axis(
            "push",
            "disturbances.push_force",
            (0.0, 10.0, 20.0, 40.0),
            "N",
            "random pushes on the chassis, 0.1 s, 0.2 per second on average",
        ),
        Axis(
            "slip",
            "disturbances.slip_friction",
            (0.0, 0.5, 0.3, 0.15),
            "μ",
            "friction inside 3 slippery patches on the route (0 = no patches)",
        ),
        Axis(
            "pedestrian_speed",
            "pedestrian_speed",
            (0.0, 0.1, 0.25, 0.5),
            "paper units",
            "pedestrian velocity ~ U([-s, s]²) (0.5 = up to 0.25 m/s per component); not where a crowd walks "
            "(its model moves them)",
            crowd=False,
        ),
        ComputeAxis(
            "compute",
            "compute_scale",
            (0.0, 1.0, 3.0, 10.0, 30.0),
            "x",
            "0 = free (the world waits); s > 0 = modelled (or, with --compute measured, measured): the call's "
            "cost x s passes before its command acts (10: an embedded ARM board against one core here); not in "
            "the presets",
        ),
        CrowdAxis(
            "attention",
            "crowd.crowd_attention",
            (1.0, 0.9, 0.7, 0.5),
            "p",
            "crowds only: the probability that a walker sees the robot and yields to it; not in the presets",
            crowd=True,
        ),
    )
}


def axis_values(spec) -> dict:
    """The value of every axis in a spec (what the report groups rows by)."""
    return {name: axis.value(spec) for name, axis in AXES.items()}


def applicable_axes(spec, names=None) -> list[str]:
    """The axes to sweep on ``spec``: every axis that applies to it (``names`` None), else ``names``,
    each of which must apply (an axis asked for by name is never dropped in silence).

    Raises:
        ValueError: an unknown name, or a named axis that cannot apply to ``spec``.
    """
    if names is None:
        return [n for n, a in AXES.items() if a.applies_to(spec)]
    unknown = [n for n in names if n not in AXES]
    if unknown:
        raise ValueError(f"axes: unknown axis {', '.join(unknown)}; valid: {', '.join(AXES)}")
    for n in names:
        AXES[n].require(spec)
    return list(names)


def preset_axes(spec) -> list[str]:
    """The axes a preset sets on ``spec``: those in the presets that apply to it."""
    return [n for n, a in AXES.items() if a.in_presets and a.applies_to(spec)]


def preset_spec(spec, preset: str):
    """``spec`` with every axis of :func:`preset_axes` at the preset's level."""
    i = _preset_index(preset)
    for name in preset_axes(spec):
        spec = AXES[name].apply(spec, AXES[name].levels[i])
    return spec


def _preset_index(preset: str) -> int:
    if preset not in PRESETS:
        raise ValueError(f"preset: must be one of {', '.join(PRESETS)}, got {preset!r}")
    return PRESETS.index(preset) + 1
