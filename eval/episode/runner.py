"""Episode glue: family + controller + sensing + seed -> a simulated, recorded (and rendered) run.

The task comes from the family (``delivery-onpath-v2`` by default: Appendix D's walls inside a
room, one or two pedestrians on the way); the planner works on the *robot's view* of it
(its registry entry's ``planner``: obstacles grown by the robot radius, see
:func:`nomj.sim.scene.inflate_task`), with its shipped checkpoint.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nomj.eval.episode.limits import time_limit
from nomj.eval.episode.spec import EpisodeSpec, RouteGuide, Scenario, compute_model, planning_view, scenario_of


def make_planner(spec: EpisodeSpec, kind: str = "operator"):
    from nomj.checkpoint_arrays import shipped_checkpoint
    from nomj.planners import NLPPlanner, OperatorPlanner
    from nomj.problems import make

    fam = scenario_of(spec).planner_id
    if kind == "operator":
        return OperatorPlanner.from_checkpoint(spec.checkpoint or shipped_checkpoint(fam), family=fam)
    if kind in ("ipopt", "fatrop"):
        return NLPPlanner(make(fam), kind)
    raise ValueError(f"planner: must be 'operator', 'ipopt' or 'fatrop', got {kind!r}")


class FaultyPlanner:
    """A planner that fails on purpose (``EpisodeSpec.fault_injection``), to test the harness:
    ``nan-plan`` returns the inner plan with NaN controls and states, ``solver-failure`` raises."""

    def __init__(self, inner, fault: str):
        self.inner, self.fault = inner, fault
        self.problem = getattr(inner, "problem", None)

    def __call__(self, task, *args, **kwargs):
        if self.fault == "solver-failure":
            raise RuntimeError("injected solver failure (fault_injection = 'solver-failure')")
        plan = self.inner(task, *args, **kwargs)
        return dataclasses.replace(
            plan,
            controls=np.full_like(plan.controls, np.nan),
            states=np.full_like(plan.states, np.nan),
            status="injected NaN plan",
        )


@dataclass(frozen=True)
class Planners:
    """What a controller plans with: its planner and, for ``no-mpc+nlp``, the NLP safety layer."""

    main: object
    fallback: object = None


def make_planners(spec: EpisodeSpec) -> Planners | None:
    """The planners of nomj's own controller of ``spec`` (None for a user's controller)."""
    main, fallback = scenario_of(spec).planner_kinds
    if main in (None, "none"):  # a user's controller, or one of nomj's that plans on its own
        return None
    planner = make_planner(spec, main)
    companions = scenario_of(spec).companion_families
    if companions:
        from nomj.checkpoint_arrays import shipped_checkpoint
        from nomj.planners import OperatorEnsemble, OperatorPlanner

        planner = OperatorEnsemble(
            planner, [OperatorPlanner.from_checkpoint(shipped_checkpoint(f), family=f) for f in companions]
        )
    return Planners(planner, make_planner(spec, fallback) if fallback else None)


def _json_seconds(x: float):
    return "inf" if math.isinf(x) else float(x)


def make_controller(spec: EpisodeSpec, units, planners: Planners | None = None):
    """The controller of ``spec``: nomj's own (prebuilt ``planners`` are reused, e.g. across a
    sweep's episodes), built by its registry entry's builder, or a user's, built from its reference."""
    sc = scenario_of(spec)
    resolved = sc.controller
    if resolved.builtin is None:
        return resolved.build()
    build = resolved.builtin.builder(sc.maze)
    planners = planners or make_planners(spec)
    if planners is None:  # plans on its own
        return build(sc, None, units, planning_view(spec))
    if spec.fault_injection in ("nan-plan", "solver-failure"):
        planners = Planners(FaultyPlanner(planners.main, spec.fault_injection), planners.fallback)
    view = planning_view(spec)
    if sc.guided and resolved.builtin.follows_route:  # replanning controllers follow a route's subgoals
        view = RouteGuide(view)
    return build(sc, planners, units, view)


