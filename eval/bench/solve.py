"""``nomj bench solve``: a learned operator against casadi NLP baselines on the same tasks.

One run, one seeded held-out task set, every method on every task:

* **NO** — the operator's plans; latency at batch 1 (end to end from a task, and the network
  forward alone), throughput at batch 1000;
* **IPOPT** and **fatrop** — the NLP of :mod:`nomj.solvers` built once, re-solved per task from
  the paper's zero initial guess;
* **IPOPT multi-start** — best of k starts, the reference solution.

All costs are evaluated by the problem's torch cost functional (the one the operator is trained
on). Ratios are measured side by side in this run; nothing is compared across runs.
"""

from __future__ import annotations

import os
import platform
import time
from pathlib import Path

import numpy as np
import torch

from nomj.plan import Plan
from nomj.problems import Problem
from nomj.solvers import NLPSolver


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def versions() -> dict:
    import casadi

    import nomj

    return {
        "nomj": nomj.__version__,
        "torch": torch.__version__,
        "casadi": casadi.__version__,
        "numpy": np.__version__,
        "python": platform.python_version(),
    }


def operator_plans(problem: Problem, operator, tasks) -> list[Plan]:
    """Plans of an operator for a list of tasks (one batched forward)."""
    env = problem.tensors(tasks)
    with torch.inference_mode():
        u, T = operator.plan(problem, env)
        env64 = {k: v.double() for k, v in env.items()}
        u64 = u.double()
        T64 = T.double() if T is not None else None
        J, xs = problem.cost(env64, u64, T64, return_states=True)
    horizons = T64.numpy() if T64 is not None else np.full(len(tasks), problem.config.horizon)
    return [
        Plan(
            controls=u64[i].numpy(),
            states=xs[i].numpy(),
            horizon=float(horizons[i]),
            cost=float(J[i]),
            source="operator",
        )
        for i in range(len(tasks))
    ]


def _percentiles(samples_s) -> dict:
    a = np.asarray(samples_s) * 1e3
    return {"median_ms": float(np.median(a)), "p99_ms": float(np.percentile(a, 99)), "mean_ms": float(a.mean())}


def time_operator(problem: Problem, operator, tasks, repeats: int = 3, batch: int = 1000) -> dict:
    """Latency at batch 1 and throughput at batch ``batch``, in inference mode."""
    end_to_end, forward = [], []
    prepared = [problem.tensors([t]) for t in tasks]
    with torch.inference_mode():
        for _ in range(2):  # warm-up: first calls allocate
            operator.plan(problem, prepared[0])
        for _ in range(repeats):
            for task, env in zip(tasks, prepared):
                t0 = time.perf_counter()
                u, T = operator.plan(problem, problem.tensors([task]))
                u.numpy()
                end_to_end.append(time.perf_counter() - t0)
                t0 = time.perf_counter()
                operator.plan(problem, env)
                forward.append(time.perf_counter() - t0)
        big = problem.sample_tasks(batch, seed=987_654)
        env = problem.tensors(big)
        operator.plan(problem, env)
        runs = []
        for _ in range(max(3, repeats)):
            t0 = time.perf_counter()
            operator.plan(problem, env)
            runs.append(time.perf_counter() - t0)
    # the path a controller plans through (nomj.planners.OperatorPlanner: the frozen trace, or
    # numpy for DeepSets and maze route operators), a task in and a Plan with its states out
    from nomj.planners import OperatorPlanner

    planner = OperatorPlanner(problem, operator)
    for task in tasks[:2]:
        planner(task)
    compiled = []
    for _ in range(repeats):
        for task in tasks:
            t0 = time.perf_counter()
            planner(task)
            compiled.append(time.perf_counter() - t0)
    return {
        "batch1_end_to_end": _percentiles(end_to_end),
        "batch1_forward": _percentiles(forward),
        "batch1_planner": _percentiles(compiled),
        f"batch{batch}_s": float(np.median(runs)),
        "throughput_plans_per_s": batch / float(np.median(runs)),
    }


def reference_controls(problem: Problem, task, plan_ref: Plan | None) -> np.ndarray:
    exact = problem.closed_form_controls(task)
    return exact if exact is not None else plan_ref.controls


