"""``nomj bench nav``: the navigation operator against its NLP on views recorded from episodes, side by side.

* **views**: the local problems (:class:`~nomj.problems.tasks.NavTask`) that ``nav-nlp-mpc`` posed at
  its replans in episodes of the suites (their ``selection`` seeds: the operator was trained on
  sampled instances, never on these), every ``every``-th replan kept;
* **J**: on each view the operator planner's plan (two passes: the view and its mirror image,
  :class:`~nomj.controllers.nav.NavOperatorPlanner`; one pass beside it) and the NLP's (``nav-nlp-mpc``'s planner: IPOPT from the
  cheapest route guess, a second start when a pedestrian is near) under the family's one cost;
  the median ratio J(operator) / J(NLP) and its quartiles;
* **what MPC executes** (:func:`executed_lag`): J weighs a whole 3 s plan, but the controller follows
  its first 0.1 s and replans; a plan that turns and speeds up later than the NLP's costs little
  more J and, replan after replan, drives slower. The operator's speed and distance covered against
  the NLP's over the plans' first 0.3 s and 1 s, with and without a walker in the view;
* **latency**: per view the operator's call (features, forward pass, rollout) and the NLP's
  solve, p50 / p99; and on sampled instances with exactly ``max_peds`` (12) pedestrians, the
  crowd's worst case;
* **solvers**: IPOPT, fatrop and casadi's SQP (qrqp; ``rti``: one iteration a replan) on the same
  views from the same start: time, iterations, J against IPOPT's.

Every number is measured in this run, on the same views.
"""

from __future__ import annotations

import time

import numpy as np

#: the suites whose episodes the views come from (the delivery suites: the maze has no navigation MPC)
VIEW_SUITES = ("static-v1", "walking-v1", "crowd-v1", "stress-medium-v1", "office-v1")

_RECORDED: list = []


def recording_controller(inner: str = "nav-nlp-mpc", checkpoint: str = ""):
    """A navigation MPC that records every local problem it poses (the views of :func:`record_views`):
    ``nav-nlp-mpc`` (the bench's views) or ``nav-no-mpc`` (the operator's own views: the instances
    :func:`nomj.views.write_views` keeps for ``nomj train --views-file``), with the operator of ``checkpoint``
    when given (default: the shipped one)."""
    from nomj.controllers.nav import NavMPC, NavNLPPlanner, NavOperatorPlanner

    if inner not in ("nav-nlp-mpc", "nav-no-mpc"):
        raise ValueError(f"controller: views are recorded from nav-nlp-mpc or nav-no-mpc, got {inner!r}")
    if inner == "nav-nlp-mpc":
        planner = NavNLPPlanner()
    else:
        planner = NavOperatorPlanner.from_checkpoint(checkpoint) if checkpoint else NavOperatorPlanner.shipped()

    def record(task, warm_start=None):
        _RECORDED.append(task)
        return planner(task, warm_start)

    record.problem = planner.problem
    return NavMPC(record)


def recording_operator(checkpoint: str = ""):
    """``nav-no-mpc`` recording its views (:func:`recording_controller`), with ``checkpoint``'s operator."""
    return recording_controller("nav-no-mpc", checkpoint)


