"""Episode glue: family + controller + sensing + seed -> a simulated, recorded (and rendered) run.

The task comes from the family (``delivery-onpath-v1`` by default: Appendix D's walls inside a
room, one or two pedestrians on the way); the planner works on the *robot's view* of it
(:data:`PLANNER_FAMILY`: obstacles grown by the robot radius, see
:func:`nomj.sim.scene.inflate_task`), with its shipped checkpoint.
"""

from __future__ import annotations

from nomj.config import documented

import dataclasses
import datetime as _dt
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from nomj.sim.physics import Disturbances, PhysicsParams

CONTROLLERS = ("open-loop", "no-mpc", "no-mpc+nlp", "nlp-mpc")
#: harness self-tests (``EpisodeSpec.fault_injection``): what goes wrong on purpose
FAULTS = ("", "nan-plan", "solver-failure", "kill-worker")
SENSORS = ("radius", "lidar", "full")
#: The family whose operator/NLP plans for the robot in a task of the key family.
MAZE_FAMILIES = ("maze5-v1", "maze7-v1", "maze9-v1", "maze5-v2", "maze7-v2", "maze9-v2")
PLANNER_FAMILY = {**{f: f for f in MAZE_FAMILIES},
                  "delivery-onpath-v1": "delivery-robot-v3", "delivery-v2": "delivery-robot-v3",
                  "delivery-v1": "delivery-robot-v2", "unicycle-v1": "unicycle-v1"}
#: The task family of ``nomj episode`` and ``nomj eval delivery`` when none is given.
DEFAULT_FAMILY = "delivery-onpath-v1"
#: The seed of ``nomj episode`` with no arguments: chosen (on the shipped operator) as a seed in
#: which a pedestrian on the way becomes visible within range and the robot replans around it;
#: ``tests/test_room.py`` checks that it has a detection and a replan.
MAIN_SEED = 3
#: time limit of maze episodes, s: a 5x5 maze path is up to ~40 m at the reference's 0.8 m/s
MAZE_TIME_LIMIT = 120.0
#: maze planners see the walls grown by this much (paper units; 0 = the true walls: growing them
#: by the robot radius, 0.018, or 0.03 changed nothing on 16 selection mazes, seeds 8000-8015)
MAZE_WALL_MARGIN = 0.0




