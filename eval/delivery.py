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
import datetime as _dt
import json
from pathlib import Path

import numpy as np


def reference_time(spec, task, solver=None) -> float | None:
    """``T*`` (s) of the full-information NLP on the robot's view of the task."""
    from nomj.problems import make
    from nomj.solvers import NLPSolver
    from nomj.units import DEFAULT_UNITS

    from .episodes import planner_family, planning_view

    problem = make(planner_family(spec))
    solver = solver or NLPSolver(problem, "ipopt")
    plan = solver.solve_multistart(planning_view(spec)(task), k=4, seed=spec.seed)
    if not plan.success:
        return None
    return float(DEFAULT_UNITS.to_si_time(plan.horizon))


def episode_time_limit(spec, t_ref: float | None) -> float:
    """The episode's time limit, s: ``spec.max_time`` when set, else the default of
    :func:`nomj.eval.episodes.run` (95 s) raised to ``1.5·T* + 20 s`` for tasks whose
    full-information optimum alone takes longer — the same limit for every controller."""
    from nomj.problems import make

    from .episodes import default_time_limit
    if spec.max_time:
        return spec.max_time
    default = default_time_limit(make(spec.family))
    return max(default, 1.5 * t_ref + 20.0) if t_ref else default


def evaluate(controllers, episodes: int, seed: int = 0, base=None, progress: bool = True,
             out_dir=None, video: bool = False) -> dict:
    """Run ``episodes`` seeded episodes per controller; returns rows and a summary per controller."""
    from tqdm import tqdm

    from nomj.problems import make
    from nomj.solvers import NLPSolver

    from .episodes import EpisodeSpec, make_planner, planner_family, run, sample_task

    base = base or EpisodeSpec()
    base = dataclasses.replace(base, video=video)
    seeds = [seed + i for i in range(episodes)]
    ref_solver = NLPSolver(make(planner_family(base)), "ipopt")
    ref_times = {}
    cache = _ReferenceCache(make(planner_family(base)))
    for s in tqdm(seeds, desc="reference T* (NLP, full information)", disable=not progress, leave=False):
        _, task = sample_task(dataclasses.replace(base, seed=s))
        ref_times[s] = cache.get(task, s, lambda: reference_time(dataclasses.replace(base, seed=s), task, ref_solver))
    cache.save()
    rows, latencies = [], {}
    for name in controllers:
        spec0 = dataclasses.replace(base, controller=name)
        spec0.validate()
        if name == "no-mpc+nlp":
            planner = (make_planner(spec0, "operator"), make_planner(spec0, "ipopt"))
        elif name == "open-loop":
            planner = None
        else:
            planner = make_planner(spec0, "operator" if name == "no-mpc" else "ipopt")
        lat = latencies.setdefault(name, [])
        for s in tqdm(seeds, desc=name, disable=not progress):
            spec = dataclasses.replace(spec0, seed=s, max_time=episode_time_limit(spec0, ref_times.get(s)))
            ep = run(spec, out_root=out_dir or "runs", progress=False, planner=planner, write=video)
            m = ep.metrics
            lat.extend(ep.result.replan_latencies)
            t_ref = ref_times.get(s)
            score = (t_ref / m["time_to_goal_s"]) if (m["success"] and t_ref and m["time_to_goal_s"]) else 0.0
            rows.append({"controller": name, "seed": s, "success": m["success"], "termination": m["termination"],
                         "collision_with": m["collision_with"] or "", "time_to_goal_s": m["time_to_goal_s"],
                         "reference_time_s": t_ref, "score": score, "path_length_m": m["path_length_m"],
                         "min_clearance_m": m["min_clearance_m"], "executed_cost": m["executed_cost"],
                         "final_distance": m["final_distance"], "replans": m["replans"],
                         "replan_ms_p50": m["replan_latency_ms_p50"], "replan_ms_p99": m["replan_latency_ms_p99"],
                         "fallbacks": m["fallbacks"], "safety_calls": m["safety_calls"],
                         "kept_previous": m["kept_previous"], "cold_restarts": m["cold_restarts"],
                         "real_time_factor": m["real_time_factor"],
                         "n_pedestrians": len(ep.task.bumps), "interaction": m["interaction"],
                         "first_detection_t": m["first_detection_t"],
                         "first_detection_distance_m": m["first_detection_distance_m"]})
    summary = {name: summarize([r for r in rows if r["controller"] == name], latencies.get(name, []))
               for name in controllers}
    return {"rows": rows, "summary": summary, "episodes": episodes, "seed": seed,
            "spec": dataclasses.asdict(base)}


class _ReferenceCache:
    """``T*`` per (task, seed, planner config), kept in ``runs/cache/reference_times.json``: the
    multi-start NLP costs ~1 s a task, and several evaluations of one seed range share it. The
    key hashes the task's JSON and the planner family's resolved config, so a changed family or
    sampler never reads a stale entry."""

    def __init__(self, problem, path=Path("runs") / "cache" / "reference_times.json"):
        import hashlib
        self.path, self._hash = Path(path), hashlib.sha256
        self.salt = json.dumps([problem.family_id, dataclasses.asdict(problem.config)], sort_keys=True, default=str)
        try:
            self.table = json.loads(self.path.read_text())
        except (OSError, ValueError):
            self.table = {}

    def get(self, task, seed, compute):
        key = self._hash(f"{self.salt}|{task.to_json()}|{seed}".encode()).hexdigest()
        if key not in self.table:
            self.table[key] = compute()
        return self.table[key]

    def save(self):
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.path.write_text(json.dumps(self.table))
        except OSError:  # a read-only place: the cache is an optimization only
            pass