def terminal_error(problem: Problem, task, plan: Plan) -> float:
    target = problem.arrays([task])["target"][0]
    return float(np.linalg.norm(plan.states[-1] - target))


def compare(problem: Problem, tasks, no_plans, methods: dict[str, list[Plan]], reference: str | None) -> dict:
    """Cost statistics per method and the NO-vs-NLP comparison."""
    out = {"n_tasks": len(tasks), "methods": {}}
    all_methods = {"NO": no_plans, **methods}
    for name, plans in all_methods.items():
        costs = np.array([p.cost for p in plans])
        out["methods"][name] = {
            "mean_cost": float(costs.mean()),
            "median_cost": float(np.median(costs)),
            "failures": int(sum(not p.success for p in plans)),
            "mean_terminal_error": float(np.mean([terminal_error(problem, t, p) for t, p in zip(tasks, plans)])),
        }
        if name != "NO":
            out["methods"][name]["latency"] = _percentiles([p.wall_s for p in plans])
            out["methods"][name]["mean_iterations"] = float(np.mean([p.iterations for p in plans]))
    if tasks and hasattr(tasks[0], "walls") and not hasattr(tasks[0], "bumps"):  # mazes: crossings, ∫B
        from nomj.controllers.maze import wall_crossing
        from nomj.eval.sweeps.eval_maze import obstacle_loss

        for name, plans in all_methods.items():
            cross = [wall_crossing(p.states, t.walls) is not None for t, p in zip(tasks, plans)]
            loss = [obstacle_loss(problem, t, p.states, p.horizon) for t, p in zip(tasks, plans)]
            out["methods"][name].update(
                {
                    "wall_crossing_rate": float(np.mean(cross)),
                    "mean_obstacle_loss": float(np.mean(loss)),
                    "median_obstacle_loss": float(np.median(loss)),
                }
            )
    no_costs = np.array([p.cost for p in no_plans])
    for name, plans in methods.items():
        gap = np.array([p.cost for p in plans]) - no_costs
        out["methods"][name]["gap_nlp_minus_no"] = {"mean": float(gap.mean()), "median": float(np.median(gap))}
        out["methods"][name]["fraction_no_better"] = float((gap > 0).mean())
        out["methods"][name]["no_cost_ratio"] = float(no_costs.mean() / np.array([p.cost for p in plans]).mean())
    ref_plans = methods.get(reference) if reference else None
    errs = []
    for i, (task, plan) in enumerate(zip(tasks, no_plans)):
        if problem.closed_form_controls(task) is not None or ref_plans is not None:
            u_ref = reference_controls(problem, task, ref_plans[i] if ref_plans else None)
            errs.append(np.linalg.norm(plan.controls - u_ref) / max(np.linalg.norm(u_ref), 1e-12))
    if errs:
        out["no_relative_control_error"] = {
            "mean": float(np.mean(errs)),
            "median": float(np.median(errs)),
            "vs": "closed form" if problem.closed_form_controls(tasks[0]) is not None else reference,
        }
    return out


def bench_solve(
    problem: Problem,
    operator,
    n_tasks: int = 100,
    seed: int = 2024,
    multistart: int = 8,
    solvers=("ipopt", "fatrop"),
    progress: bool = True,
) -> dict:
    """Run the whole comparison; returns the JSON-able report."""
    from tqdm import tqdm

    tasks = problem.sample_tasks(n_tasks, seed)
    report = {
        "family": problem.family_id,
        "seed": seed,
        "n_tasks": n_tasks,
        "torch_threads": torch.get_num_threads(),
        "cpu": cpu_model(),
        "cpu_count": os.cpu_count(),
        "versions": versions(),
        "operator": operator.spec(),
    }
    no_plans = operator_plans(problem, operator, tasks)
    report["no_timing"] = time_operator(problem, operator, tasks)
    methods: dict[str, list[Plan]] = {}
    for name in solvers:
        solver = NLPSolver(problem, name)
        it = tqdm(tasks, desc=f"{name} (zero init)", leave=False, disable=not progress)
        methods[name] = [solver.solve(t) for t in it]
    reference = None
    if multistart and problem.closed_form_controls(tasks[0]) is None:  # the closed form is the reference
        solver = NLPSolver(problem, "ipopt")
        it = tqdm(tasks, desc=f"ipopt multi-start x{multistart}", leave=False, disable=not progress)
        reference = f"ipopt-multistart{multistart}"
        methods[reference] = [solver.solve_multistart(t, multistart, seed=i) for i, t in enumerate(it)]
    report.update(compare(problem, tasks, no_plans, methods, reference))
    med_no = no_latency(report["no_timing"])["median_ms"]
    report["speedup_vs_no_batch1"] = {
        name: report["methods"][name]["latency"]["median_ms"] / med_no for name in solvers
    }
    return report