def task_info(spec: EpisodeSpec, task, units, max_time: float):
    """What the controller of ``spec`` is told at reset (:class:`nomj.api.TaskInfo`): the known map,
    start, target, limits; the pedestrians only under full sensing (the unicycle's bumps, the
    problem's own obstacles, always)."""
    from nomj.api.types import TaskInfo, known_task, robot_limits

    sc = scenario_of(spec)
    return TaskInfo(
        family=sc.family_id,
        task=known_task(task, full=spec.sensing == "full"),
        sensing=sc.sensing,
        sensing_radius=spec.sensing_radius,
        robot=robot_limits(),
        units=units,
        control_dt=spec.control_dt,
        max_time=max_time,
        goal_tolerance=spec.goal_tolerance,
        seed=spec.seed,
    )


def make_sensor(spec: EpisodeSpec):
    from nomj.sim.sensing import LidarSensor, RadiusSensor

    if scenario_of(spec).sensing == "none":  # mazes have no pedestrians: nothing to sense
        return None
    if spec.sensing == "radius":
        return RadiusSensor(spec.sensing_radius)
    if spec.sensing == "lidar":
        return LidarSensor(noise=spec.lidar_noise, dropout=spec.lidar_dropout, seed=spec.seed)
    return None


def pedestrian_motion(task, units, crowd=None, seed: int = 0, radii=()):
    """How the task's pedestrians move (:func:`nomj.sim.crowd.pedestrian_motion`)."""
    from nomj.sim.crowd import NO_CROWD
    from nomj.sim.crowd import pedestrian_motion as motion

    return motion(task, units, crowd or NO_CROWD, seed, radii)


def layout_measures(problem, task) -> dict | None:
    """A generated layout's difficulty measures (:func:`nomj.problems.floorplan.difficulty`, along the
    walls-only route) with its counts; None for the fixed layouts."""
    if getattr(problem.config, "layout", "fixed") != "floorplan":
        return None
    from nomj.problems.floorplan import difficulty, route

    path = route(task.walls, task.x0[:2], task.target[:2])
    if path is None:
        return None
    return {**difficulty(task.walls, path), "walls": len(task.walls)}


def _smooth(x, window: int):
    if window <= 1:
        return x
    pad = window // 2
    xp = np.concatenate([np.full(pad, x[0]), x, np.full(window - 1 - pad, x[-1])])
    return np.convolve(xp, np.ones(window) / window, mode="valid")


def executed_cost(problem, task, records, units, smooth_s: float = 0.5) -> float | None:
    """J of the executed trajectory under the planner family's cost, with full knowledge of B.

    States are the recorded robot states at the control rate; the controls ``(φ̇, v̇)`` are their
    finite differences, after a moving average of ``smooth_s`` seconds on heading and speed
    (the measured speed of a wheeled robot on contacts jitters by a few cm/s from step to step,
    which finite differences turn into accelerations of ~100 in paper units and a meaningless
    ``∫|u|²``); T is the elapsed time. Uses the problem's own integrand and terminal cost (one
    definition), left-point quadrature on the control grid, evaluated in numpy float64
    (:class:`~nomj.problems.ops.NumpyOps`; not torch, whose ``exp`` rounds the last bit differently:
    the values agree to ~2e-16 relative, and an episode does not import torch for it).
    """
    if len(records) < 3:
        return None
    from nomj.problems.ops import NumpyOps
    from nomj.sim.scene import task_geometry

    walls, bumps, _, target = task_geometry(task)
    states = np.array([r["state"] for r in records], dtype=float)
    states[:, 2] = np.unwrap(states[:, 2])
    t = units.to_paper_time(np.array([r["t"] for r in records]))
    dt = np.diff(t)
    window = int(round(smooth_s / max(np.median(np.diff([r["t"] for r in records])), 1e-9))) if smooth_s else 0
    phi, v = _smooth(states[:, 2], window), _smooth(states[:, 3], window)
    u = np.stack([np.diff(phi) / dt, np.diff(v) / dt], 1)
    view = dataclasses.replace(task, x0=tuple(states[0]))
    env = problem.arrays([view])
    running = problem.integrand(t[None, :-1], states[None, :-1], u[None], env, NumpyOps)
    J = float((running[0] * dt).sum())
    J += float(problem.terminal(states[None, -1], env, float(t[-1]), NumpyOps)[0])
    return J


@dataclass
class EpisodeRun:
    run_dir: Path | None
    metrics: dict
    result: object
    task: object
    spec: object = None


#: (metric, attribute) of the counters nomj's own controllers keep
COUNTERS = (
    ("fallbacks", "fallbacks"),
    ("safety_calls", "safety_calls"),
    ("kept_previous", "kept"),
    ("cold_restarts", "recoveries"),
    ("brakes", "brakes"),
)