@dataclass(frozen=True)
class EpisodeSpec:
    """Everything that defines an episode run; written as ``config.json`` beside the results."""

    family: str = documented(DEFAULT_FAMILY, "task family: delivery-onpath-v1 (the room, pedestrians on the way), "
                             "delivery-v2 (the room, the paper's pedestrian placement), delivery-v1 (no room) or "
                             "unicycle-v1")
    controller: str = documented("no-mpc", "open-loop, no-mpc, no-mpc+nlp (NO-MPC with an NLP safety layer) or nlp-mpc")
    seed: int = documented(MAIN_SEED, "seed of the task (and of sensor/physics noise)")
    planner: str = documented("", "open-loop only: 'operator' (default) or 'ipopt'")
    checkpoint: str = documented("", "operator checkpoint (default: the shipped one of the planner family)")
    sensing: str = documented("radius", "radius (paper, ‖c − x‖∞ ≤ R), lidar (rangefinder ring) or full (no sensing limit)")
    sensing_radius: float = documented(0.15, "R, paper units (1.5 m); lidar range too")
    lidar_rays: int = documented(72, "lidar: number of rangefinders in the ring")
    lidar_noise: float = documented(0.0, "lidar: std of range noise, m")
    lidar_dropout: float = documented(0.0, "lidar: probability that a ray's return is dropped")
    replan_every: float = documented(0.04, "MPC: paper time between replans (the paper's Δt = 0.04 = 0.8 s)")
    replan_on_detection: bool = documented(True, "MPC: also replan when the visible pedestrians change")
    terminal_radius: float = documented(0.0, "MPC: a terminal controller drives straight at the target within this "
                                "distance (paper units; 0 = off, the planner runs to the end)")
    keep_better: bool = documented(True, "MPC: follow the lower-cost of the new plan and the previous plan's tail "
                                   "(J under the current view; NLP-MPC re-solves from cold starts first)")
    pedestrian_speed: float = documented(0.0, "moving pedestrians: velocity ~ U([-s, s]^2), paper units (0 = static, as the paper)")
    max_time: float = documented(0.0, "episode time limit, s (0 = as nomj eval: max(95 s, 1.5 T* + 20 s) with T* "
                                      "the full-information NLP's optimal time; fixed-time tasks 1.5 x the horizon + 20 s)")
    control_dt: float = documented(0.05, "tracking control period, s")
    goal_tolerance: float = documented(0.03, "δ: success within this distance of the target position, paper units (0.3 m)")
    video: bool = documented(True, "render video.mp4")
    fps: int = documented(20, "video frame rate")
    speed: float = documented(4.0, "video: simulated seconds per video second")
    width: int = documented(640, "video width")
    height: int = documented(480, "video height")
    camera: str = documented("top", "video camera: top or chase")
    physics: PhysicsParams = field(default_factory=PhysicsParams, metadata={"help": "the MuJoCo model's mismatch"})
    disturbances: Disturbances = field(default_factory=Disturbances,
                                       metadata={"help": "the loop's mismatch: delays, noise, dropout, pushes, patches"})
    fault_injection: str = documented("", "harness self-test only: nan-plan (the planner returns NaN controls), "
                                          "solver-failure (the planner raises) or kill-worker (the sweep worker dies)")

    def __post_init__(self):  # specs read back from JSON carry dicts; every spec is checked at birth
        for name, cls in (("physics", PhysicsParams), ("disturbances", Disturbances)):
            v = getattr(self, name)
            if isinstance(v, dict):
                known = {f.name for f in dataclasses.fields(cls)}
                unknown = sorted(set(v) - known)
                if unknown:
                    raise ValueError(f"{name}: unknown field(s) {', '.join(unknown)}; valid: {', '.join(sorted(known))}")
                object.__setattr__(self, name, cls(**v))
        self.validate()

    @classmethod
    def from_dict(cls, d: dict) -> "EpisodeSpec":
        """The spec of ``dataclasses.asdict(spec)`` (a ``config.json``'s ``episode``), every name checked."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"episode spec: unknown field(s) {', '.join(unknown)}; valid: {', '.join(sorted(names))}")
        return cls(**d)

    #: (low, high) of every number a user can set; ``None``: unbounded on that side (finite always)
    RANGES = {"seed": (0, 2 ** 63 - 1), "sensing_radius": (1e-6, 1.5), "lidar_rays": (1, 1440),
              "lidar_noise": (0.0, 1.0), "lidar_dropout": (0.0, 0.999), "replan_every": (1e-3, 2.5),
              "terminal_radius": (0.0, 1.5), "pedestrian_speed": (0.0, 5.0), "max_time": (0.0, 3600.0),
              "control_dt": (0.005, 1.0), "goal_tolerance": (1e-6, 0.5), "fps": (1, 120), "speed": (0.05, 100.0),
              "width": (16, 4096), "height": (16, 4096)}

    def validate(self):
        """Check every field (type, finiteness, range, names); the message names the field."""
        for f in dataclasses.fields(self):
            v, d = getattr(self, f.name), f.default
            if isinstance(d, bool) and not isinstance(v, bool):
                raise ValueError(f"{f.name}: must be true or false, got {v!r}")
            if isinstance(d, (int, float)) and not isinstance(d, bool):
                if isinstance(v, bool) or not isinstance(v, (int, float)) or (isinstance(d, int) and not isinstance(v, int)):
                    raise ValueError(f"{f.name}: must be {'an integer' if isinstance(d, int) else 'a number'}, got {v!r}")
                if not np.isfinite(v):
                    raise ValueError(f"{f.name}: must be finite, got {v!r}")
                lo, hi = self.RANGES.get(f.name, (None, None))
                if (lo is not None and v < lo) or (hi is not None and v > hi):
                    raise ValueError(f"{f.name}: must lie in [{lo}, {hi}], got {v!r}")
            if isinstance(d, str) and not isinstance(v, str):
                raise ValueError(f"{f.name}: must be a string, got {v!r}")
        if self.camera not in ("top", "chase"):
            raise ValueError(f"camera: must be 'top' or 'chase', got {self.camera!r}")
        if self.planner not in ("", "operator", "ipopt", "fatrop"):
            raise ValueError(f"planner: must be 'operator', 'ipopt' or 'fatrop', got {self.planner!r}")
        if self.planner and self.controller != "open-loop":
            raise ValueError(f"planner: only the open-loop controller takes a planner; {self.controller} has its own")
        if self.checkpoint and not Path(self.checkpoint).is_file():
            raise ValueError(f"checkpoint: no such file {self.checkpoint!r}")
        if self.controller not in CONTROLLERS:
            raise ValueError(f"controller: unknown controller {self.controller!r}; valid: {', '.join(CONTROLLERS)}")
        if self.sensing not in SENSORS:
            raise ValueError(f"sensing: must be one of {', '.join(SENSORS)}, got {self.sensing!r}")
        from nomj.problems import resolve
        fid = resolve(self.family)
        if fid not in PLANNER_FAMILY:
            raise ValueError(f"family: episodes run for {', '.join(PLANNER_FAMILY)}, not {fid!r}")
        if fid in MAZE_FAMILIES:
            from nomj.problems import make
            allowed = ("open-loop", "no-mpc", "no-mpc+nlp") if make(fid).config.start == "free" else ("open-loop",)
            if self.controller not in allowed:
                raise ValueError(f"controller: {fid} runs {' or '.join(allowed)} (closed loop replans from the "
                                 f"robot's position: the free-start family maze5-v2), not {self.controller}")
        if self.controller != "open-loop" and fid == "unicycle-v1":
            raise ValueError(f"controller: {self.controller} runs the free-time delivery tasks; use --family "
                             f"{DEFAULT_FAMILY}")
        if not self.sensing_radius > 0:
            raise ValueError(f"sensing_radius: must be > 0, got {self.sensing_radius!r}")
        if self.fault_injection not in FAULTS:
            raise ValueError(f"fault_injection: must be one of {', '.join(repr(f) for f in FAULTS)}, "
                             f"got {self.fault_injection!r}")
        if not isinstance(self.physics, PhysicsParams) or not isinstance(self.disturbances, Disturbances):
            raise ValueError("physics/disturbances: must be PhysicsParams/Disturbances")


def planner_family(spec: EpisodeSpec) -> str:
    from nomj.problems import resolve
    return PLANNER_FAMILY[resolve(spec.family)]


def is_maze(spec: EpisodeSpec) -> bool:
    from nomj.problems import resolve
    return resolve(spec.family) in MAZE_FAMILIES


def planning_view(spec: EpisodeSpec):
    """``task -> task`` the planners of ``spec`` see: :func:`nomj.sim.scene.robot_view` with the
    pedestrians of the planner family (its height, and its σ, the true σ grown by the margin).
    Mazes: the task itself (the maze operators are trained on the true walls; the corridors are
    5.5 robot diameters wide at 5x5)."""
    import functools

    from nomj.problems import FAMILIES, resolve
    if is_maze(spec):
        from nomj.problems.tasks import replace_validated
        margin = MAZE_WALL_MARGIN
        return lambda task: replace_validated(task, walls=tuple(w.grown(margin) for w in task.walls)) if margin else task
    from nomj.sim.scene import robot_view
    planner, truth = FAMILIES[planner_family(spec)].config, FAMILIES[resolve(spec.family)].config
    return functools.partial(robot_view, pedestrian_height=planner.bump_height,
                             pedestrian_margin=1.5 * (planner.sigma - truth.sigma))


def make_planner(spec: EpisodeSpec, kind: str = "operator"):
    from nomj.planners import NLPPlanner, OperatorPlanner
    from nomj.problems import make
    from nomj.training import shipped_checkpoint

    fam = planner_family(spec)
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
        return dataclasses.replace(plan, controls=np.full_like(plan.controls, np.nan),
                                   states=np.full_like(plan.states, np.nan), status="injected NaN plan")


def make_controller(spec: EpisodeSpec, units, planner=None):
    """The controller of ``spec`` (a prebuilt ``planner`` is reused, e.g. across eval episodes)."""
    from nomj.controllers.mpc import NLPMPC, NOMPC, SafeNOMPC
    from nomj.controllers.open_loop import OpenLoop
    if spec.fault_injection in ("nan-plan", "solver-failure"):
        if spec.controller == "no-mpc+nlp":
            no, nlp = planner if isinstance(planner, tuple) else (make_planner(spec, "operator"),
                                                                  make_planner(spec, "ipopt"))
            planner = (FaultyPlanner(no, spec.fault_injection), nlp)
        else:
            kind = {"open-loop": spec.planner or "operator", "no-mpc": "operator"}.get(spec.controller, "ipopt")
            planner = FaultyPlanner(planner or make_planner(spec, kind), spec.fault_injection)
    view = planning_view(spec)
    if is_maze(spec):
        from .maze import MazeOpenLoop, MazeReplanner
        kind = spec.planner or "operator"
        if spec.controller == "open-loop":
            return MazeOpenLoop(planner or make_planner(spec, kind), units, view)
        if spec.controller == "no-mpc+nlp":
            no, nlp = planner if isinstance(planner, tuple) else (make_planner(spec, "operator"),
                                                                  make_planner(spec, "ipopt"))
            return MazeReplanner(no, units, spec.replan_every, view, fallback=nlp, keep_better=spec.keep_better)
        return MazeReplanner(planner or make_planner(spec, "operator"), units, spec.replan_every, view,
                             keep_better=spec.keep_better)
    if spec.controller == "open-loop":
        return OpenLoop(planner or make_planner(spec, spec.planner or "operator"), units=units, task_view=view)
    kw = dict(units=units, replan_every=spec.replan_every, replan_on_detection=spec.replan_on_detection,
              task_view=view, terminal_radius=spec.terminal_radius, keep_better=spec.keep_better)
    if spec.controller == "no-mpc":
        return NOMPC(planner or make_planner(spec, "operator"), **kw)
    if spec.controller == "no-mpc+nlp":
        no, nlp = planner if isinstance(planner, tuple) else (make_planner(spec, "operator"), make_planner(spec, "ipopt"))
        return SafeNOMPC(no, fallback=nlp, **kw)
    return NLPMPC(planner or make_planner(spec, "ipopt"), **kw)


def make_sensor(spec: EpisodeSpec):
    from nomj.sim.sensing import LidarSensor, RadiusSensor
    if is_maze(spec):  # mazes have no pedestrians: nothing to sense
        return None
    if spec.sensing == "radius":
        return RadiusSensor(spec.sensing_radius)
    if spec.sensing == "lidar":
        return LidarSensor(noise=spec.lidar_noise, dropout=spec.lidar_dropout, seed=spec.seed)
    return None


def sample_task(spec: EpisodeSpec):
    """The seeded task of an episode (pedestrian velocities drawn after the task, same seed)."""
    from nomj.problems import make
    problem = make(spec.family)
    rng = np.random.default_rng(spec.seed)
    task = problem.sample(rng)
    if spec.pedestrian_speed > 0 and getattr(task, "bumps", ()):
        bumps = tuple(dataclasses.replace(b, velocity=tuple(rng.uniform(-spec.pedestrian_speed,
                                                                         spec.pedestrian_speed, 2)))
                      for b in task.bumps)
        task = dataclasses.replace(task, bumps=bumps)
    return problem, task


def pedestrian_motion(task, units):
    """SI positions of the pedestrians at SI time t (constant velocity, paper units)."""
    if not getattr(task, "bumps", ()):
        return None
    c0 = np.array([b.center for b in task.bumps], dtype=float)
    v = np.array([b.velocity if b.velocity is not None else (0.0, 0.0) for b in task.bumps], dtype=float)
    if not np.any(v):
        return None
    return lambda t: (c0 + v * float(units.to_paper_time(t))) * units.length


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
    definition), left-point quadrature on the control grid.
    """
    if len(records) < 3:
        return None
    from nomj.problems.ops import TorchOps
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
    env = problem.tensors([view], dtype=torch.float64)
    x = torch.as_tensor(states[None, :-1])
    running = problem.integrand(torch.as_tensor(t[None, :-1]), x, torch.as_tensor(u[None]), env, TorchOps)
    J = float((running[0] * torch.as_tensor(dt)).sum())
    J += float(problem.terminal(torch.as_tensor(states[None, -1]), env, float(t[-1]), TorchOps)[0])
    return J