def no_latency(timing: dict) -> dict:
    """NO's batch-1 latency: the faster of the eager call and the planner's compiled path, both end
    to end from a task (reports written before the planner path was timed have the eager one only)."""
    paths = [timing["batch1_end_to_end"], timing.get("batch1_planner", timing["batch1_end_to_end"])]
    return min(paths, key=lambda x: x["median_ms"])


def format_report(r: dict) -> str:
    nt = r["no_timing"]
    lines = [
        f"nomj bench solve {r['family']}: {r['n_tasks']} held-out tasks (seed {r['seed']}), "
        f"{r['torch_threads']} torch threads, {r['cpu']}",
        "",
        "| method | mean J | median J | failures | terminal err | latency median ms | p99 ms | NO better |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, m in r["methods"].items():
        lat = m.get("latency")
        if name == "NO":
            lat = no_latency(nt)
        better = f"{100 * m['fraction_no_better']:.0f} %" if "fraction_no_better" in m else "-"
        lines.append(
            f"| {name} | {m['mean_cost']:.4g} | {m['median_cost']:.4g} | {m['failures']} | "
            f"{m['mean_terminal_error']:.3g} | {lat['median_ms']:.3f} | {lat['p99_ms']:.3f} | {better} |"
        )
    lines += [
        "",
        f"NO batch-1 forward only: median {nt['batch1_forward']['median_ms']:.3f} ms, "
        f"p99 {nt['batch1_forward']['p99_ms']:.3f} ms; end to end eager "
        f"{nt['batch1_end_to_end']['median_ms']:.3f} ms"
        + (f", compiled planner {nt['batch1_planner']['median_ms']:.3f} ms" if "batch1_planner" in nt else ""),
        f"NO throughput at batch 1000: {nt['throughput_plans_per_s']:,.0f} plans/s",
        "speed-up of NO (batch 1, end to end) over: "
        + ", ".join(f"{k} {v:.0f}x" for k, v in r["speedup_vs_no_batch1"].items()),
    ]
    if "wall_crossing_rate" in r["methods"]["NO"]:
        lines += ["", "| method | paths crossing a wall | mean ∫B dt | median ∫B dt |", "|---|---|---|---|"]
        for name, m in r["methods"].items():
            lines.append(
                f"| {name} | {100 * m['wall_crossing_rate']:.0f} % | {m['mean_obstacle_loss']:.4g} | "
                f"{m['median_obstacle_loss']:.4g} |"
            )
        lines.append(
            "(a crossing: the Euler path enters a wall rectangle shrunk by 0.002; a failure whatever the cost)"
        )
    for name, m in r["methods"].items():
        if name != "NO":
            lines.append(
                f"NO mean cost / {name} mean cost = {m['no_cost_ratio']:.4f}; "
                f"gap (NLP - NO): mean {m['gap_nlp_minus_no']['mean']:.4g}, "
                f"median {m['gap_nlp_minus_no']['median']:.4g}"
            )
    if "no_relative_control_error" in r:
        e = r["no_relative_control_error"]
        lines.append(f"NO relative L2 control error vs {e['vs']}: mean {e['mean']:.3g}, median {e['median']:.3g}")
    return "\n".join(lines)


def write_report(report: dict, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    from nomj.jsonio import write_json

    write_json(path, report)
    return path