def run(
    spec: EpisodeSpec,
    out_root="runs",
    progress: bool = True,
    planners: Planners | None = None,
    write: bool = True,
    t_ref: float | None = None,
) -> EpisodeRun:
    """Run, record and (optionally) render one episode under ``out_root/<id>/``.

    ``t_ref``: the task's reference time T* (s) when already known (sweeps compute it once per
    task); otherwise it is solved here for the default time limit."""
    return run_scenario(scenario_of(spec), out_root, progress, planners, write, t_ref)


@dataclasses.dataclass
class World:
    """What a scenario's episode runs in, assembled once (:func:`build_world`) for the episode
    runner and the Gymnasium env alike: the MuJoCo scene, the step loop's config, the sensor, the
    pedestrians' motion and the :class:`~nomj.api.TaskInfo` a controller is told."""

    scene: object
    config: object
    sensor: object
    pedestrian_motion: object
    task_info: object


def build_world(sc: Scenario, max_time: float, controller_calls: bool = True) -> World:
    """The :class:`World` of a resolved scenario under the time limit ``max_time`` (s).
    ``controller_calls``: the config carries the spec's compute mode and call limit (nomj's driver
    calls a controller); the Gymnasium env, whose agent is called by its own loop, leaves them."""
    from nomj.sim.scene import SceneOptions, build_scene
    from nomj.sim.simulation import EpisodeConfig
    from nomj.units import DEFAULT_UNITS

    spec, task, units = sc.spec, sc.task, DEFAULT_UNITS
    options = SceneOptions(
        lidar_rays=spec.lidar_rays if spec.sensing == "lidar" else 0, lidar_range=spec.sensing_radius * units.length
    )
    scene = build_scene(task, units, options)
    calls = (
        {
            "compute": spec.compute,
            "compute_scale": spec.compute_scale,
            "compute_model": compute_model(spec, sc.controller),
            "call_limit": spec.call_limit,
        }
        if controller_calls
        else {}
    )
    config = EpisodeConfig(
        control_dt=spec.control_dt, max_time=max_time, goal_tolerance=spec.goal_tolerance, seed=spec.seed, **calls
    )
    return World(
        scene,
        config,
        make_sensor(spec),
        pedestrian_motion(task, units, spec.crowd, spec.seed, scene.pedestrian_radii),
        task_info(spec, task, units, max_time),
    )


def run_scenario(
    sc: Scenario,
    out_root="runs",
    progress: bool = True,
    planners: Planners | None = None,
    write: bool = True,
    t_ref: float | None = None,
) -> EpisodeRun:
    """:func:`run` of a resolved :class:`Scenario` (its spec validated once, its task sampled once)."""
    from nomj.problems import make
    from nomj.sim.driver import run_episode
    from nomj.sim.runfolder import write_metrics, write_records
    from nomj.units import DEFAULT_UNITS

    spec = sc.spec
    if spec.fault_injection == "kill-worker":
        raise ValueError(
            "fault_injection: 'kill-worker' kills a sweep worker; it runs only inside a sweep "
            "(nomj stress / nomj eval delivery)"
        )
    problem, task = sc.problem, sc.task
    units = DEFAULT_UNITS
    controller = make_controller(spec, units, planners)
    max_time, t_ref = time_limit(spec, problem, task, t_ref)
    world = build_world(sc, max_time)
    scene = world.scene
    result = run_episode(
        scene,
        controller,
        spec.physics,
        world.config,
        sensor=world.sensor,
        task_info=world.task_info,
        pedestrian_motion=world.pedestrian_motion,
        progress=progress,
        disturbances=spec.disturbances,
        name=spec.controller,
    )
    metrics = dict(result.metrics)
    metrics["controller"] = spec.controller
    metrics["controller_identity"] = sc.controller.identity()
    metrics["sensing"] = sc.sensing
    metrics["reference_time_s"] = t_ref
    metrics["max_time_s"] = max_time
    # nomj's own controllers' counters; a user's controller is not asked (its attributes are its code)
    own = sc.own
    for key, attr in COUNTERS:
        metrics[key] = getattr(controller, attr, 0) if own else 0
    metrics["layout"] = layout_measures(problem, task)
    plan_problem = make(sc.planner_id)
    if sc.maze:  # a single-integrator cost does not apply to the wheeled robot's states
        metrics["executed_cost"] = None
        metrics["plan_wall_crossings"] = getattr(controller, "crossings", 0) if own else 0
    else:
        metrics["executed_cost"] = executed_cost(plan_problem, task, result.records, units)
    run_dir = None
    if write:
        stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S-%f")
        run_dir = Path(out_root) / f"{problem.family_id}-{_slug(spec.controller)}-s{spec.seed}-{stamp}"
        resolved = {
            "episode": {
                **dataclasses.asdict(spec),
                "sensing_radius_m": spec.sensing_radius * units.length,
                # -1 resolved: the controller's memory, "inf" for ever (JSON has no infinity)
                "pedestrian_memory_s": _json_seconds(getattr(controller, "memory_s", 0.0) if own else 0.0),
            },
            "episode_config": dataclasses.asdict(world.config),
            "units": dataclasses.asdict(units),
            "problem_config": dataclasses.asdict(problem.config),
            "planner_family": sc.planner_id,
            "companion_families": list(sc.companion_families),
        }
        write_records(run_dir, result, task, resolved)
        if spec.video:
            from nomj.render import render_episode

            info = render_episode(
                scene,
                result.records,
                result.plans,
                run_dir / "video.mp4",
                fps=spec.fps,
                speed=spec.speed,
                width=spec.width,
                height=spec.height,
                camera=spec.camera,
                sensing_radius=spec.sensing_radius * units.length if spec.sensing != "full" else None,
                progress=progress,
            )
            metrics["video"] = info
        write_metrics(run_dir, metrics)  # once, last: a run with metrics.json is complete
    return EpisodeRun(run_dir, metrics, result, task, spec)