@dataclass
class EpisodeRun:
    run_dir: Path | None
    metrics: dict
    result: object
    task: object
    spec: object = None


def default_time_limit(problem, units=None) -> float:
    """1.5 x the horizon (free-time problems: 2.5 paper units, 50 s) + 20 s."""
    from nomj.units import DEFAULT_UNITS
    units = units or DEFAULT_UNITS
    return float(units.to_si_time(getattr(problem.config, "horizon", 2.5))) * 1.5 + 20.0


def run(spec: EpisodeSpec, out_root="runs", progress: bool = True, planner=None, write: bool = True,
        t_ref: float | None = None) -> EpisodeRun:
    """Run, record and (optionally) render one episode under ``out_root/<id>/``.

    ``t_ref``: the task's reference time T* (s) when already known (sweeps compute it once per
    task); otherwise it is solved here for the default time limit."""
    from nomj.problems import make
    from nomj.sim.episode import EpisodeConfig, run_episode, write_run
    from nomj.sim.scene import SceneOptions, build_scene
    from nomj.units import DEFAULT_UNITS

    spec.validate()
    if spec.fault_injection == "kill-worker":
        raise ValueError("fault_injection: 'kill-worker' kills a sweep worker; it runs only inside a sweep "
                         "(nomj stress / nomj eval delivery)")
    problem, task = sample_task(spec)
    units = DEFAULT_UNITS
    options = SceneOptions(lidar_rays=spec.lidar_rays if spec.sensing == "lidar" else 0,
                           lidar_range=spec.sensing_radius * units.length)
    scene = build_scene(task, units, options)
    controller = make_controller(spec, units, planner)
    max_time = spec.max_time
    if not max_time:  # the limit `nomj eval delivery` gives the same task: from the NLP's optimal T*
        if problem.free_time:
            from .delivery import episode_time_limit, reference_time
            if t_ref is None:
                t_ref = reference_time(spec, task)
            max_time = episode_time_limit(spec, t_ref)
        elif is_maze(spec):
            max_time = MAZE_TIME_LIMIT
        else:
            max_time = default_time_limit(problem, units)
    config = EpisodeConfig(control_dt=spec.control_dt, max_time=max_time, goal_tolerance=spec.goal_tolerance,
                           seed=spec.seed)
    sensor = make_sensor(spec)
    result = run_episode(scene, controller, spec.physics, config, sensor=sensor,
                         pedestrian_motion=pedestrian_motion(task, units), progress=progress,
                         disturbances=spec.disturbances)
    metrics = dict(result.metrics)
    metrics["controller"] = spec.controller
    metrics["sensing"] = "none" if is_maze(spec) else spec.sensing
    metrics["reference_time_s"] = t_ref
    metrics["max_time_s"] = max_time
    metrics["fallbacks"] = getattr(controller, "fallbacks", 0)
    metrics["safety_calls"] = getattr(controller, "safety_calls", 0)
    metrics["kept_previous"] = getattr(controller, "kept", 0)
    metrics["cold_restarts"] = getattr(controller, "recoveries", 0)
    plan_problem = make(planner_family(spec))
    if is_maze(spec):  # a single-integrator cost does not apply to the wheeled robot's states
        metrics["executed_cost"] = None
        metrics["plan_wall_crossings"] = getattr(controller, "crossings", 0)
    else:
        metrics["executed_cost"] = executed_cost(plan_problem, task, result.records, units)
    run_dir = None
    if write:
        stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S-%f")
        run_dir = Path(out_root) / f"{problem.family_id}-{spec.controller}-s{spec.seed}-{stamp}"
        resolved = {"episode": {**dataclasses.asdict(spec), "sensing_radius_m": spec.sensing_radius * units.length},
                    "episode_config": dataclasses.asdict(config),
                    "units": dataclasses.asdict(units), "problem_config": dataclasses.asdict(problem.config),
                    "planner_family": planner_family(spec)}
        result.metrics.update({k: metrics[k] for k in ("controller", "sensing", "reference_time_s", "max_time_s", "fallbacks", "safety_calls",
                                                        "kept_previous", "cold_restarts", "executed_cost")})
        if "plan_wall_crossings" in metrics:
            result.metrics["plan_wall_crossings"] = metrics["plan_wall_crossings"]
        write_run(run_dir, result, task, resolved)
        if spec.video:
            from nomj.render import render_episode
            info = render_episode(scene, result.records, result.plans, run_dir / "video.mp4", fps=spec.fps,
                                  speed=spec.speed, width=spec.width, height=spec.height, camera=spec.camera,
                                  sensing_radius=spec.sensing_radius * units.length if spec.sensing != "full" else None,
                                  progress=progress)
            metrics["video"] = info
        from nomj.jsonio import write_json
        write_json(run_dir / "metrics.json", metrics)
    return EpisodeRun(run_dir, metrics, result, task, spec)


