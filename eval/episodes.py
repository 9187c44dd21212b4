"""Episode glue: family + controller name + seed -> a simulated, recorded (and rendered) run."""

from __future__ import annotations

import dataclasses
import datetime as _dt
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

CONTROLLERS = ("open-loop",)


@dataclass(frozen=True)
class EpisodeSpec:
    """Everything that defines an episode run; written as ``config.json`` beside the results."""

    family: str = "unicycle-v1"
    controller: str = "open-loop"
    seed: int = 0
    planner: str = "operator"
    checkpoint: str | None = None
    max_time: float = 0.0
    control_dt: float = 0.05
    goal_tolerance: float = 0.03
    video: bool = True
    fps: int = 20
    speed: float = 4.0
    width: int = 640
    height: int = 480
    camera: str = "top"


def make_planner(spec: EpisodeSpec):
    from nomj.planners import NLPPlanner, OperatorPlanner
    from nomj.problems import make
    from nomj.training import shipped_checkpoint

    if spec.planner == "operator":
        path = spec.checkpoint or shipped_checkpoint(spec.family)
        return OperatorPlanner.from_checkpoint(path, family=spec.family)
    if spec.planner in ("ipopt", "fatrop"):
        return NLPPlanner(make(spec.family), spec.planner)
    raise ValueError(f"planner: must be 'operator', 'ipopt' or 'fatrop', got {spec.planner!r}")


def make_controller(spec: EpisodeSpec, problem, units):
    from nomj.controllers.open_loop import OpenLoop
    from nomj.sim.scene import ROBOT_RADIUS, inflate_task

    if spec.controller == "open-loop":
        margin = ROBOT_RADIUS / units.length
        return OpenLoop(make_planner(spec), units=units, task_view=lambda t: inflate_task(t, margin))
    raise ValueError(f"controller: unknown controller {spec.controller!r}; valid: {', '.join(CONTROLLERS)}")


def run(spec: EpisodeSpec, out_root="runs", progress: bool = True) -> tuple[Path, dict]:
    """Run, record and (optionally) render one episode under ``out_root/<id>/``."""
    from nomj.problems import make
    from nomj.sim.episode import EpisodeConfig, run_episode, write_run
    from nomj.sim.physics import NOMINAL
    from nomj.sim.scene import build_scene
    from nomj.units import DEFAULT_UNITS

    problem = make(spec.family)
    task = problem.sample(np.random.default_rng(spec.seed))
    units = DEFAULT_UNITS
    scene = build_scene(task, units)
    controller = make_controller(spec, problem, units)
    horizon = getattr(problem.config, "horizon", 3.0)
    max_time = spec.max_time or float(units.to_si_time(horizon)) * 1.5 + 5.0
    config = EpisodeConfig(control_dt=spec.control_dt, max_time=max_time, goal_tolerance=spec.goal_tolerance,
                           seed=spec.seed)
    result = run_episode(scene, controller, NOMINAL, config, progress=progress)
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    run_dir = Path(out_root) / f"{problem.family_id}-{spec.controller}-s{spec.seed}-{stamp}"
    resolved = {"episode": dataclasses.asdict(spec), "episode_config": dataclasses.asdict(config),
                "physics": dataclasses.asdict(NOMINAL), "units": dataclasses.asdict(units),
                "problem_config": dataclasses.asdict(problem.config)}
    write_run(run_dir, result, task, resolved)
    metrics = dict(result.metrics)
    if spec.video:
        from nomj.render import render_episode
        info = render_episode(scene, result.records, result.plans, run_dir / "video.mp4", fps=spec.fps,
                              speed=spec.speed, width=spec.width, height=spec.height, camera=spec.camera,
                              progress=progress)
        metrics["video"] = info
        (run_dir / "metrics.json").write_text(json.dumps(metrics, indent=2))
    return run_dir, metrics


def summary(run_dir: Path, m: dict) -> str:
    lines = [f"run: {run_dir}",
             f"  termination: {m['termination']}" + (f" ({m['collision_with']})" if m.get("collision_with") else ""),
             f"  sim time {m['sim_time_s']:.2f} s, path {m['path_length_m']:.2f} m, final distance to target "
             f"{m['final_distance']:.4f} (paper units)",
             f"  min clearance {m['min_clearance_m']:.3f} m ({m['min_clearance_with']})"
             if m.get("min_clearance_m") is not None else "  min clearance: no obstacles",
             f"  real-time factor {m['real_time_factor']:.0f}x, {m['control_steps']} control steps, "
             f"{m['replans']} plan(s)"]
    if m.get("video"):
        v = m["video"]
        lines.append(f"  video: {v['path']} ({v['frames']} frames, rendered at {v['render_fps']:.1f} fps "
                     f"via MUJOCO_GL={v['backend']})")
    return "\n".join(lines)


def rerender(run_dir, out=None, fps: int = 20, speed: float = 4.0, width: int = 640, height: int = 480,
             camera: str = "top", progress: bool = True) -> dict:
    """Render a recorded run again (``nomj render RUN_DIR``)."""
    from nomj.render import render_episode
    from nomj.sim.episode import read_run
    from nomj.sim.scene import build_scene
    from nomj.units import Units

    task, config, steps, plans = read_run(run_dir)
    units = Units(**config.get("units", {}))
    scene = build_scene(task, units)
    out = Path(out) if out else Path(run_dir) / "video.mp4"
    return render_episode(scene, steps, plans, out, fps=fps, speed=speed, width=width, height=height,
                          camera=camera, progress=progress,
                          sensing_radius=config.get("episode", {}).get("sensing_radius_m"))
