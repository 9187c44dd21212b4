"""``nomj stress``: plans under physics mismatch, one axis at a time, on two-axis grids, in presets.

Every axis names one field of the scenario spec (:class:`~nomj.sim.physics.PhysicsParams`,
:class:`~nomj.sim.physics.Disturbances`, or the pedestrians' speed) and has a default grid of four
levels: nominal, then the values of the presets ``easy``, ``medium`` and ``hard``. A preset sets
every axis to its level at once (the combined challenge of realworldrl_suite); ``nomj stress
--preset medium`` sweeps each axis alone up to the preset's level, then the presets up to it
combined, all on the same (task, seed) per controller. :data:`AXES` is the table the README prints
(``nomj stress --list``).

Anchors for the ranges: legged_gym randomizes friction in [0.5, 1.25] and adds mass; safe-control-
gym injects white noise, impulses and steps on actions, observations and dynamics; realworldrl_suite
combines action/observation delays, noise, dropped and stuck sensors. Here a push of 20 N for 0.1 s
changes the 7.3 kg robot's speed by ~0.27 m/s; an action delay of 2 steps is 100 ms.
"""

from __future__ import annotations

import dataclasses
import itertools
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

    @property
    def nominal(self):
        return self.levels[0]

    def value(self, spec):
        group, name = self._path
        return getattr(getattr(spec, group) if group else spec, name)

    def apply(self, spec, value):
        group, name = self._path
        if group:
            return dataclasses.replace(spec, **{group: dataclasses.replace(getattr(spec, group), **{name: value})})
        return dataclasses.replace(spec, **{name: value})

    @property
    def _path(self) -> tuple[str, str]:
        """``("physics", "floor_friction")``; ``("", field)`` for a field of the episode spec itself."""
        group, _, name = self.target.rpartition(".")
        return group, name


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
            "pedestrian velocity ~ U([-s, s]²) (0.5 = up to 0.25 m/s per component)",
        ),
    )
}


def axis_values(spec) -> dict:
    """The value of every axis in a spec (what the report groups rows by)."""
    return {name: axis.value(spec) for name, axis in AXES.items()}


def preset_spec(spec, preset: str):
    """``spec`` with every axis at the preset's level."""
    i = _preset_index(preset)
    for axis in AXES.values():
        spec = axis.apply(spec, axis.levels[i])
    return spec


def _preset_index(preset: str) -> int:
    if preset not in PRESETS:
        raise ValueError(f"preset: must be one of {', '.join(PRESETS)}, got {preset!r}")
    return PRESETS.index(preset) + 1


def parse_axes(text: str | None) -> list[str]:
    if text is None or text.strip() in ("", "all"):
        return list(AXES)
    names = [a.strip() for a in text.split(",") if a.strip()]
    unknown = [a for a in names if a not in AXES]
    if unknown:
        raise ValueError(f"axes: unknown axis {', '.join(unknown)}; valid: {', '.join(AXES)}")
    return names


def stress_jobs(base, controllers, seeds, axes=None, preset: str | None = None, grid: tuple | None = None):
    """The jobs of a stress sweep, each spec once: nominal; each axis alone at its levels (up to the
    preset's, all four without a preset); the presets up to ``preset``, combined; and, with
    ``grid = (A, B)``, every pair of levels of two axes. Labels: ``setting`` (a readable name)."""
    from .sweep import Job

    axes = list(AXES) if axes is None else axes
    top = _preset_index(preset) if preset else 3
    settings = [("nominal", base)]
    for name in axes:
        axis = AXES[name]
        for i in range(1, top + 1):
            settings.append((f"{name}={axis.levels[i]}", axis.apply(base, axis.levels[i])))
    if preset:
        for p in PRESETS[:top]:
            settings.append((f"preset:{p}", preset_spec(base, p)))
    if grid:
        a, b = grid
        if a not in AXES or b not in AXES or a == b:
            raise ValueError(f"grid: two different axes of {', '.join(AXES)}, got {a!r}, {b!r}")
        for va, vb in itertools.product(AXES[a].levels, AXES[b].levels):
            settings.append((f"{a}={va},{b}={vb}", AXES[b].apply(AXES[a].apply(base, va), vb)))
    jobs, seen = [], set()
    for controller in controllers:
        for setting, spec in settings:
            for s in seeds:
                job = Job(dataclasses.replace(spec, controller=controller, seed=s), {"setting": setting})
                if job.key not in seen:
                    seen.add(job.key)
                    jobs.append(job)
    return jobs


def axes_table() -> str:
    """Markdown table of the axes, their spec fields and levels (nominal / easy / medium / hard)."""
    lines = [
        "| axis | spec field | nominal | easy | medium | hard | unit | what it changes |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for a in AXES.values():
        lines.append(
            f"| {a.name} | `{a.target}` | " + " | ".join(f"{v:g}" for v in a.levels) + f" | {a.unit} | {a.doc} |"
        )
    return "\n".join(lines)