def summary(run: EpisodeRun) -> str:
    m = run.metrics
    lines = [f"run: {run.run_dir}",
             f"  {m['controller']} " + (f"with {m['sensing']} sensing" if m['sensing'] != "none" else "(no sensing)")
             + f": {m['termination']}"
             + (f" ({m['collision_with']})" if m.get("collision_with") else "")
             + (f" in {m['time_to_goal_s']:.1f} s" if m.get("time_to_goal_s") else ""),
             f"  path {m['path_length_m']:.2f} m, final distance to target {m['final_distance']:.4f} (paper units), "
             f"executed cost J = {m['executed_cost']:.4g}" if m.get("executed_cost") is not None else
             f"  path {m['path_length_m']:.2f} m",
             f"  min clearance {m['min_clearance_m']:.3f} m ({m['min_clearance_with']})"
             if m.get("min_clearance_m") is not None else "  min clearance: no obstacles",
             f"  {m['replans']} plan(s), replan latency p50 {m['replan_latency_ms_p50'] or 0:.3f} ms, "
             f"p99 {m['replan_latency_ms_p99'] or 0:.3f} ms; real-time factor {m['real_time_factor']:.0f}x"]
    if m.get("gap_max_m") is not None:
        lines.append(f"  plan-vs-physics gap: max {m['gap_max_m']:.3f} m, mean {m['gap_mean_m']:.3f} m over the "
                     "followed parts of the plans" + (f"; final deviation {m['gap_final_m']:.3f} m"
                                                      if m.get("gap_final_m") is not None else ""))
    lines += mismatch_lines(run.spec)
    lines += encounter_lines(run)
    if m.get("video"):
        v = m["video"]
        lines.append(f"  video: {v['path']} ({v['frames']} frames, rendered at {v['render_fps']:.1f} fps "
                     f"via MUJOCO_GL={v['backend']})")
    return "\n".join(lines)


