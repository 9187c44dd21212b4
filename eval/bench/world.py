"""``nomj bench world``: does MuJoCo execute analytic plans, how fast, and how fast does it render?

Three measurements, one run:

* **tracking** — seeded unicycle tasks, the shipped operator's plans (or IPOPT's) replayed
  open-loop under nominal physics; the distance between MuJoCo's robot position at the plan's
  horizon and the analytic Euler rollout's final position, in % of the arena;
* **real-time factor** — simulated seconds per wall second without rendering, for the robot
  driving in a 9×9 maze scene (walls as boxes, contacts on), full episode loop included;
* **video** — frames per second of 640×480 rendering with overlays through the selected backend.
"""

from __future__ import annotations

import time

import numpy as np


def tracking_errors(n_plans: int = 20, seed: int = 0, planner: str = "operator", progress: bool = True) -> dict:
    from tqdm import tqdm

    from nomj.controllers.open_loop import OpenLoop
    from nomj.eval.episode.runner import make_planner
    from nomj.eval.episode.spec import EpisodeSpec
    from nomj.problems import make
    from nomj.sim.driver import run_episode
    from nomj.sim.scene import build_scene
    from nomj.sim.simulation import EpisodeConfig
    from nomj.units import DEFAULT_UNITS

    problem = make("unicycle")
    plan_fn = make_planner(EpisodeSpec(family="unicycle-v1", controller="open-loop", planner=planner))
    errors, rtfs = [], []
    horizon_s = float(DEFAULT_UNITS.to_si_time(problem.config.horizon))
    for task in tqdm(problem.sample_tasks(n_plans, seed), desc="tracking", disable=not progress, leave=False):
        ctrl = OpenLoop(plan_fn)
        scene = build_scene(task)
        res = run_episode(
            scene, ctrl, config=EpisodeConfig(max_time=horizon_s, stop_on_collision=False, goal_tolerance=1e-9)
        )
        end = ctrl.plan.states[-1, :2] * DEFAULT_UNITS.length
        errors.append(float(np.linalg.norm(np.array(res.records[-1]["qpos"][:2]) - end)))
        rtfs.append(res.metrics["real_time_factor"])
    e = np.array(errors) / DEFAULT_UNITS.length * 100
    return {
        "plans": n_plans,
        "planner": planner,
        "max_error_pct_arena": float(e.max()),
        "mean_error_pct_arena": float(e.mean()),
        "max_error_m": float(max(errors)),
        "all_within_2pct": bool(e.max() <= 2.0),
    }


def maze_real_time_factor(seconds: float = 60.0, seed: int = 0) -> dict:
    from nomj.controllers.open_loop import OpenLoop
    from nomj.plan import Plan
    from nomj.problems import UNICYCLE, DeliveryTask, make
    from nomj.sim.driver import run_episode
    from nomj.sim.scene import build_scene
    from nomj.sim.simulation import EpisodeConfig

    maze = make("maze9").sample_tasks(1, seed)[0]
    # the robot weaves through the maze's bottom corridor region; collisions are allowed (timing only)
    x0 = (0.06, 0.06, 0.0, 0.0)
    n = 120
    u = np.zeros((n, 2))
    u[:10, 1] = 3.0
    u[:, 0] = 2.0 * np.sin(np.linspace(0, 6 * np.pi, n))
    plan = Plan(controls=u, states=UNICYCLE.rollout_numpy(x0, u, 3.0 / n), horizon=3.0)
    task = DeliveryTask(x0, (0.95, 0.95, 0.0, 0.0), maze.walls)
    scene = build_scene(task)
    cfg = EpisodeConfig(max_time=seconds, stop_on_collision=False, goal_tolerance=1e-9)
    res = run_episode(scene, OpenLoop(plan=plan), config=cfg)
    return {
        "scene": f"maze9 seed {seed}: {len(maze.walls)} wall boxes, ngeom {scene.model.ngeom}",
        "sim_s": res.metrics["sim_time_s"],
        "wall_s": res.metrics["wall_time_s"],
        "real_time_factor": res.metrics["real_time_factor"],
        "control_dt_s": cfg.control_dt,
        "timestep_s": float(scene.model.opt.timestep),
    }


def video_fps(frames: int = 60, width: int = 640, height: int = 480) -> dict:
    from nomj.render import EpisodeRenderer, select_gl_backend

    backend = select_gl_backend()
    from nomj.controllers.open_loop import OpenLoop
    from nomj.planners import NLPPlanner
    from nomj.problems import make
    from nomj.sim.driver import run_episode
    from nomj.sim.scene import build_scene
    from nomj.sim.simulation import EpisodeConfig

    problem = make("unicycle")
    task = problem.sample_tasks(1, 0)[0]
    scene = build_scene(task)
    res = run_episode(scene, OpenLoop(NLPPlanner(problem)), config=EpisodeConfig(max_time=20.0, goal_tolerance=1e-9))
    recs = res.records
    xy = np.array([r["qpos"][:2] for r in recs])
    plan_xy = np.asarray(res.plans[0]["states"])[:, :2] * scene.units.length
    idx = np.linspace(0, len(recs) - 1, frames).astype(int)
    with EpisodeRenderer(scene, width, height) as er:
        er.frame(recs[0]["qpos"])  # warm-up (shader compilation)
        t0 = time.perf_counter()
        for i in idx:
            er.frame(
                recs[i]["qpos"],
                path_xy=xy[: i + 1],
                plan_xy=plan_xy,
                target_xy=np.array(task.target[:2]) * scene.units.length,
            )
        el = time.perf_counter() - t0
    return {"backend": backend, "frames": frames, "size": f"{width}x{height}", "fps": frames / el}


def bench_world(n_plans: int = 20, planner: str = "operator", progress: bool = True) -> dict:
    return {
        "tracking": tracking_errors(n_plans, planner=planner, progress=progress),
        "maze_rtf": maze_real_time_factor(),
        "video": video_fps(),
    }


def format_world(r: dict) -> str:
    t, m, v = r["tracking"], r["maze_rtf"], r["video"]
    return "\n".join(
        [
            "nomj bench world",
            f"tracking: {t['plans']} unicycle plans ({t['planner']}) replayed open-loop, nominal physics: final "
            f"position vs analytic rollout max {t['max_error_pct_arena']:.2f} % of the arena "
            f"({t['max_error_m']:.3f} m), mean {t['mean_error_pct_arena']:.2f} %; all within 2 %: {t['all_within_2pct']}",
            f"real-time factor (no rendering), {m['scene']}: {m['real_time_factor']:.0f}x "
            f"({m['sim_s']:.0f} sim s in {m['wall_s']:.2f} s; timestep {m['timestep_s']} s, control {m['control_dt_s']} s)",
            f"video: {v['fps']:.1f} fps at {v['size']} via MUJOCO_GL={v['backend']} ({v['frames']} frames with overlays)",
        ]
    )