def record_views(
    n_views: int,
    suites=VIEW_SUITES,
    every: int = 5,
    first_seed: int = 4000,
    progress: bool = True,
    controller: str = "nav-nlp-mpc",
    seed_end: int | None = None,
    checkpoint: str = "",
):
    """``n_views`` views from ``controller``'s episodes on ``suites`` (seeds from ``first_seed``, round
    robin, below ``seed_end`` when given: the end of the seeds' split), every ``every``-th replan of each;
    ``checkpoint``: the operator of ``nav-no-mpc`` (default the shipped one)."""
    from nomj.eval.board.suites import get
    from nomj.eval.episode.runner import run
    from nomj.eval.episode.spec import EpisodeSpec

    entry = {"nav-nlp-mpc": "recording_controller", "nav-no-mpc": "recording_operator"}.get(controller)
    if entry is None:
        raise ValueError(f"controller: views are recorded from nav-nlp-mpc or nav-no-mpc, got {controller!r}")
    if checkpoint:
        if controller != "nav-no-mpc":
            raise ValueError("checkpoint: only nav-no-mpc plans with an operator")
        entry = f"{entry}(checkpoint={str(checkpoint)!r})"
    views: list = []
    seed = first_seed
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n_views, desc="views", unit="view", dynamic_ncols=True)
    while len(views) < n_views:
        if seed_end is not None and seed >= seed_end:
            raise ValueError(
                f"views: {len(views)} views from seeds {first_seed}-{seed_end - 1}, every {every}-th replan; "
                f"asked for {n_views} (ask fewer, or keep more of each episode's replans with a smaller every)"
            )
        for name in suites:
            _RECORDED.clear()
            spec = get(name).spec(EpisodeSpec(), controller=f"nomj.eval.bench.nav:{entry}", seed=seed)
            run(spec, progress=False, write=False)
            got = _RECORDED[::every][: n_views - len(views)]
            views.extend(got)
            if bar is not None:
                bar.update(len(got))
            if len(views) >= n_views:
                break
        seed += 1
    if bar is not None:
        bar.close()
    return views


def advanced(task, plan, steps: int = 1, dt: float | None = None):
    """``task`` as the robot sees it ``steps`` control periods later, having followed ``plan``: the robot
    at ``plan.states[steps]``, the walkers moved on their sensed velocities, everything in the new
    robot frame (the route's points kept, not re-windowed), and ``plan``'s controls shifted (zeros
    appended): the next replan of a navigation MPC and its warm start, for timing a warm-started
    NLP on the sampled crowds (whose 10-12 walkers the suites' 1.5 m sensor never shows at once).
    ``dt``: the control period, s (default the ``nav-v1`` family's)."""
    import math

    from nomj.problems.tasks import Bump, NavTask

    if dt is None:
        from nomj.problems import make

        dt = make("nav-v1").config.dt
    x, y, dphi, v = (float(q) for q in plan.states[steps])
    cs, sn = math.cos(dphi), math.sin(dphi)

    def frame(p):  # old robot frame -> new: R(dphi)^T (p - d)
        px, py = p[0] - x, p[1] - y
        return (cs * px + sn * py, -sn * px + cs * py)

    def turn(q):
        return (cs * q[0] + sn * q[1], -sn * q[0] + cs * q[1])

    ch, sh = math.cos(task.heading), math.sin(task.heading)
    mx, my = ch * x - sh * y, sh * x + ch * y  # the displacement in the map's axes
    dt = steps * dt
    bumps = []
    for b in task.bumps:
        vel = b.velocity or (0.0, 0.0)
        centre = (b.center[0] + vel[0] * dt, b.center[1] + vel[1] * dt)
        bumps.append(Bump(frame(centre), b.sigma, b.height, turn(vel)))
    nxt = NavTask(
        x0=(0.0, 0.0, 0.0, v),
        route=tuple(frame(p) for p in task.route),
        heading=task.heading + dphi,
        boxes=tuple((b[0] - mx, b[1] - mx, b[2] - my, b[3] - my) for b in task.boxes),
        bumps=tuple(bumps),
        u_prev=tuple(plan.controls[steps - 1]),
        v_ref=task.v_ref,
        goal=task.goal,
        berth=task.berth,
    )
    return nxt, np.concatenate([plan.controls[steps:], np.zeros((steps, 2))])


#: the times (s) at which :func:`executed_lag` compares two plans: three replans, and one second
LAG_TIMES = (0.3, 1.0)


def _lag_key(t: float) -> str:
    """The key of time ``t`` in :func:`executed_lag`'s parts (``"0.3s"``)."""
    return f"{t:g}s"


