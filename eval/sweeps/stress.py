"""``nomj stress``: plans under physics mismatch, one axis at a time, on two-axis grids, in presets.

Every axis names one field of the scenario spec (:class:`~nomj.sim.physics.PhysicsParams`,
:class:`~nomj.sim.physics.Disturbances`, or the pedestrians' speed) and has a default grid of four
levels: nominal, then the values of the presets ``easy``, ``medium`` and ``hard``. A preset sets
every axis of the presets to its level at once (the combined challenge of realworldrl_suite);
``nomj stress --preset medium`` sweeps each axis alone up to the preset's level, then the presets
up to it combined, all on the same (task, seed) per controller. Each axis is taken where it
applies to the base spec and the controller (:meth:`~nomj.eval.episode.axes.Axis.applies_to`).
:data:`AXES` is the table the README prints (``nomj stress --list``).

Anchors for the ranges: legged_gym randomizes friction in [0.5, 1.25] and adds mass; safe-control-
gym injects white noise, impulses and steps on actions, observations and dynamics; realworldrl_suite
combines action/observation delays, noise, dropped and stuck sensors. Here a push of 20 N for 0.1 s
changes the 7.3 kg robot's speed by ~0.27 m/s; an action delay of 2 steps is 100 ms.
"""

from __future__ import annotations

import dataclasses
import itertools

from nomj.eval.episode.axes import (  # noqa: F401 (the stress API)
    AXES,
    PRESETS,
    Axis,
    _preset_index,
    applicable_axes,
    axis_values,
    preset_axes,
    preset_spec,
)


def parse_axes(text: str | None) -> list[str] | None:
    """The axes of ``--axes``: None for ``all`` (every axis that applies to the base spec, which
    :func:`stress_jobs` knows), else the names, each known.

    Raises:
        ValueError: an unknown name.
    """
    if text is None or text.strip() in ("", "all"):
        return None
    names = [a.strip() for a in text.split(",") if a.strip()]
    unknown = [a for a in names if a not in AXES]
    if unknown:
        raise ValueError(f"axes: unknown axis {', '.join(unknown)}; valid: {', '.join(AXES)}")
    return names


def stress_jobs(base, controllers, seeds, axes=None, preset: str | None = None, grid: tuple | None = None):
    """The jobs of a stress sweep, each spec once: nominal; each axis alone at its levels (up to the
    preset's, all four without a preset); the presets up to ``preset``, combined; and, with
    ``grid = (A, B)``, every pair of levels of two axes; per controller, on the same seeds.

    ``axes`` None sweeps every axis that applies to ``base`` with the controller (the walkers'
    attention only where a crowd walks, the pedestrians' speed only where none does, modelled
    compute only for a controller the calibration models), and a preset sets the axes of
    :func:`preset_axes`; an axis named in ``axes`` or ``grid`` that cannot apply is an error.
    Labels: ``setting`` (a readable name) and ``applied_axes`` (the axes the setting moved off
    the base, so a row says which axes a preset took).

    Raises:
        ValueError: an unknown axis, or a named one that cannot apply to ``base``.
    """
    from nomj.eval.sweeps.runner import Job

    if grid:
        a, b = grid
        if a not in AXES or b not in AXES or a == b:
            raise ValueError(f"grid: two different axes of {', '.join(AXES)}, got {a!r}, {b!r}")
    jobs, seen = [], set()
    for controller in controllers:
        for setting, applied, spec in _settings(dataclasses.replace(base, controller=controller), axes, preset, grid):
            for s in seeds:
                job = Job(dataclasses.replace(spec, seed=s), {"setting": setting, "applied_axes": applied})
                if job.key not in seen:
                    seen.add(job.key)
                    jobs.append(job)
    return jobs


def _settings(base, axes, preset, grid) -> list[tuple[str, list[str], object]]:
    """``(setting, applied axes, spec)`` of one controller's sweep (:func:`stress_jobs`)."""
    axes = applicable_axes(base, axes)
    top = _preset_index(preset) if preset else 3
    settings = [("nominal", [], base)]
    for name in axes:
        axis = AXES[name]
        for i in range(1, top + 1):
            settings.append((f"{name}={axis.levels[i]}", [name], axis.apply(base, axis.levels[i])))
    if preset:
        for p in PRESETS[:top]:
            settings.append((f"preset:{p}", preset_axes(base), preset_spec(base, p)))
    if grid:
        a, b = grid
        for va, vb in itertools.product(AXES[a].levels, AXES[b].levels):
            settings.append((f"{a}={va},{b}={vb}", [a, b], AXES[b].apply(AXES[a].apply(base, va), vb)))
    return settings


def axes_table() -> str:
    """Markdown table of the axes, their spec fields and levels (nominal / easy / medium / hard)."""
    lines = [
        "| axis | spec field | nominal | easy | medium | hard | unit | what it changes |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for a in AXES.values():
        if a.in_presets:
            levels, doc = [f"{v:g}" for v in a.levels], a.doc
        else:  # its levels are its own sweep's, no preset's: listed in the last column
            levels = [f"{a.nominal:g}", "—", "—", "—"]
            doc = f"{a.doc}; levels {', '.join(f'{v:g}' for v in a.levels)}"
        lines.append(f"| {a.name} | `{a.target}` | " + " | ".join(levels) + f" | {a.unit} | {doc} |")
    return "\n".join(lines)
