"""Run one episode: MuJoCo physics at its timestep, a controller at its rate, everything recorded.

The runner knows the sim interface only: it hands a controller an :class:`Observation` every
control period and applies the wheel speeds of the returned :class:`Action`. What a controller
does inside (track a fixed plan, replan with an operator or an NLP) is its own business.

Per control step it records the robot's pose, the wheel commands, robot contacts (which object),
the clearance to every wall and pedestrian, and every new plan. The episode ends on the first of:
``goal`` (within ``goal_tolerance`` of the target position, paper units), ``collision`` (a robot
geom touches a wall or a pedestrian), ``left_arena`` (the robot's footprint left the unit square,
the paper's domain, i.e. its centre is more than ``ROBOT_RADIUS`` outside: possible only in the
families without a room), ``nan`` (non-finite state),
``fault`` (the controller raised; the message is kept), or ``timeout``. Nothing already recorded
is lost on a fault.

The metrics also say whether the robot met a pedestrian: ``interaction`` (a pedestrian became
visible to the sensor; None without a sensor), when (``first_detection_t``), how far away
(``first_detection_distance_m``, centre to centre) and which (``pedestrians_seen``).
"""

from __future__ import annotations

import json
import math
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from nomj.plan import Plan
from nomj.problems.tasks import Bump, Wall, task_from_dict

from .physics import NOMINAL, PhysicsParams
from .scene import ROBOT_RADIUS, Scene, task_geometry

TERMINATIONS = ("goal", "collision", "left_arena", "timeout", "nan", "fault")


@dataclass(frozen=True)
class EpisodeConfig:
    """Rates, limits and tolerances of an episode (SI seconds unless stated)."""

    control_dt: float = 0.05
    max_time: float = 60.0
    goal_tolerance: float = 0.03
    #: end the episode on a collision or on leaving the arena (False: simulate on, e.g. to measure tracking)
    stop_on_collision: bool = True
    seed: int = 0

    def __post_init__(self):
        if not (self.control_dt > 0 and self.max_time > 0 and self.goal_tolerance > 0):
            raise ValueError("control_dt/max_time/goal_tolerance: must be > 0, got "
                             f"{self.control_dt}, {self.max_time}, {self.goal_tolerance}")


@dataclass
class Observation:
    """What a controller sees at a control step. Positions in paper units unless ``_si``."""

    t: float
    state: np.ndarray
    state_si: np.ndarray
    target: np.ndarray
    walls: tuple[Wall, ...]
    bumps: tuple[Bump, ...]
    detections: dict = field(default_factory=dict)


@dataclass
class Action:
    """A controller's answer: wheel speeds (rad/s, left/right) and its current plan."""

    wheel_speeds: np.ndarray
    plan: Plan | None = None
    replanned: bool = False
    info: dict = field(default_factory=dict)


@dataclass
class EpisodeResult:
    metrics: dict
    records: list[dict]
    plans: list[dict]
    replan_latencies: list[float] = field(default_factory=list)


def robot_state(scene: Scene, data: mujoco.MjData) -> np.ndarray:
    """``(x, y, φ, v)`` of the robot in SI: planar position, yaw, forward speed."""
    q = data.qpos[scene.root_qpos:scene.root_qpos + 7]
    w, x, y, z = q[3:7]
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    vel = data.qvel[scene.root_qvel:scene.root_qvel + 3]  # world-frame linear velocity of the root
    v = vel[0] * math.cos(yaw) + vel[1] * math.sin(yaw)
    return np.array([q[0], q[1], yaw, v])


def robot_contacts(scene: Scene, data: mujoco.MjData) -> list[tuple[str, str]]:
    """(kind, geom name) of every wall or pedestrian the robot touches now."""
    if data.ncon == 0:
        return []
    pairs = data.contact.geom[:data.ncon]
    kinds = scene.geom_kinds[pairs]
    hit = ((kinds[:, 0] == 1) & (kinds[:, 1] >= 2) & (kinds[:, 1] <= 3)) | \
          ((kinds[:, 1] == 1) & (kinds[:, 0] >= 2) & (kinds[:, 0] <= 3))
    out = []
    for (g1, g2), (k1, k2) in zip(pairs[hit], kinds[hit]):
        other, kind = (g2, k2) if k1 == 1 else (g1, k1)
        out.append((Scene.KINDS[kind], scene.geom_label(int(other))))
    return out