def executed_lag(problem, views, plans, reference, times=LAG_TIMES) -> dict:
    """How far ``plans`` lag ``reference`` (plans of the same ``views``) in what a receding-horizon
    controller executes: per time ``t`` of ``times``, the mean and median over the views of
    ``v_ref_plan(t) - v_plan(t)`` (m/s) and of the distance the reference covers by ``t`` beyond the
    plan's (m; the rolled-out path's length), over all views and over those with and without a sensed
    walker. Positive: the plans are slower than the reference.

    The operator's J is within a few per cent of the NLP's, yet over an episode it drives slower: on
    ``office-v1``'s selection seed 4021 its plans held the robot's 1.22 m/s for their first second
    and sped up after it, where the NLP's reached 1.31 m/s by 0.5 s (J 1.28 against 1.14), and the
    robot, replanning every 0.1 s, never got to the later part (docs/results.md, issue 40)."""
    dt, n = problem.config.dt, problem.config.n_steps
    steps = [int(round(t / dt)) for t in times]
    for t, k in zip(times, steps):
        if not (1 <= k <= n and abs(k * dt - t) < 1e-9):
            raise ValueError(
                f"times: each must be a step of the plans' grid in (0, {n * dt:g}] s (dt {dt:g} s), got {t!r}"
            )
    dv, ds, walker = [], [], []
    for view, plan, ref in zip(views, plans, reference, strict=True):
        xa, xb = problem.rollout_plan(view, plan.controls), problem.rollout_plan(view, ref.controls)
        la, lb = (np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(x[:, :2], axis=0).T))]) for x in (xa, xb))
        dv.append(xb[steps, 3] - xa[steps, 3])
        ds.append(lb[steps] - la[steps])
        walker.append(len(view.bumps) > 0)
    dv, ds, walker = np.array(dv), np.array(ds), np.array(walker, dtype=bool)

    def part(mask) -> dict:
        out = {"views": int(mask.sum())}
        for i, t in enumerate(times if mask.any() else ()):
            out[_lag_key(t)] = {
                "speed_mean": float(dv[mask, i].mean()),
                "speed_median": float(np.median(dv[mask, i])),
                "distance_mean": float(ds[mask, i].mean()),
                "distance_median": float(np.median(ds[mask, i])),
            }
        return out

    return {
        "times_s": list(times),
        "all": part(np.ones(len(dv), dtype=bool)),
        "walker": part(walker),
        "no_walker": part(~walker),
    }


def _timed(fn, items) -> tuple[list, np.ndarray]:
    out, wall = [], []
    for it in items:
        t0 = time.perf_counter()
        out.append(fn(it))
        wall.append(time.perf_counter() - t0)
    return out, np.asarray(wall) * 1e3


def _stats(ms: np.ndarray) -> dict:
    return {"p50_ms": float(np.median(ms)), "p99_ms": float(np.percentile(ms, 99)), "n": int(len(ms))}


def solver_table(problem, views, solvers=("ipopt", "fatrop", "sqp", "rti")) -> dict:
    """Each NLP solver of :class:`~nomj.solvers.NavNLPSolver` on the views from the same start (the cheapest
    route guess): p50 time, iterations, and J against IPOPT's (the reference: the first of ``solvers``)."""
    from nomj.solvers import NavNLPSolver

    out, ref = {}, None
    for name in solvers:
        solver = NavNLPSolver(problem, name, max_iter=300 if name in ("fatrop", "sqp") else 50)
        plans, ms = _timed(solver.solve, views)
        j = np.array([p.cost for p in plans])
        ref = j if ref is None else ref
        out[name] = {
            **_stats(ms),
            "iterations_p50": float(np.median([p.iterations for p in plans])),
            "converged": float(np.mean([p.status in ("Solve_Succeeded", "0") for p in plans])),
            "J_over_first_median": float(np.median(j / np.maximum(ref, 1e-9))),
        }
    return out