def summarize(rows, latencies) -> dict:
    n = len(rows)
    succ = [r for r in rows if r["success"]]
    col = [r for r in rows if r["termination"] == "collision"]

    def mean(key, rs):
        vals = [r[key] for r in rs if r[key] is not None]
        return float(np.mean(vals)) if vals else None

    lat = np.array(latencies) * 1e3 if latencies else np.array([r["replan_ms_p50"] for r in rows
                                                               if r["replan_ms_p50"] is not None])
    met = [r for r in rows if r["interaction"]]
    sensed = [r for r in rows if r["interaction"] is not None]
    return {
        "episodes": n, "success_rate": len(succ) / n if n else 0.0, "collision_rate": len(col) / n if n else 0.0,
        # episodes in which a pedestrian became visible (None with full information: nothing is sensed)
        "interaction_rate": len(met) / len(sensed) if sensed else None,
        "interactions": len(met),
        "success_rate_interaction": sum(r["success"] for r in met) / len(met) if met else None,
        "left_arena": sum(r["termination"] == "left_arena" for r in rows),
        "collisions_wall": sum(r["collision_with"].startswith("wall") for r in col),
        "collisions_pedestrian": sum(r["collision_with"].startswith("ped") for r in col),
        "timeouts": sum(r["termination"] == "timeout" for r in rows),
        "faults": sum(r["termination"] in ("fault", "nan") for r in rows),
        "mean_time_to_goal_s": mean("time_to_goal_s", succ), "mean_path_length_m": mean("path_length_m", succ),
        "median_min_clearance_m": float(np.median([r["min_clearance_m"] for r in rows if r["min_clearance_m"] is not None]))
        if rows else None,
        "mean_executed_cost": mean("executed_cost", succ), "mean_score": mean("score", rows),
        "replan_latency_ms_p50": float(np.median(lat)) if len(lat) else None,
        "replan_latency_ms_p99": float(np.percentile(lat, 99)) if len(lat) else None,
        "median_real_time_factor": float(np.median([r["real_time_factor"] for r in rows])),
        "fallbacks": int(sum(r["fallbacks"] for r in rows)),
        "safety_calls": int(sum(r["safety_calls"] for r in rows)),
        "kept_previous": int(sum(r["kept_previous"] for r in rows)),
        "cold_restarts": int(sum(r["cold_restarts"] for r in rows)),
    }


def markdown(report: dict) -> str:
    s = report["summary"]
    head = ("| controller | success | interaction | success with interaction | collisions (wall / ped) | "
            "left room | timeouts | time to goal s | path m | min clearance m (median) | executed J | score | "
            "replan ms p50 | p99 | RTF |")
    lines = [f"nomj eval delivery: {report['spec']['family']}, {report['episodes']} seeded episodes (seeds "
             f"{report['seed']}..{report['seed'] + report['episodes'] - 1}), sensing {report['spec']['sensing']}, "
             f"R = {report['spec']['sensing_radius']}", "", head, "|" + "---|" * 15]

    def f(v, fmt):
        return "-" if v is None else format(v, fmt)

    for name, m in s.items():
        inter = "-" if m["interaction_rate"] is None else f"{100 * m['interaction_rate']:.0f} %"
        inter_s = "-" if m["success_rate_interaction"] is None else \
            f"{100 * m['success_rate_interaction']:.0f} % of {m['interactions']}"
        lines.append(f"| {name} | {100 * m['success_rate']:.0f} % | {inter} | {inter_s} | "
                     f"{100 * m['collision_rate']:.0f} % ({m['collisions_wall']} / {m['collisions_pedestrian']}) | "
                     f"{m['left_arena']} | {m['timeouts']} | "
                     f"{f(m['mean_time_to_goal_s'], '.1f')} | {f(m['mean_path_length_m'], '.2f')} | "
                     f"{f(m['median_min_clearance_m'], '.3f')} | {f(m['mean_executed_cost'], '.4g')} | "
                     f"{f(m['mean_score'], '.3f')} | {f(m['replan_latency_ms_p50'], '.3f')} | "
                     f"{f(m['replan_latency_ms_p99'], '.3f')} | {f(m['median_real_time_factor'], '.0f')} |")
    names = list(s)
    if "no-mpc" in s and "nlp-mpc" in s and s["no-mpc"]["replan_latency_ms_p50"] and s["nlp-mpc"]["replan_latency_ms_p50"]:
        ratio = s["nlp-mpc"]["replan_latency_ms_p50"] / s["no-mpc"]["replan_latency_ms_p50"]
        lines += ["", f"NLP-MPC / NO-MPC median replan latency: {ratio:.0f}x (same run, same tasks)"]
    lines += ["", "interaction = a pedestrian became visible to the sensor during the episode; "
              "score = success x (T* of the full-information NLP) / (achieved time); time limit per episode "
              "max(95 s, 1.5 T* + 20 s); NO-MPC and NLP-MPC follow the previous plan's tail when it costs less "
              f"(keep_better = {report['spec'].get('keep_better')}); controllers: {', '.join(names)}"]
    return "\n".join(lines)


def write(report: dict, out_dir) -> Path:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "episodes.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(report["rows"][0]))
        w.writeheader()
        w.writerows(report["rows"])
    (out / "summary.md").write_text(markdown(report) + "\n")
    (out / "report.json").write_text(json.dumps(report, indent=2, default=str))
    return out


def default_out_dir() -> Path:
    return Path("runs") / "eval" / f"delivery-{_dt.datetime.now().strftime('%Y%m%d-%H%M%S')}"
