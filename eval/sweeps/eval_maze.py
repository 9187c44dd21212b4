"""``nomj eval maze``: maze episodes in MuJoCo as a sweep, and the obstacle loss of plans.

The controllers (:class:`~nomj.controllers.maze.MazeOpenLoop`, :class:`~nomj.controllers.maze.MazeReplanner`)
and :func:`~nomj.controllers.maze.wall_crossing` live in :mod:`nomj.controllers.maze`.
"""

from __future__ import annotations

import numpy as np
import torch


def obstacle_loss(problem, task, states, horizon: float) -> float:
    """``∫ B(x) dt`` along the plan's Euler states (left-point rule, the cost's quadrature)."""
    from nomj.problems.ops import TorchOps

    env = problem.tensors([task], dtype=torch.float64)
    x = torch.as_tensor(np.asarray(states, dtype=float)[None, :-1])
    B = problem.barrier(0.0, x, env, TorchOps)
    dt = horizon / (len(states) - 1)
    return float(B.sum() * dt)


# ---- nomj eval maze ---------------------------------------------------------------------------
def evaluate(controllers, episodes: int, seed: int, base, out_dir, progress: bool = True, **sweep) -> dict:
    """Maze episodes in MuJoCo as a sweep (:mod:`nomj.eval.sweeps.runner`): one row per episode;
    ``sweep``: :func:`~nomj.eval.sweeps.runner.run_sweep`'s options (workers, backend, address, resume)."""
    import dataclasses

    from nomj.eval.sweeps.runner import nominal_sweep

    base = dataclasses.replace(base, video=False)
    rows = nominal_sweep("eval maze", controllers, episodes, seed, base, out_dir, progress=progress, **sweep)
    return {
        "rows": rows,
        "summary": {c: summarize([r for r in rows if r["controller"] == c]) for c in controllers},
        "episodes": episodes,
        "seed": seed,
        "family": base.family,
    }


def summarize(rows) -> dict:
    """A controller's maze rows in the summaries' one vocabulary (:mod:`nomj.metrics`:
    :func:`~nomj.metrics.summary_name`), the row fields by their declared aggregates."""
    from nomj.eval.board.report import wilson
    from nomj.metrics import ci_name, ending_counts, summary

    n = len(rows)
    k = sum(bool(r["success"]) for r in rows)
    crossing = [r for r in rows if (r.get("plan_wall_crossings") or 0) > 0]
    ends = ending_counts(rows)
    return {
        "episodes": n,
        "success": k / n if n else 0.0,
        ci_name("success"): wilson(k, n),
        # a maze has walls alone: its collisions are collisions_wall
        **{e: ends[e] for e in ("collisions_wall", "collisions_pedestrian", "timeouts", "faults")},
        "episodes_with_crossing_plans": len(crossing),
        **summary(rows, ("time_to_goal_s",)),
        # rows with a real-time factor of 0 (an episode that ended at its start) are left out
        **summary([r for r in rows if r.get("real_time_factor")], ("real_time_factor",)),
        **summary(rows, ("gap_max_m",)),
    }


def markdown(report: dict) -> str:
    lines = [
        f"nomj eval maze: {report['family']} in MuJoCo, {report['episodes']} seeded mazes (seeds {report['seed']}.."
        f"{report['seed'] + report['episodes'] - 1}); success = reach the goal room's centre within δ = 0.3 m "
        "without touching a wall",
        "",
        "| controller | success [95 % CI] | wall collisions | timeouts | faults | episodes with a plan crossing a wall "
        "| time to goal s | plan gap m (median of max) | RTF |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for c, m in report["summary"].items():
        lo, hi = m["success_ci"]
        t = "-" if m["time_to_goal_s"] is None else f"{m['time_to_goal_s']:.1f}"
        g = "-" if m["median_gap_max_m"] is None else f"{m['median_gap_max_m']:.3f}"
        r = "-" if m["median_real_time_factor"] is None else f"{m['median_real_time_factor']:.0f}"
        lines.append(
            f"| {c} | {100 * m['success']:.0f} % [{100 * lo:.0f}, {100 * hi:.0f}] | {m['collisions_wall']} | "
            f"{m['timeouts']} | {m['faults']} | {m['episodes_with_crossing_plans']} | {t} | {g} | {r} |"
        )
    return "\n".join(lines)