def bench_nav(
    n_views: int = 500,
    crowd_tasks: int = 50,
    checkpoint: str | None = None,
    progress: bool = True,
    solvers=("ipopt", "fatrop", "sqp", "rti"),
    solver_views: int = 100,
) -> dict:
    import torch

    from nomj.controllers.nav import NavNLPPlanner, NavOperatorPlanner
    from nomj.plan import Plan
    from nomj.problems import make

    torch.set_num_threads(1)
    op = NavOperatorPlanner.from_checkpoint(checkpoint) if checkpoint else NavOperatorPlanner.shipped()
    nlp = NavNLPPlanner(op.problem)
    problem = op.problem
    views = record_views(n_views, progress=progress)
    for v in views[:5]:  # warm both
        op(v), nlp(v)
    nlp.solver.build_all()  # every slot bucket's NLP built before any is timed (NavNLPPlanner's are)
    one = NavOperatorPlanner(problem, op.operator, augment=False)  # one pass, no mirror image
    one(views[0])
    op_plans, op_ms = _timed(op, views)
    one_plans, one_ms = _timed(one, views)
    nlp_plans, nlp_ms = _timed(nlp, views)
    j_op = np.array([problem.costs(v, [p.controls])[0] for v, p in zip(views, op_plans)])
    j_one = np.array([problem.costs(v, [p.controls])[0] for v, p in zip(views, one_plans)])
    j_nlp = np.array([problem.costs(v, [p.controls])[0] for v, p in zip(views, nlp_plans)])
    ratio = j_op / np.maximum(j_nlp, 1e-9)
    ratio_one = j_one / np.maximum(j_nlp, 1e-9)
    lag = executed_lag(problem, views, op_plans, nlp_plans)
    peds = np.array([len(v.bumps) for v in views])
    crowd = make(problem.family_id, ped_low=problem.config.max_peds).sample_tasks(crowd_tasks, seed=777)
    _, op_crowd = _timed(op, crowd)
    first, nlp_crowd = _timed(nlp, crowd)
    # the same NLP with its second start after the first, on one thread (the work a --compute modelled row
    # is charged: both solves)
    serial = NavNLPPlanner(problem, parallel=False)
    serial_plans, nlp_serial = _timed(serial, crowd)
    same = sum(bool(np.array_equal(a.controls, b.controls)) for a, b in zip(first, serial_plans))
    # in the loop: each instance 0.1 s on, warm-started from its first plan shifted (as nav-nlp-mpc replans)
    loop = []
    for task, plan in zip(crowd, first):
        nxt, u = advanced(task, plan, dt=problem.config.dt)
        loop.append((nxt, Plan(u, problem.rollout_plan(nxt, u), plan.horizon, source="shifted")))
    loop_plans, nlp_loop = _timed(lambda item: nlp(*item), loop)
    _, op_loop = _timed(lambda item: op(item[0]), loop)
    solver_cmp = solver_table(problem, views[:solver_views], solvers) if solvers else {}
    return {
        "solvers": solver_cmp,
        "views": len(views),
        "suites": list(VIEW_SUITES),
        "pedestrians_per_view": {"median": float(np.median(peds)), "max": int(peds.max())},
        "J_ratio": {
            "median": float(np.median(ratio)),
            "q25": float(np.percentile(ratio, 25)),
            "q75": float(np.percentile(ratio, 75)),
            "operator_not_worse": float(np.mean(ratio <= 1.0 + 1e-9)),
        },
        "J_ratio_one_pass": {
            "median": float(np.median(ratio_one)),
            "q25": float(np.percentile(ratio_one, 25)),
            "q75": float(np.percentile(ratio_one, 75)),
        },
        "nlp_J_not_positive": int((j_nlp <= 0).sum()),
        "J_median": {"operator": float(np.median(j_op)), "nlp": float(np.median(j_nlp))},
        "executed_lag": lag,
        "latency_views": {"operator": _stats(op_ms), "operator_one_pass": _stats(one_ms), "nlp": _stats(nlp_ms)},
        "latency_12_pedestrians": {
            "tasks": crowd_tasks,
            "pedestrians": [int(min(len(t.bumps) for t in crowd)), int(max(len(t.bumps) for t in crowd))],
            "operator": _stats(op_crowd),
            "nlp": _stats(nlp_crowd),
            "nlp_one_thread": _stats(nlp_serial),
            "nlp_one_thread_same_plans": int(same),
            "nlp_over_operator_p50": float(np.median(nlp_crowd) / np.median(op_crowd)),
            "warm": {
                "operator": _stats(op_loop),
                "nlp": _stats(nlp_loop),
                "nlp_iterations_p50": float(np.median([p.iterations for p in loop_plans])),
                "nlp_over_operator_p50": float(np.median(nlp_loop) / np.median(op_loop)),
            },
        },
    }