def _slug(name: str) -> str:
    """A controller reference as a folder name (``examples/pursuit.py:Pursuit(speed=0.6)`` ->
    ``pursuit.py-Pursuit-speed-0.6``)."""
    import re

    tail = name.replace("\\", "/").rsplit("/", 1)[-1]
    return re.sub(r"[^A-Za-z0-9.+_-]+", "-", tail).strip("-")[:60] or "controller"


def summary(run: EpisodeRun) -> str:
    m = run.metrics
    lines = [
        f"run: {run.run_dir}",
        f"  {m['controller']} "
        + (f"with {m['sensing']} sensing" if m["sensing"] != "none" else "(no sensing)")
        + f": {m['termination']}"
        + (f" ({m['collision_with']})" if m.get("collision_with") else "")
        + (f": {m['fault'].splitlines()[0]}" if m.get("fault") else "")
        + (f" in {m['time_to_goal_s']:.1f} s" if m.get("time_to_goal_s") else ""),
        f"  path {m['path_length_m']:.2f} m, final distance to target {m['final_distance']:.4f} (paper units), "
        f"executed cost J = {m['executed_cost']:.4g}"
        if m.get("executed_cost") is not None
        else f"  path {m['path_length_m']:.2f} m",
        f"  min clearance {m['min_clearance_m']:.3f} m ({m['min_clearance_with']})"
        if m.get("min_clearance_m") is not None
        else "  min clearance: no obstacles",
        (
            f"  {m['replans']} plan(s), replan latency p50 {m['replan_ms_p50']:.3f} ms, p99 {m['replan_ms_p99']:.3f} ms"
            if m["replans"]
            else "  no plans (the controller reported none)"
        )
        + f"; real-time factor {m['real_time_factor']:.0f}x",
    ]
    if m.get("gap_max_m") is not None:
        lines.append(
            f"  plan-vs-physics gap: max {m['gap_max_m']:.3f} m, mean {m['gap_mean_m']:.3f} m over the "
            "followed parts of the plans"
            + (f"; final deviation {m['gap_final_m']:.3f} m" if m.get("gap_final_m") is not None else "")
        )
    lines += mismatch_lines(run.spec)
    lines += encounter_lines(run)
    if m.get("video"):
        v = m["video"]
        lines.append(
            f"  video: {v['path']} ({v['frames']} frames, rendered at {v['render_fps']:.1f} fps "
            f"via MUJOCO_GL={v['backend']})"
        )
    return "\n".join(lines)


