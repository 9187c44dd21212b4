"""Open-loop mismatch sweeps through ``mujoco.rollout``: many plans, many physics, no Python per step.

A plan executed *blind*: its wheel speeds are the differential-drive inverse kinematics of the
plan's own speed and steering rate (nominal wheel radius, no feedback), one command per physics
step, from the task's start. Each physics parameter set is one ``MjModel`` (the scene's model with
:meth:`~nomj.sim.physics.PhysicsParams.apply`, copied); ``mujoco.rollout.rollout`` runs every
(model, plan) pair in its C thread pool. The final deviation is the distance between the plan's
final predicted position and where the blind robot ended up.

:func:`python_rollout` steps the same models with the same commands one by one in Python: the
baseline of ``nomj bench rollout``, and the check that both give the same states.
"""

from __future__ import annotations

import copy
import time

import mujoco
import numpy as np

STATE = mujoco.mjtState.mjSTATE_FULLPHYSICS


def feedforward_wheels(plan, units, timestep: float, n_steps: int | None = None) -> np.ndarray:
    """``(n_steps, 2)`` wheel speeds (rad/s) replaying ``plan`` blind at the physics rate."""
    from nomj.sim.tracking import diff_drive_ik

    T_si = float(units.to_si_time(plan.horizon))
    n = int(round(T_si / timestep)) if n_steps is None else n_steps
    t = (np.arange(n) + 0.5) * timestep  # the command of step k acts over [k dt, (k+1) dt]
    tau = units.to_paper_time(t)
    grid = np.arange(len(plan.states)) * plan.dt
    v = np.interp(tau, grid, plan.states[:, 3]) * units.speed
    k = np.minimum((tau / plan.dt).astype(int), len(plan.controls) - 1)
    omega = plan.controls[k, 0] / units.time
    wheels = np.stack([diff_drive_ik(vi, wi) for vi, wi in zip(v, omega)])
    wheels[t > T_si] = 0.0
    return wheels


def physics_models(scene, params_list) -> list:
    """One ``MjModel`` per parameter set (one timestep for all: rollout shares the step grid)."""
    steps = {p.timestep for p in params_list}
    if len(steps) > 1:
        raise ValueError(f"physics.timestep: a rollout batch needs one timestep, got {sorted(steps)}")
    models = []
    for p in params_list:
        p.apply(scene)
        models.append(copy.copy(scene.model))
    from nomj.sim.physics import NOMINAL

    NOMINAL.apply(scene)  # leave the scene nominal
    return models


def initial_state(model) -> np.ndarray:
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    s = np.zeros(mujoco.mj_stateSize(model, STATE))
    mujoco.mj_getState(model, data, s, STATE)
    return s


def rollout_open_loop(models, wheels: np.ndarray, nthread: int = 2):
    """``(n_models, n_steps, nstate)`` states of every model replaying ``wheels`` (``(n_steps, 2)``
    or per model ``(n_models, n_steps, 2)``) from each model's initial state."""
    from mujoco import rollout

    x0 = np.stack([initial_state(m) for m in models])
    ctrl = np.broadcast_to(wheels, (len(models),) + wheels.shape[-2:]).astype(float)
    datas = [mujoco.MjData(models[0]) for _ in range(max(1, nthread))]
    state, _ = rollout.rollout(list(models), datas, x0, np.ascontiguousarray(ctrl))
    return state


def python_rollout(models, wheels: np.ndarray):
    """The same as :func:`rollout_open_loop`, one ``mj_step`` at a time in Python."""
    ctrl = np.broadcast_to(wheels, (len(models),) + wheels.shape[-2:])
    out = np.zeros((len(models), ctrl.shape[1], mujoco.mj_stateSize(models[0], STATE)))
    for b, m in enumerate(models):
        d = mujoco.MjData(m)
        mujoco.mj_setState(m, d, initial_state(m), STATE)
        for k in range(ctrl.shape[1]):
            d.ctrl[:] = ctrl[b, k]
            mujoco.mj_step(m, d)
            mujoco.mj_getState(m, d, out[b, k], STATE)
    return out


def final_deviation(state: np.ndarray, plan, units) -> np.ndarray:
    """Distance (m) from the plan's final predicted position to each rollout's final position."""
    xy = state[:, -1, 1:3]  # FULLPHYSICS state: time, then qpos (the free joint's x, y first)
    return np.hypot(*(xy - plan.states[-1, :2] * units.length).T)