def min_clearance(scene: Scene, data: mujoco.MjData, x: float, y: float) -> tuple[float, str | None]:
    """Smallest gap (m) between the robot's footprint disc and any wall box or pedestrian cylinder, and its name."""
    best, name = math.inf, None
    b = scene.wall_boxes
    if len(b):
        dx = np.maximum(np.maximum(b[:, 0] - x, 0.0), x - b[:, 1])
        dy = np.maximum(np.maximum(b[:, 2] - y, 0.0), y - b[:, 3])
        d2 = dx * dx + dy * dy
        i = int(np.argmin(d2))
        best, name = math.sqrt(float(d2[i])) - ROBOT_RADIUS, f"wall_{i}"
    for j, mocap in enumerate(scene.pedestrian_mocap):
        c = data.mocap_pos[mocap]
        gap = math.hypot(x - c[0], y - c[1]) - ROBOT_RADIUS - scene.pedestrian_radii[j]
        if gap < best:
            best, name = gap, f"ped_{j}"
    return best, name


def run_episode(scene: Scene, controller, physics: PhysicsParams = NOMINAL,
                config: EpisodeConfig = EpisodeConfig(), sensor=None, pedestrian_motion=None,
                progress: bool = False) -> EpisodeResult:
    """Simulate one episode.

    Args:
        scene: the compiled world (:func:`~nomj.sim.scene.build_scene`).
        controller: an object with ``reset(task)`` and ``act(Observation) -> Action``.
        physics: physics parameters, applied to the model first.
        config: rates, limits, tolerances.
        sensor: optional ``sensor(scene, data, state_si) -> (visible bumps, detections dict)``;
            without one the controller sees every bump (full information).
        pedestrian_motion: optional ``f(t) -> (n_ped, 2)`` SI positions of the mocap pedestrians.
        progress: show a progress bar over simulated time.

    Returns:
        The :class:`EpisodeResult`: metrics, per-step records and every plan.
    """
    physics.apply(scene)
    model = scene.model
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    rng = np.random.default_rng(config.seed)
    units = scene.units
    L, v_scale = units.length, units.speed
    walls, bumps, _, target = task_geometry(scene.task)
    substeps = max(1, int(round(config.control_dt / model.opt.timestep)))
    control_dt = substeps * model.opt.timestep
    latency: list[np.ndarray] = []
    records: list[dict] = []
    plans: list[dict] = []
    replan_latencies: list[float] = []
    termination, fault, collision_with = "timeout", None, None
    min_clear = math.inf
    min_clear_with = None
    path_len = 0.0
    last_xy = None
    seen: dict[int, tuple[float, float]] = {}  # pedestrian -> (time, distance) of its first detection
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=round(config.max_time, 2), unit="sim s", desc="episode", leave=False)
    wall_t0 = time.perf_counter()
    try:
        controller.reset(scene.task)
    except Exception as exc:  # noqa: BLE001 - a controller fault is a recorded outcome
        termination, fault = "fault", f"{type(exc).__name__}: {exc}"
    step = 0
    while termination != "fault":
        t = data.time
        s_si = robot_state(scene, data)
        if not math.isfinite(float(data.qpos.sum() + data.qvel.sum())):
            termination = "nan"
            break
        xy = (float(s_si[0]), float(s_si[1]))
        if last_xy is not None:
            path_len += math.hypot(xy[0] - last_xy[0], xy[1] - last_xy[1])
        last_xy = xy
        contacts = robot_contacts(scene, data)
        gap, gap_with = min_clearance(scene, data, xy[0], xy[1])
        if gap < min_clear:
            min_clear, min_clear_with = gap, gap_with
        state_paper = [s_si[0] / L, s_si[1] / L, s_si[2], s_si[3] / v_scale]
        dist_goal = math.hypot(state_paper[0] - target[0], state_paper[1] - target[1])
        record = {"t": round(t, 6), "qpos": data.qpos.tolist(), "state": state_paper,
                  "dist_goal": dist_goal, "contacts": contacts,
                  "min_clearance": gap if gap_with is not None else None}
        if scene.pedestrian_mocap:
            record["pedestrians"] = data.mocap_pos[list(scene.pedestrian_mocap), :2].tolist()
        if contacts and config.stop_on_collision:
            collision_with = contacts[0][1]
            termination = "collision"
            records.append(record)
            break
        if dist_goal <= config.goal_tolerance:
            termination = "goal"
            records.append(record)
            break
        if config.stop_on_collision and not (-ROBOT_RADIUS <= xy[0] <= L + ROBOT_RADIUS
                                             and -ROBOT_RADIUS <= xy[1] <= L + ROBOT_RADIUS):
            termination = "left_arena"
            records.append(record)
            break
        if t >= config.max_time:
            records.append(record)
            break
        measured = s_si
        if physics.state_noise:
            measured = s_si.copy()
            measured[:3] += rng.normal(0.0, physics.state_noise, 3)
        if sensor is not None:
            visible, detections = sensor(scene, data, measured)
            for j in detections.get("visible", ()):
                if j not in seen:
                    c = data.mocap_pos[scene.pedestrian_mocap[j], :2]
                    seen[j] = (float(t), math.hypot(xy[0] - c[0], xy[1] - c[1]))
        else:
            visible, detections = bumps, {}
        state_obs = np.array(state_paper) if measured is s_si else units.state_to_paper(measured)
        obs = Observation(t=t, state=state_obs, state_si=measured, target=target,
                          walls=walls, bumps=tuple(visible), detections=detections)
        t_act = time.perf_counter()
        try:
            action = controller.act(obs)
        except Exception as exc:  # noqa: BLE001
            termination, fault = "fault", f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=3)}"
            records.append(record)
            break
        if action.replanned:
            replan_latencies.append(time.perf_counter() - t_act)
            if action.plan is not None:
                plans.append({"t": t, "step": step, **action.plan.to_dict()})
        cmd = np.asarray(action.wheel_speeds, dtype=float)
        if physics.control_noise:
            cmd = cmd + rng.normal(0.0, physics.control_noise, 2)
        latency.append(cmd)
        applied = latency.pop(0) if len(latency) > physics.latency_steps else np.zeros(2)
        data.ctrl[list(scene.wheel_actuators)] = applied
        record.update({"cmd": cmd.tolist(), "applied": applied.tolist(), "detections": detections,
                       "replanned": action.replanned, **{k: v for k, v in action.info.items() if _jsonable(v)}})
        records.append(record)
        if pedestrian_motion is not None and scene.pedestrian_mocap:
            pos = pedestrian_motion(t + control_dt)
            for j, mocap in enumerate(scene.pedestrian_mocap):
                data.mocap_pos[mocap, :2] = pos[j]
        mujoco.mj_step(model, data, nstep=substeps)
        step += 1
        if bar is not None and step % 25 == 0:
            bar.n = round(min(data.time, config.max_time), 2)
            bar.refresh()
    wall = time.perf_counter() - wall_t0
    if bar is not None:
        bar.close()
    final = records[-1] if records else None
    metrics: dict[str, Any] = {
        "termination": termination,
        "success": termination == "goal",
        "collision": termination == "collision",
        "collision_with": collision_with,
        "time_to_goal_s": float(data.time) if termination == "goal" else None,
        "sim_time_s": float(data.time),
        "path_length_m": path_len,
        "min_clearance_m": None if min_clear == math.inf else float(min_clear),
        "min_clearance_with": min_clear_with,
        "final_distance": final["dist_goal"] if final else None,
        "final_state": final["state"] if final else None,
        "control_steps": step,
        "wall_time_s": wall,
        "real_time_factor": float(data.time) / wall if wall > 0 else None,
        "replans": len(replan_latencies),
        "replan_latency_ms_p50": float(np.median(replan_latencies) * 1e3) if replan_latencies else None,
        "replan_latency_ms_p99": float(np.percentile(replan_latencies, 99) * 1e3) if replan_latencies else None,
        "fault": fault,
        "interaction": (len(seen) > 0) if sensor is not None else None,
        "pedestrians_seen": sorted(seen),
        "first_detection_t": min((v[0] for v in seen.values()), default=None),
        "first_detection_distance_m": min(seen.values())[1] if seen else None,
    }
    return EpisodeResult(metrics, records, plans, replan_latencies)