def mismatch_lines(spec) -> list[str]:
    """The scenario's physics and disturbances that differ from nominal (one line each group)."""
    if spec is None:
        return []
    out = []
    for name, obj in (("physics", spec.physics), ("disturbances", spec.disturbances)):
        default = type(obj)()
        diff = {
            f.name: getattr(obj, f.name)
            for f in dataclasses.fields(obj)
            if getattr(obj, f.name) != getattr(default, f.name)
        }
        if diff:
            out.append(f"  {name}: " + ", ".join(f"{k} = {v}" for k, v in diff.items()))
    return out


def encounter_lines(run: EpisodeRun) -> list[str]:
    """What happened when the robot first saw a pedestrian: where, and how the plan changed
    (the plan before the detection and the first plan after it, their closest approach to it)."""
    m = run.metrics
    if m.get("interaction") is None:
        return []
    if not m["interaction"]:
        return ["  no pedestrian came within sensing range"]
    from nomj.sim.scene import ROBOT_RADIUS
    from nomj.units import DEFAULT_UNITS

    L = DEFAULT_UNITS.length
    t_seen = m["first_detection_t"]
    rec = next(r for r in run.result.records if r.get("detections", {}).get("visible"))
    j = rec["detections"]["visible"][0]
    centre = np.asarray(rec["pedestrians"][j]) / L  # where it stood when seen (records keep SI positions)
    radius = run.task.bumps[j].disc_radius

    def clearance(plan) -> float:  # closest approach of the plan's predicted path, m (robot and pedestrian discs)
        xy = np.asarray(plan["states"])[:, :2]
        return float((np.hypot(*(xy - centre).T).min() - radius) * L - ROBOT_RADIUS)

    before = [p for p in run.result.plans if p["t"] < t_seen - 1e-9]
    after = [p for p in run.result.plans if p["t"] >= t_seen - 1e-9]
    lines = [
        f"  pedestrian ped_{j} seen at t = {t_seen:.1f} s, {m['first_detection_distance_m']:.2f} m away "
        f"({len(m['pedestrians_seen'])} of {len(run.task.bumps)} pedestrians seen in the episode)"
    ]
    if before and after:
        lines.append(
            f"  replanned at t = {after[0]['t']:.1f} s: the plan before passed {clearance(before[-1]):+.2f} m "
            f"from it, the new plan {clearance(after[0]):+.2f} m (negative: through it)"
        )
        rec = run.result.records[after[0]["step"]]  # the replan's own record
        chosen = rec.get("candidate")  # "k of K"
        if chosen is not None and not rec.get("kept"):  # a kept tail is no candidate
            own = rec.get("candidate_view", int(chosen.split()[0])) == 0
            which = "the operator's plan for the view itself" if own else "planned for a view with a ghost beside it"
            if rec.get("candidate_operator"):
                which += f", by the companion operator of {rec['candidate_operator']}"
            lines.append(f"  side candidates: the new plan is candidate {chosen} ({which})")
        followed = rec.get("followed")  # the navigation MPC's choice (nomj.controllers.nav)
        if followed is not None:
            what = {"plan": "the planner's plan", "shifted": "the previous plan, shifted", "brake": "a brake to rest"}
            lines.append(
                f"  the navigation MPC followed {what.get(followed, f'the route pursuit {followed}')} "
                f"(J = {rec.get('J', float('nan')):.2f})"
            )
    return lines


def rerender(
    run_dir,
    out=None,
    fps: int = 20,
    speed: float = 4.0,
    width: int = 640,
    height: int = 480,
    camera: str = "top",
    progress: bool = True,
) -> dict:
    """Render a recorded run again (``nomj render RUN_DIR``)."""
    from nomj.render import render_episode
    from nomj.sim.runfolder import read_run
    from nomj.sim.scene import SceneOptions, build_scene
    from nomj.units import Units

    task, config, steps, plans = read_run(run_dir)
    units = Units(**config.get("units", {}))
    ep = config.get("episode", {})
    options = SceneOptions(lidar_rays=ep.get("lidar_rays", 0) if ep.get("sensing") == "lidar" else 0)
    scene = build_scene(task, units, options)
    out = Path(out) if out else Path(run_dir) / "video.mp4"
    radius = ep.get("sensing_radius_m") if ep.get("sensing", "full") != "full" else None
    return render_episode(
        scene,
        steps,
        plans,
        out,
        fps=fps,
        speed=speed,
        width=width,
        height=height,
        camera=camera,
        progress=progress,
        sensing_radius=radius,
    )