def bench_rollout(
    n_plans: int = 1000, n_params: int = 10, seed: int = 7000, nthread: int = 2, progress: bool = True
) -> dict:
    """``n_plans`` (plan, physics) pairs: ``n_plans / n_params`` operator plans of
    ``delivery-onpath-v1`` tasks, each under ``n_params`` parameter sets of the friction, mass and
    wheel-radius axes; through ``mujoco.rollout`` and stepped in Python, same run, same states."""
    from tqdm import tqdm

    from nomj.eval.episode.runner import make_planner
    from nomj.eval.episode.spec import EpisodeSpec, planning_view, sample_task
    from nomj.eval.sweeps.stress import AXES
    from nomj.sim.physics import PhysicsParams
    from nomj.sim.scene import build_scene
    from nomj.units import DEFAULT_UNITS as U

    sets = [PhysicsParams()]
    for name, field in (("friction", "floor_friction"), ("mass", "mass_scale"), ("wheel_radius", "wheel_radius_error")):
        sets += [PhysicsParams(**{field: v}) for v in AXES[name].levels[1:]]
    sets = sets[:n_params]
    n_tasks = max(1, n_plans // len(sets))
    spec = EpisodeSpec(video=False)
    planner = make_planner(spec)
    view = planning_view(spec)
    t_roll = t_py = 0.0
    steps = 0
    max_diff = 0.0
    dev = np.zeros((n_tasks, len(sets)))
    for i in tqdm(range(n_tasks), desc="plans", disable=not progress):
        s = EpisodeSpec(seed=seed + i, video=False)
        _, task = sample_task(s)
        plan = planner(view(task))
        scene = build_scene(task, U)
        models = physics_models(scene, sets)
        wheels = feedforward_wheels(plan, U, models[0].opt.timestep)
        t0 = time.perf_counter()
        a = rollout_open_loop(models, wheels, nthread)
        t1 = time.perf_counter()
        b = python_rollout(models, wheels)
        t2 = time.perf_counter()
        t_roll += t1 - t0
        t_py += t2 - t1
        steps += len(models) * len(wheels)
        max_diff = max(max_diff, float(np.abs(a[..., 1:] - b[..., 1:]).max()))
        dev[i] = final_deviation(a, plan, U)
    return {
        "plans": n_tasks * len(sets),
        "tasks": n_tasks,
        "param_sets": [p.__dict__ for p in sets],
        "physics_steps": steps,
        "rollout_s": t_roll,
        "python_s": t_py,
        "speedup": t_py / t_roll,
        "nthread": nthread,
        "rollout_us_per_step": t_roll / steps * 1e6,
        "python_us_per_step": t_py / steps * 1e6,
        "max_state_difference": max_diff,
        "final_deviation_m_median": np.median(dev, 0).tolist(),
        "seed": seed,
    }


def format_rollout(r: dict) -> str:
    lines = [
        f"nomj bench rollout: {r['plans']} open-loop (plan, physics) pairs = {r['tasks']} operator plans x "
        f"{len(r['param_sets'])} parameter sets, {r['physics_steps']:,} physics steps",
        f"  mujoco.rollout ({r['nthread']} threads): {r['rollout_s']:.1f} s ({r['rollout_us_per_step']:.1f} us/step)",
        f"  Python mj_step loop:      {r['python_s']:.1f} s ({r['python_us_per_step']:.1f} us/step)",
        f"  speedup {r['speedup']:.2f}x (same run, same models and commands; largest state difference "
        f"{r['max_state_difference']:.1e})",
        "  median final deviation of the blind plan (m) per parameter set:",
    ]
    for p, d in zip(r["param_sets"], r["final_deviation_m_median"]):
        changed = {
            k: v
            for k, v in p.items()
            if v
            != {
                "floor_friction": 1.0,
                "mass_scale": 1.0,
                "wheel_radius_error": 0.0,
                "actuator_gain": 1.0,
                "force_limit": 4.0,
                "timestep": 0.005,
            }[k]
        }
        lines.append(f"    {changed or 'nominal'}: {d:.3f}")
    return "\n".join(lines)