def _jsonable(v) -> bool:
    return isinstance(v, (int, float, str, bool, list, type(None)))


def write_run(run_dir, result: EpisodeResult, task, config: dict) -> Path:
    """``metrics.json``, ``episode.jsonl`` (one record per control step, then plans), ``config.json``."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "metrics.json").write_text(json.dumps(result.metrics, indent=2))
    with open(run_dir / "episode.jsonl", "w") as fh:
        for r in result.records:
            fh.write(json.dumps({"type": "step", **r}) + "\n")
        for p in result.plans:
            fh.write(json.dumps({"type": "plan", **p}) + "\n")
    (run_dir / "config.json").write_text(json.dumps({**config, "task": task.to_dict()}, indent=2, default=str))
    return run_dir


def read_run(run_dir):
    """(task, config, step records, plans) of a run directory written by :func:`write_run`."""
    run_dir = Path(run_dir)
    if not (run_dir / "episode.jsonl").is_file():
        raise ValueError(f"run_dir: {str(run_dir)!r} has no episode.jsonl (not a nomj run directory)")
    config = json.loads((run_dir / "config.json").read_text())
    steps, plans = [], []
    with open(run_dir / "episode.jsonl") as fh:
        for line in fh:
            r = json.loads(line)
            (steps if r.pop("type") == "step" else plans).append(r)
    return task_from_dict(config["task"]), config, steps, plans
