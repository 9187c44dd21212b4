"""Run one episode: a :class:`~nomj.sim.simulation.Simulation` driven by a controller.

The driver knows the sim interface only: it hands a controller an :class:`Observation` every
control period and applies the wheel speeds of the returned :class:`Action`. What a controller
does inside (track a fixed plan, replan with an operator or an NLP) is its own business. Each of
its calls runs under guard (:mod:`nomj.sim.guard`); in ``measured`` and ``modelled`` compute a
call's cost delays when its command takes effect. The :class:`TaskInfo` a controller gets is a copy.
"""

from __future__ import annotations

import contextlib
import copy
import gc
import math
import time

import numpy as np

from nomj.api.types import TaskInfo, known_task, robot_limits

from .guard import ControllerFault, Guard, user_interrupts
from .handoff import accept
from .measures import plan_gaps
from .physics import CLEAN, NOMINAL, Disturbances, PhysicsParams
from .scene import Scene
from .simulation import EpisodeConfig, EpisodeResult, Simulation


@contextlib.contextmanager
def young_gc():
    """Python's cyclic garbage collector looks only at the objects made inside the block.

    A process that has imported torch holds ~290,000 container objects; a full collection walks
    them all, and an episode's allocations (a record a step) set such collections off now and then.
    Freezing the objects alive at entry keeps those pauses out of the episode (up to ~17 % of an
    episode's time, never a loss: docs/results.md, "The young-generation collector").
    ``gc.freeze()`` sets the objects alive at entry aside for the block; ``gc.unfreeze()`` puts
    them back at exit, so a cycle that became garbage is still collected afterwards — nothing
    leaks. Inside a block (or after a caller's own ``gc.freeze()``) it does nothing.
    """
    if gc.get_freeze_count():  # already inside one (or the caller froze): leave the freeze to it
        yield
        return
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()


def run_episode(
    scene: Scene,
    controller,
    physics: PhysicsParams = NOMINAL,
    config: EpisodeConfig = EpisodeConfig(),
    sensor=None,
    pedestrian_motion=None,
    progress: bool = False,
    disturbances: Disturbances = CLEAN,
    task_info=None,
    name: str | None = None,
) -> EpisodeResult:
    """Simulate one episode: a :class:`Simulation` driven by a controller.

    Args:
        scene: the compiled world (:func:`~nomj.sim.scene.build_scene`).
        controller: a :class:`nomj.api.Controller`: ``reset(TaskInfo)``, ``act(Observation) -> Action``.
        physics: the model's mismatch, applied to the model first.
        config: rates, limits, tolerances.
        sensor: optional ``sensor(scene, data, state_si) -> (visible bumps, detections dict)``;
            without one the controller sees every bump (full information).
        pedestrian_motion: optional ``f(t) -> (n_ped, 2)`` SI positions of the mocap pedestrians.
        progress: show a progress bar over simulated time.
        disturbances: the loop's mismatch (delays, noise, dropout, pushes, patches).
        task_info: what the controller is told at reset (:func:`nomj.eval.episode.runner.task_info`);
            default: a :class:`nomj.api.TaskInfo` of the scene's task, its pedestrians only
            without a sensor. The controller gets a copy.
        name: the controller as fault messages name it (default: its class name).

    Returns:
        The :class:`EpisodeResult`: metrics (with the plan-vs-physics gap), per-step records and
        every plan.
    """
    with young_gc():
        return _run_episode(
            scene, controller, physics, config, sensor, pedestrian_motion, progress, disturbances, task_info, name
        )


