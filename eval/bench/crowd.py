"""``nomj bench crowd``: the pedestrian models side by side, on the same rooms, starts and goals.

For seeded ``crowd-v1`` tasks (the room, 12 walkers at 1.3 m/s): JuPedSim (nomj's crowd model,
:mod:`nomj.sim.crowd`) and, when it is installed (``pip install pysocialforce``; not a nomj
dependency), pysocialforce's social force model with the room's walls as line obstacles. Each model
walks the walkers for ``seconds`` from the same starts to the same first goals; printed: model steps
per second at each model's own time step (0.01 s for JuPedSim, pysocialforce's default) and simulated
seconds per wall second (JuPedSim called once per 0.05 s control step, as the episode loop does, with nomj's stand-ins for
the attention groups; pysocialforce at its own 0.4 s step), the steps in which a pedestrian's disc overlaps a
wall, and the fraction of walkers that reached their goal (a goal behind a wall needs a route).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np


def _tasks(n: int, seed: int):
    from nomj.eval.board.suites import get
    from nomj.eval.episode.spec import EpisodeSpec, sample_task

    suite = get("crowd-v1")
    out = []
    for s in range(seed, seed + n):
        spec = suite.spec(EpisodeSpec(video=False), controller="route-pursuit", seed=s)
        spec = dataclasses.replace(spec, crowd=dataclasses.replace(spec.crowd, crowd_min=12, crowd_max=12))
        out.append((spec, sample_task(spec)[1]))
    return out


def bench_crowd(n_tasks: int = 5, seconds: float = 30.0, seed: int = 6000) -> dict:
    from nomj.sim.crowd import JuPedSimCrowd, wall_overlaps
    from nomj.sim.scene import ROBOT_RADIUS
    from nomj.units import DEFAULT_UNITS as U

    res = {"tasks": n_tasks, "seconds": seconds, "models": {}}
    dt = 0.05
    jp = {"steps": 0, "wall_s": 0.0, "inside": 0, "reached": 0, "walkers": 0, "dt": 0.01}
    psf_rows = {"steps": 0, "wall_s": 0.0, "inside": 0, "reached": 0, "walkers": 0}
    try:
        import pysocialforce as psf  # noqa: F401
    except ImportError:
        psf = None
    for spec, task in _tasks(n_tasks, seed):
        radii = [1.5 * b.sigma * U.length for b in task.bumps]
        crowd = JuPedSimCrowd(task, spec.crowd, U, radii, spec.seed, ROBOT_RADIUS)
        goals = np.array(crowd.goals)
        reached = np.zeros(len(radii), bool)
        t0 = time.perf_counter()
        for k in range(1, int(seconds / dt) + 1):
            pos = crowd.positions(k * dt)
            jp["inside"] += wall_overlaps(pos, radii, task.walls, U.length)
            reached |= np.hypot(*(pos - goals).T) < 0.5
        jp["wall_s"] += time.perf_counter() - t0
        jp["steps"] += int(seconds / 0.01)
        jp["reached"] += int(reached.sum())
        jp["walkers"] += len(radii)
        if psf is None:
            continue
        lines = []
        for w in task.walls:  # the four sides of every wall (inside the room)
            x0, x1, y0, y1 = (max(min(v * U.length, 10.0), 0.0) for v in w.as_tuple())
            lines += [[x0, x1, y0, y0], [x0, x1, y1, y1], [x0, x0, y0, y1], [x1, x1, y0, y1]]
        start = crowd.start
        heading = (goals - start) / np.linalg.norm(goals - start, axis=1, keepdims=True)
        speed = spec.crowd.crowd_speed  # pysocialforce's desired speed is the initial speed's magnitude
        state = np.concatenate([start, speed * heading, goals], 1)
        import logging

        level = logging.getLogger().level  # pysocialforce sets the root logger's level on import/use
        sim = psf.Simulator(state, obstacles=lines)
        logging.getLogger().setLevel(level)
        step = float(sim.peds.step_width)
        psf_rows["dt"] = step
        reached = np.zeros(len(radii), bool)
        t0 = time.perf_counter()
        n_steps = int(seconds / step)
        for _ in range(n_steps):
            sim.step(1)
            pos = sim.peds.pos()
            psf_rows["inside"] += wall_overlaps(pos, radii, task.walls, U.length)
            reached |= np.hypot(*(pos - goals).T) < 0.5
        psf_rows["wall_s"] += time.perf_counter() - t0
        psf_rows["steps"] += n_steps
        psf_rows["reached"] += int(reached.sum())
        psf_rows["walkers"] += len(radii)
    res["models"]["jupedsim"] = jp
    if psf is not None:
        res["models"]["pysocialforce"] = psf_rows
    return res


def format_crowd(r: dict) -> str:
    lines = [f"nomj bench crowd: {r['tasks']} crowd-v1 rooms, 12 walkers each, {r['seconds']:g} s each"]
    for name, m in r["models"].items():
        lines.append(
            f"{name:14s} {m['steps'] / max(m['wall_s'], 1e-9):7.0f} model steps/s of {m['dt']:g} s, "
            f"{m['steps'] * m['dt'] / max(m['wall_s'], 1e-9):6.1f} sim s per wall s, "
            f"wall overlaps {m['inside']}, first goal reached by {m['reached']} of {m['walkers']}"
        )
    if "pysocialforce" not in r["models"]:
        lines.append("pysocialforce: not installed (pip install pysocialforce) - not compared")
    return "\n".join(lines)