def _lag_lines(lag) -> list[str]:
    if not lag:
        return []
    out = []
    for part, name in (("all", "all views"), ("walker", "with a walker"), ("no_walker", "without")):
        p = lag[part]
        if not p["views"]:
            continue
        cells = [
            f"{t:g} s: {q['speed_mean']:+.3f} m/s (median {q['speed_median']:+.3f}), {100 * q['distance_mean']:+.1f} cm"
            for t, q in ((t, p[_lag_key(t)]) for t in lag["times_s"])
        ]
        out.append(f"the NLP's plan ahead of the operator's ({name}, {p['views']}): " + "; ".join(cells))
    return out


def format_nav(r: dict) -> str:
    j, lv, lc = r["J_ratio"], r["latency_views"], r["latency_12_pedestrians"]
    return "\n".join(
        [
            f"views: {r['views']} from nav-nlp-mpc episodes on {', '.join(r['suites'])} (selection seeds); "
            f"pedestrians per view median {r['pedestrians_per_view']['median']:.0f}, max {r['pedestrians_per_view']['max']}",
            f"J(operator) / J(NLP): median {j['median']:.3f} [q25 {j['q25']:.3f}, q75 {j['q75']:.3f}]; "
            f"operator at least as good on {100 * j['operator_not_worse']:.0f} % of the views",
            f"one pass (no mirror image): median {r['J_ratio_one_pass']['median']:.3f} "
            f"[q25 {r['J_ratio_one_pass']['q25']:.3f}, q75 {r['J_ratio_one_pass']['q75']:.3f}], "
            f"p50 {lv['operator_one_pass']['p50_ms']:.3f} ms; the NLP's J is not positive on "
            f"{r['nlp_J_not_positive']} views (their ratio counts at J(NLP) = 1e-9)",
            *_lag_lines(r.get("executed_lag")),
            f"replan on the views: operator p50 {lv['operator']['p50_ms']:.3f} ms (p99 {lv['operator']['p99_ms']:.3f}), "
            f"NLP p50 {lv['nlp']['p50_ms']:.2f} ms (p99 {lv['nlp']['p99_ms']:.2f})",
            f"with {lc['pedestrians'][0]}-{lc['pedestrians'][1]} pedestrians ({lc['tasks']} sampled instances): operator "
            f"p50 {lc['operator']['p50_ms']:.3f} ms, NLP p50 {lc['nlp']['p50_ms']:.2f} ms: "
            f"the NLP takes {lc['nlp_over_operator_p50']:.0f}x the operator's time (cold: two starts from route guesses, "
            f"the second on a thread beside the first); on one thread p50 {lc['nlp_one_thread']['p50_ms']:.2f} ms, "
            f"the same plans on {lc['nlp_one_thread_same_plans']} of {lc['tasks']}",
            f"the same {lc['tasks']} instances 0.1 s on, warm-started from the shifted plan (in the loop): operator "
            f"p50 {lc['warm']['operator']['p50_ms']:.3f} ms, NLP p50 {lc['warm']['nlp']['p50_ms']:.2f} ms "
            f"({lc['warm']['nlp_iterations_p50']:.0f} iterations): {lc['warm']['nlp_over_operator_p50']:.0f}x",
            *(
                f"solver {k}: p50 {v['p50_ms']:.1f} ms, {v['iterations_p50']:.0f} iterations, converged "
                f"{100 * v['converged']:.0f} %, J / J({next(iter(r['solvers']))}) median {v['J_over_first_median']:.3f}"
                for k, v in r["solvers"].items()
            ),
        ]
    )