def _run_episode(
    scene, controller, physics, config, sensor, pedestrian_motion, progress, disturbances, task_info, name
):
    sim = Simulation(scene, physics, disturbances, config, sensor, pedestrian_motion)
    plans: list[dict] = []
    plan_states: list = []  # the plans' own state arrays, for plan_gaps
    replan_latencies: list[float] = []
    step_s: list[float] = []
    delays: list[float] = []  # measured / modelled: seconds each command took to take effect
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=round(config.max_time, 2), unit="sim s", desc="episode", leave=False)
    wall_t0 = time.perf_counter()
    obs = sim.reset()
    if task_info is None:
        task_info = TaskInfo(
            family="",
            task=known_task(scene.task, full=sensor is None),
            sensing=getattr(sensor, "kind", "full"),
            sensing_radius=getattr(sensor, "radius", 0.0),
            robot=robot_limits(),
            units=scene.units,
            control_dt=config.control_dt,
            max_time=config.max_time,
            goal_tolerance=config.goal_tolerance,
            seed=config.seed,
        )
    guard = Guard(name or type(controller).__name__, config.call_limit)
    misses = 0
    with user_interrupts(), guard:
        try:  # the controller's own copy of what it is told
            guard.call("reset", _reset, controller, copy.deepcopy(task_info))
        except ControllerFault as fault:
            sim.end_with_fault(_fault_text(fault))
            obs = None
        if obs is not None:
            misses = _drive(
                sim, controller, guard, config, obs, plans, plan_states, replan_latencies, step_s, delays, bar
            )
    measured = config.compute != "free"
    wall = time.perf_counter() - wall_t0
    if bar is not None:
        bar.close()
    metrics = sim.metrics()
    metrics.update(
        {
            "wall_time_s": wall,
            "real_time_factor": metrics["sim_time_s"] / wall if wall > 0 else None,
            "replans": len(replan_latencies),
            "plans": len(plans),
            "replan_ms_p50": float(np.median(replan_latencies) * 1e3) if replan_latencies else None,
            "replan_ms_p99": float(np.percentile(replan_latencies, 99) * 1e3) if replan_latencies else None,
            # the controller's compute per control step (every act call), the figure a real-time budget meets
            "step_ms_p50": float(np.median(step_s) * 1e3) if step_s else None,
            "step_ms_p99": float(np.percentile(step_s, 99) * 1e3) if step_s else None,
            "compute": config.compute,
            "compute_scale": config.compute_scale,
            # measured compute: the delay with which commands took effect, and the calls that outlasted a period
            "delay_ms_p50": float(np.median(delays) * 1e3) if delays else None,
            "delay_ms_p99": float(np.percentile(delays, 99) * 1e3) if delays else None,
            "deadline_misses": misses if measured else None,
            **plan_gaps(sim.records, plans, scene.units, plan_states),
        }
    )
    return EpisodeResult(metrics, sim.records, plans, replan_latencies)


def _reset(controller, info):  # looked up inside the guard: even the attribute is the controller's code
    controller.reset(info)


def _act(controller, obs):
    return controller.act(obs)


def _fault_text(fault: ControllerFault) -> str:
    return f"{fault}\n{fault.detail}" if fault.detail else str(fault)


def _drive(sim, controller, guard, config, obs, plans, plan_states, replan_latencies, step_s, delays, bar) -> int:
    """The control loop of :func:`run_episode`: each period the controller's ``act`` (guarded), its
    answer read into the harness's own data, the world stepped (under ``measured``/``modelled``
    compute, on the previous command while the controller computed). Returns the deadline misses."""
    from nomj.compute import take

    measured = config.compute != "free"  # the world goes on while the controller computes
    misses = 0  # measured / modelled: act calls whose compute outlasted a control period
    last_cmd = [0.0, 0.0]  # what the wheels do while the controller is busy (at rest: brake)
    while obs is not None:
        take()  # the work meter counts this call's work only
        t_act = time.perf_counter()
        try:
            action = guard.call(("act", sim.steps, obs.t), _act, controller, obs)
            wall = time.perf_counter() - t_act
            work = take()
            if work and not all(isinstance(v, (int, float)) and 0 <= v < math.inf for v in work.values()):
                # nomj's parts count up; only a controller's own count() can make a count negative or infinite
                bad = {k: v for k, v in work.items() if not (isinstance(v, (int, float)) and 0 <= v < math.inf)}
                raise ControllerFault(
                    f"controller {guard.name}: act at step {sim.steps} counted work that is not a count >= 0: {bad}"
                )
            wheels, plan, states, replanned, info, clip = guard.call(("act", sim.steps, obs.t), accept, action)
        except ControllerFault as fault:
            sim.end_with_fault(_fault_text(fault))
            break
        step_s.append(wall)
        record = sim.records[-1]
        record["act_s"] = wall
        if work:
            record["work"] = work
        if replanned:
            replan_latencies.append(wall)
            if plan is not None:
                plans.append({"t": obs.t, "step": sim.steps, **plan})
                plan_states.append(states)
        record["replanned"] = replanned
        late = 0
        if measured:  # the world went on while the controller computed
            cost = wall if config.compute == "measured" else config.compute_model.cost(work, replanned)
            busy = cost * config.compute_scale
            delays.append(busy)
            record["compute_s"] = busy
            misses += busy > sim.control_dt
            while busy >= sim.control_dt and obs is not None:  # whole periods on the previous command
                sim.records[-1]["busy"] = True
                obs = sim.step(last_cmd, clip=True)
                busy -= sim.control_dt
            if obs is None:
                break
            late = int(math.ceil(busy / sim.model.opt.timestep - 1e-9))
        obs = sim.step(wheels, info, clip=clip, late_substeps=late)
        if sim.termination != "fault":
            lo, hi = sim._ctrl_range  # np.clip of two numbers costs more than the clamps
            c0, c1 = sim.last_command  # the command step() parsed, before any command noise
            last_cmd = [min(max(c0, lo), hi), min(max(c1, lo), hi)]
        if bar is not None and sim.steps % 25 == 0:
            bar.n = round(min(sim.data.time, config.max_time), 2)
            bar.refresh()
    return misses