def mismatch_lines(spec) -> list[str]:
    """The scenario's physics and disturbances that differ from nominal (one line each group)."""
    if spec is None:
        return []
    out = []
    for name, obj in (("physics", spec.physics), ("disturbances", spec.disturbances)):
        default = type(obj)()
        diff = {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)
                if getattr(obj, f.name) != getattr(default, f.name)}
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
    radius = 1.5 * run.task.bumps[j].sigma  # the pedestrian's disc (scene builder's rule)

    def clearance(plan) -> float:  # closest approach of the plan's predicted path, m (robot and pedestrian discs)
        xy = np.asarray(plan["states"])[:, :2]
        return float((np.hypot(*(xy - centre).T).min() - radius) * L - ROBOT_RADIUS)

    before = [p for p in run.result.plans if p["t"] < t_seen - 1e-9]
    after = [p for p in run.result.plans if p["t"] >= t_seen - 1e-9]
    lines = [f"  pedestrian ped_{j} seen at t = {t_seen:.1f} s, {m['first_detection_distance_m']:.2f} m away "
             f"({len(m['pedestrians_seen'])} of {len(run.task.bumps)} pedestrians seen in the episode)"]
    if before and after:
        lines.append(f"  replanned at t = {after[0]['t']:.1f} s: the plan before passed {clearance(before[-1]):+.2f} m "
                     f"from it, the new plan {clearance(after[0]):+.2f} m (negative: through it)")
    return lines


def rerender(run_dir, out=None, fps: int = 20, speed: float = 4.0, width: int = 640, height: int = 480,
             camera: str = "top", progress: bool = True) -> dict:
    """Render a recorded run again (``nomj render RUN_DIR``)."""
    from nomj.render import render_episode
    from nomj.sim.episode import read_run
    from nomj.sim.scene import SceneOptions, build_scene
    from nomj.units import Units

    task, config, steps, plans = read_run(run_dir)
    units = Units(**config.get("units", {}))
    ep = config.get("episode", {})
    options = SceneOptions(lidar_rays=ep.get("lidar_rays", 0) if ep.get("sensing") == "lidar" else 0)
    scene = build_scene(task, units, options)
    out = Path(out) if out else Path(run_dir) / "video.mp4"
    radius = ep.get("sensing_radius_m") if ep.get("sensing", "full") != "full" else None
    return render_episode(scene, steps, plans, out, fps=fps, speed=speed, width=width, height=height,
                          camera=camera, progress=progress, sensing_radius=radius)
