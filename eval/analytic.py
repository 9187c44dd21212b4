"""Closed-loop MPC in the analytic unicycle model (paper Algorithm ``mpc_inference`` verbatim).

Before MuJoCo: every Δt the planner sees the walls and the pedestrians within ``‖c − x‖∞ ≤ R``,
returns ``(u_k, T_k)``, and the first Δt of its controls is applied to the Euler model exactly
(no tracking, no contacts). An episode succeeds within δ of the target position (checked at every sub-step; nomj's δ is on
the position, 0.03 = 0.3 m, where Algorithm ``mpc_inference`` writes the full-state norm), fails on a collision
(the robot disc of radius r against the real walls or a pedestrian's 1.5σ disc) or when the time
runs out. This isolates the planner from the physics: a controller that fails here will fail in
MuJoCo too.
"""

from __future__ import annotations

import math

import numpy as np

from nomj.problems import DeliveryTask
from nomj.sim.scene import ROBOT_RADIUS, robot_view
from nomj.units import DEFAULT_UNITS


def analytic_episode(task: DeliveryTask, planner, dynamics, replan_every: float = 0.04, radius: float = 0.15,
                     tolerance: float = 0.03, max_time: float = 6.0, sub_steps: int = 8, fallback=None,
                     keep_better: bool = False, view=None) -> dict:
    """One analytic MPC episode; returns success, termination, time, replans, T predictions.

    ``fallback``: the safety layer of :class:`~nomj.controllers.mpc.SafeNOMPC` — a planner asked,
    warm-started, when the first plan's predicted states enter an obstacle of the view.
    ``keep_better``: the controllers' option of the same name (follow the previous plan's tail
    when it costs less than the new plan under the current view).
    """
    from nomj.controllers.mpc import heading_near_target, plan_collides, plan_costs, shift_plan
    r_robot = ROBOT_RADIUS / DEFAULT_UNITS.length
    view_of = view or robot_view
    x = np.asarray(task.x0, dtype=float)
    target = np.asarray(task.target)
    t, replans, horizons, kept, prev = 0.0, 0, [], 0, None
    path = [x.copy()]
    while t < max_time:
        if math.hypot(*(x[:2] - target[:2])) <= tolerance:
            return {"termination": "goal", "success": True, "time": t, "replans": replans, "kept": kept, "horizons": horizons,
                    "path": np.array(path)}
        visible = tuple(b for b in task.bumps if max(abs(b.center[0] - x[0]), abs(b.center[1] - x[1])) <= radius)
        seen = DeliveryTask(tuple(heading_near_target(x, target)), task.target, task.walls, visible)
        view = view_of(seen)
        new = planner(view)
        if keep_better and prev is not None:
            tail = shift_plan(prev, replan_every)
            c_new, c_tail = plan_costs(planner.problem, view, [new, tail])
            if c_tail < c_new:
                new, kept = tail, kept + 1
        plan = prev = new
        if fallback is not None and plan_collides(view, plan):
            safe = fallback(view, warm_start=plan)
            if safe.success and not plan_collides(view, safe):
                plan = safe
        replans += 1
        horizons.append(plan.horizon)
        # apply the first Δt of the plan's piecewise-constant controls, finely sub-stepped
        h = replan_every / sub_steps
        for i in range(sub_steps):
            k = min(int((i + 0.5) * h / plan.dt), len(plan.controls) - 1)
            x = x + h * np.asarray(dynamics(x[None], plan.controls[k][None]))[0]
            path.append(x.copy())
            if math.hypot(*(x[:2] - target[:2])) <= tolerance:  # checked at every sub-step, as MuJoCo's runner does
                return {"termination": "goal", "success": True, "time": t + (i + 1) * h, "replans": replans, "kept": kept,
                        "horizons": horizons, "path": np.array(path)}
            hit = _collision(x, task, r_robot)
            if hit:
                return {"termination": "collision", "success": False, "collision_with": hit, "time": t,
                        "replans": replans, "kept": kept, "horizons": horizons, "path": np.array(path)}
        t += replan_every
    return {"termination": "timeout", "success": False, "time": t, "replans": replans, "kept": kept, "horizons": horizons,
            "path": np.array(path)}


def _collision(x, task, r_robot) -> str | None:
    for i, w in enumerate(task.walls):
        if w.distance(x[:2]) < r_robot:
            return f"wall_{i}"
    for j, b in enumerate(task.bumps):
        if math.hypot(x[0] - b.center[0], x[1] - b.center[1]) < r_robot + 1.5 * b.sigma:
            return f"ped_{j}"
    return None


def analytic_eval(planner, tasks, progress: bool = True, **kwargs) -> dict:
    from tqdm import tqdm

    import torch

    from nomj.problems import UNICYCLE

    def dyn(x, u):
        return UNICYCLE(torch.as_tensor(x), torch.as_tensor(u)).numpy()

    eps = [analytic_episode(t, planner, dyn, **kwargs)
           for t in tqdm(tasks, desc="analytic MPC", leave=False, disable=not progress)]
    n = len(eps)
    return {"episodes": n, "success_rate": sum(e["success"] for e in eps) / n,
            "collision_rate": sum(e["termination"] == "collision" for e in eps) / n,
            "timeout_rate": sum(e["termination"] == "timeout" for e in eps) / n,
            "mean_time": float(np.mean([e["time"] for e in eps if e["success"]])) if any(e["success"] for e in eps) else None,
            "episodes_detail": eps}
