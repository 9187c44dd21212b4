"""``nomj eval delivery``: closed-loop controllers on the same seeded delivery tasks.

For every seed the task (walls, pedestrians, start, target) is the same for every controller.
Per episode: success, collision (and with what), time to goal, path length, minimum clearance,
executed cost J, replan latencies, real-time factor, and the score
``success · T*_NLP / T_achieved``, where ``T*_NLP`` is the optimal terminal time of the
full-information free-time NLP (IPOPT, best of 4 starts) on the robot's view of the task.
"""

from __future__ import annotations

import csv
import dataclasses
import json
from pathlib import Path

from nomj.config import stamped_dir


def evaluate(
    controllers,
    episodes: int,
    seed: int = 0,
    base=None,
    progress: bool = True,
    out_dir=None,
    video: bool = False,
    **sweep,
) -> dict:
    """``episodes`` seeded episodes per controller, as a nominal sweep (:mod:`nomj.eval.sweeps.runner`):
    every finished episode is a row of ``out_dir/rows.jsonl`` at once, and a re-run resumes.
    ``sweep``: :func:`~nomj.eval.sweeps.runner.run_sweep`'s options (workers, backend, address, resume).
    Returns the rows and a summary per controller."""
    from nomj.eval.episode.spec import EpisodeSpec
    from nomj.eval.sweeps.runner import nominal_sweep

    base = base or EpisodeSpec()
    base = dataclasses.replace(base, video=video)
    if episodes < 1:
        raise ValueError(f"episodes: must be >= 1, got {episodes}")
    if not controllers:
        raise ValueError("controller: no controller given")
    out_dir = stamped_dir(out_dir, "eval", "delivery")
    rows = nominal_sweep("eval delivery", controllers, episodes, seed, base, out_dir, progress=progress, **sweep)
    summary = {name: summarize([r for r in rows if r["controller"] == name]) for name in controllers}
    return {
        "rows": rows,
        "summary": summary,
        "episodes": episodes,
        "seed": seed,
        "spec": dataclasses.asdict(base),
        "out_dir": str(out_dir),
    }


def summarize(rows) -> dict:
    """Rates and means of a controller's rows (fault rows count as failures) in the summaries' one
    vocabulary (:mod:`nomj.metrics`: :func:`~nomj.metrics.summary_name`), each row field by its
    declared aggregate: replan latency is the median of the episodes' medians and the 99th
    percentile of their 99th percentiles."""
    from nomj.metrics import COLLISION, aggregate, ending_counts, summary

    n = len(rows)
    met = [r for r in rows if r.get("interaction")]
    return {
        "episodes": n,
        "success": aggregate("success", rows) if n else 0.0,
        COLLISION: sum(r["termination"] == "collision" for r in rows) / n if n else 0.0,
        # episodes in which a pedestrian became visible (None with full information: nothing is sensed)
        "interaction": aggregate("interaction", rows),
        "interactions": len(met),
        "success_with_interaction": aggregate("success", met),
        **ending_counts(rows),
        **summary(rows, ("time_to_goal_s", "path_length_m", "min_clearance_m", "executed_cost", "score")),
        **summary(rows, ("gap_max_m", "replan_ms_p50", "replan_ms_p99", "real_time_factor")),
        **summary(rows, ("fallbacks", "safety_calls", "kept_previous", "cold_restarts")),
    }


def markdown(report: dict) -> str:
    s = report["summary"]
    head = (
        "| controller | success | interaction | success with interaction | collisions (wall / ped) | "
        "left room | timeouts | faults | time to goal s | path m | min clearance m (median) | executed J | score | "
        "plan gap m (median of max) | replan ms p50 | p99 | RTF |"
    )
    lines = [
        f"nomj eval delivery: {report['spec']['family']}, {report['episodes']} seeded episodes (seeds "
        f"{report['seed']}..{report['seed'] + report['episodes'] - 1}), sensing {report['spec']['sensing']}, "
        f"R = {report['spec']['sensing_radius']}",
        "",
        head,
        "|" + "---|" * 17,
    ]

    def f(v, fmt):
        return "-" if v is None else format(v, fmt)

    for name, m in s.items():
        inter = "-" if m["interaction"] is None else f"{100 * m['interaction']:.0f} %"
        inter_s = (
            "-"
            if m["success_with_interaction"] is None
            else f"{100 * m['success_with_interaction']:.0f} % of {m['interactions']}"
        )
        lines.append(
            f"| {name} | {100 * m['success']:.0f} % | {inter} | {inter_s} | "
            f"{100 * m['collision']:.0f} % ({m['collisions_wall']} / {m['collisions_pedestrian']}) | "
            f"{m['left_arena']} | {m['timeouts']} | {m['faults']} | "
            f"{f(m['time_to_goal_s'], '.1f')} | {f(m['path_length_m'], '.2f')} | "
            f"{f(m['median_min_clearance_m'], '.3f')} | {f(m['executed_cost'], '.4g')} | "
            f"{f(m['score'], '.3f')} | {f(m['median_gap_max_m'], '.2f')} | "
            f"{f(m['replan_ms_p50'], '.3f')} | "
            f"{f(m['replan_ms_p99'], '.3f')} | {f(m['median_real_time_factor'], '.0f')} |"
        )
    names = list(s)
    if "no-mpc" in s and "nlp-mpc" in s and s["no-mpc"]["replan_ms_p50"] and s["nlp-mpc"]["replan_ms_p50"]:
        ratio = s["nlp-mpc"]["replan_ms_p50"] / s["no-mpc"]["replan_ms_p50"]
        lines += ["", f"NLP-MPC / NO-MPC median replan latency: {ratio:.0f}x (same run, same tasks)"]
    lines += [
        "",
        "interaction = a pedestrian became visible to the sensor during the episode; "
        "score = success x t_ref / clip(t, t_ref, 4 t_ref), t_ref the shortest route around the walls at 1 m/s "
        "(docs/metrics.md); time limit per episode "
        + (
            f"{report['spec']['max_time']:g} s (--max-time)"
            if report["spec"].get("max_time")
            else "max(95 s, 1.5 T* + 20 s)"
        )
        + "; NO-MPC and NLP-MPC follow the previous plan's tail when it costs less "
        f"(keep_better = {report['spec'].get('keep_better')}); controllers: {', '.join(names)}",
    ]
    return "\n".join(lines)


def write(report: dict, out_dir) -> Path:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_csv(report["rows"], out / "episodes.csv")
    (out / "summary.md").write_text(markdown(report) + "\n")
    from nomj.jsonio import write_json

    write_json(out / "report.json", report)
    return out


def write_csv(rows, path) -> None:
    fields = list(dict.fromkeys(k for r in rows for k in r if k not in ("fault_detail", "spec")))
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields, extrasaction="ignore")
        w.writeheader()
        w.writerows({k: json.dumps(v) if isinstance(v, dict) else v for k, v in r.items()} for r in rows)
