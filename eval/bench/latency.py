"""``nomj bench latency``: the amortization claim at the limit of the hardware, side by side, one JSON.

* **plan latency** per family at batch 1, end to end (a task in, controls out), for each CPU
  path of the operator — eager PyTorch, the frozen TorchScript trace, the numpy fast path
  (:mod:`nomj.fastpath`, DeepSets and maze route operators), onnxruntime (DeepSets), the planner's
  compiled call (:mod:`nomj.fastcost`: unicycle and delivery DeepSets, the plan's states too) — and, for
  DeepSets operators, a forward pass of 11 candidates on each fast path; and the NLP (IPOPT from the paper's zero start,
  built once) on the same tasks; the ratio uses the fastest path;
* **J**: the delivery cost of 1-30 plans under one view, :mod:`nomj.fastcost` against the shared
  definition, the same plans;
* **replan latency**: the controllers' own replan (view, tail shift, keep-better score, side
  candidates, tracker set-up) of NO-MPC with its fast paths, of NO-MPC without them
  (:func:`without_fast_paths`), and of warm-started NLP-MPC at the same observations — those of
  NO-MPC episodes — and the share of a NO-MPC replan spent in the operator's call;
* **episodes per second** of NO-MPC (no video) on one core, the planners built once, with the
  reference time T* given (as a sweep's cache gives it) and with T* solved per episode.

Every number is measured in this run, on the same tasks and states.
"""

from __future__ import annotations

import time

import numpy as np
import torch

LATENCY_FAMILIES = ("unicycle-v1", "bumps2d-v1", "lqr2-v1", "delivery-robot-v3", "maze5-v2", "maze5-v3")


def _med_us(fn, items, repeats: int) -> dict:
    for it in items[:3]:
        fn(it)
    samples = []
    for _ in range(repeats):
        for it in items:
            t0 = time.perf_counter()
            fn(it)
            samples.append(time.perf_counter() - t0)
    a = np.asarray(samples) * 1e6
    return {"median_us": float(np.median(a)), "p99_us": float(np.percentile(a, 99))}


def plan_latency(family: str, n_tasks: int = 20, repeats: int = 20, seed: int = 4242, nlp_tasks: int = 10) -> dict:
    from nomj.checkpoint_arrays import shipped_checkpoint
    from nomj.fastpath import NumpyDeepSets, NumpyMazeRoute, OnnxDeepSets, numpy_features
    from nomj.planners import OperatorPlanner
    from nomj.solvers import NLPSolver
    from nomj.training import load_checkpoint

    problem, op, _, _ = load_checkpoint(shipped_checkpoint(family), family=family)
    tasks = problem.sample_tasks(n_tasks, seed=seed)
    traced = OperatorPlanner(problem, op, compiled=True)
    out = {"family": family, "tasks": n_tasks, "paths": {}}
    with torch.inference_mode():

        def eager(task):
            u, T = op.plan(problem, problem.tensors([task]))
            return u.numpy()

        def torchscript(task):
            u, T = traced.forward(problem.tensors([task]))
            return u.numpy()

        out["paths"]["eager"] = _med_us(eager, tasks, repeats)
        out["paths"]["torchscript"] = _med_us(torchscript, tasks, repeats)
    fast = None
    for numpy_path in (NumpyDeepSets, NumpyMazeRoute):
        try:
            fast = numpy_path(op)
            break
        except ValueError:
            pass  # not this kind of operator
    if fast is not None:  # DeepSets (grid mode) and maze route operators have a numpy path
        out["paths"]["numpy"] = _med_us(lambda t: fast(*numpy_features(problem, t)), tasks, repeats)
    if isinstance(fast, NumpyDeepSets):  # and DeepSets operators an onnxruntime one
        onnx = OnnxDeepSets(op)
        out["paths"]["onnx"] = _med_us(lambda t: onnx(*numpy_features(problem, t)), tasks, repeats)
        # the same path at the width of a candidate replan (11 plans) from one batch of features
        feats = numpy_features(problem, arrays=problem.arrays(tasks[:11]))
        out["batch11"] = {
            "numpy": _med_us(lambda f: fast(*f), [feats], repeats * 5),
            "onnx": _med_us(lambda f: onnx(*f), [feats], repeats * 5),
        }
    compiled = traced._compiled_plan or traced._compiled_views
    if compiled is not None:  # the planner's own compiled call: task to plan and its states
        out["paths"]["compiled"] = _med_us(traced, tasks, repeats)
    out["planner_path"] = (
        type(compiled).__name__
        if compiled is not None
        else type(traced._fast).__name__
        if traced._fast is not None
        else "TorchScript"
    )
    best = min(out["paths"], key=lambda k: out["paths"][k]["median_us"])
    solver = NLPSolver(problem, "ipopt")
    walls = [solver.solve(t).wall_s for t in tasks[:nlp_tasks]]
    out.update(
        best=best,
        ipopt_zero_start_median_us=float(np.median(walls) * 1e6),
        speedup_vs_ipopt=float(np.median(walls) * 1e6 / out["paths"][best]["median_us"]),
    )
    return out


class _Timed:
    """A planner whose calls are timed (the operator's share of a replan)."""

    def __init__(self, inner):
        self.inner, self.problem, self.seconds = inner, inner.problem, []
        self.solver = getattr(inner, "solver", None)

    def _time(self, fn, *a, **k):
        t0 = time.perf_counter()
        r = fn(*a, **k)
        self.seconds.append(time.perf_counter() - t0)
        return r

    def __call__(self, *a, **k):
        return self._time(self.inner, *a, **k)

    def plan_and_score(self, *a, **k):
        return self._time(self.inner.plan_and_score, *a, **k)

    def plan_candidates(self, *a, **k):
        return self._time(self.inner.plan_candidates, *a, **k)


def without_fast_paths(planner):
    """A copy of an operator planner (or ensemble) with nomj's fast paths off: the numpy network
    for the onnxruntime one, J and the rollout through the shared definitions for :mod:`nomj.fastcost`,
    the unicycle's plan through features, network and rollout instead of its compiled twin."""
    import copy

    from nomj.fastpath import NumpyDeepSets, OnnxDeepSets
    from nomj.planners import OperatorEnsemble

    if isinstance(planner, OperatorEnsemble):
        out = copy.copy(planner)
        out.main = without_fast_paths(planner.main)
        out.companions = tuple(without_fast_paths(c) for c in planner.companions)
        return out
    out = copy.copy(planner)
    out._fused_cost = out._fast_rollout = False
    out._compiled_plan = out._compiled_views = None
    if isinstance(planner._fast, OnnxDeepSets):
        out._fast = NumpyDeepSets(planner.operator)
    return out


def cost_latency(
    family: str = "delivery-robot-v4", widths=(1, 2, 11, 30), repeats: int = 200, seed: int = 4242
) -> dict:
    """J of a replan's plans under one view: :mod:`nomj.fastcost` against the shared definition
    (numpy), the same plans, interleaved; and their largest difference."""
    from nomj.fastcost import delivery_cost
    from nomj.problems import make

    problem = make(family)
    task = problem.sample_tasks(1, seed=seed)[0]
    arrays = problem.arrays([task])
    rng = np.random.default_rng(seed)
    out = {"family": family, "walls": int(arrays["wall"].shape[1]), "widths": {}}
    for b in widths:
        u = rng.normal(0.0, 20.0, (b, problem.n_steps, problem.nu))
        T = rng.uniform(0.4, 1.2, b)
        env = {**arrays, "x0": np.repeat(arrays["x0"], b, 0)}
        fused = _med_us(lambda a: delivery_cost(problem, arrays, *a), [(u, T)], repeats)
        shared = _med_us(lambda a: problem.cost(a[0], a[1], a[2], return_states=True), [(env, u, T)], repeats)
        diff = float(np.max(np.abs(delivery_cost(problem, arrays, u, T)[0] - problem.cost(env, u, T))))
        out["widths"][str(b)] = {"fused": fused, "shared": shared, "max_abs_diff": diff}
    return out


def replan_latency(seeds=(5000, 5001, 5002), max_replans: int = 200) -> dict:
    """NO-MPC and warm-started NLP-MPC replans at the observations of NO-MPC episodes (inside
    :func:`~nomj.sim.driver.young_gc`, as every episode runs its controller)."""
    import dataclasses

    from nomj.eval.episode.runner import make_planners
    from nomj.eval.episode.spec import EpisodeSpec
    from nomj.sim.driver import young_gc

    spec = EpisodeSpec(video=False)
    no_planners = make_planners(spec)
    slow_main = without_fast_paths(no_planners.main)
    nlp_planners = make_planners(dataclasses.replace(spec, controller="nlp-mpc"))
    times: dict = {"no": [], "slow": [], "nlp": [], "share": [], "cand": []}
    with young_gc():
        for seed in seeds:
            _replans_of_seed(
                dataclasses.replace(spec, seed=seed), no_planners, slow_main, nlp_planners, max_replans, times
            )
    return _replan_summary(seeds, times)


def _replans_of_seed(s, no_planners, slow_main, nlp_planners, max_replans: int, times: dict) -> None:
    import dataclasses

    from nomj.eval.episode.runner import make_controller, make_sensor
    from nomj.eval.episode.spec import sample_task
    from nomj.sim.scene import SceneOptions, build_scene
    from nomj.sim.simulation import EpisodeConfig, Simulation
    from nomj.units import DEFAULT_UNITS

    _, task = sample_task(s)
    scene = build_scene(task, DEFAULT_UNITS, SceneOptions())
    timed = _Timed(no_planners.main)
    no = make_controller(s, DEFAULT_UNITS, dataclasses.replace(no_planners, main=timed))
    slow = make_controller(s, DEFAULT_UNITS, dataclasses.replace(no_planners, main=slow_main))
    nlp = make_controller(dataclasses.replace(s, controller="nlp-mpc"), DEFAULT_UNITS, nlp_planners)
    sim = Simulation(scene, s.physics, s.disturbances, EpisodeConfig(max_time=60.0, seed=s.seed), make_sensor(s))
    obs = sim.reset()
    no.reset(task)
    slow.reset(task)
    nlp.reset(task)
    count = 0
    while obs is not None and count < max_replans:
        due = no.tracker is None or obs.t >= no.next_replan - 1e-9
        if due:
            # the same observation, each controller in its own state: sensed pedestrians as
            # NO-MPC's act() would pass them (standing pedestrians: the sensed ones)
            no._bumps = slow._bumps = nlp._bumps = tuple(obs.bumps)
            t0 = time.perf_counter()
            slow._replan(obs)
            times["slow"].append(time.perf_counter() - t0)
            before = len(timed.seconds)
            t0 = time.perf_counter()
            info = no._replan(obs)
            dt = time.perf_counter() - t0
            times["no"].append(dt)
            times["cand"].append("candidate" in info)
            count += 1
            times["share"].append(sum(timed.seconds[before:]) / dt)
            t0 = time.perf_counter()
            nlp._replan(obs)
            times["nlp"].append(time.perf_counter() - t0)
            no.next_replan = obs.t + float(DEFAULT_UNITS.to_si_time(no.replan_every))
        wheels, _ = no.tracker.command(obs.t, obs.state_si) if no.tracker is not None else (np.zeros(2), None)
        obs = sim.step(wheels, clip=True)


def _replan_summary(seeds, times: dict) -> dict:
    no_t, share = times["no"], times["share"]
    no_ms, nlp_ms, slow_ms = (np.asarray(times[k]) * 1e3 for k in ("no", "nlp", "slow"))
    cand = np.asarray(times["cand"], bool)
    return {
        "seeds": list(seeds),
        "replans": len(no_t),
        "with_candidates": int(cand.sum()),
        "no_mpc_ms": {"p50": float(np.median(no_ms)), "p99": float(np.percentile(no_ms, 99))},
        "no_mpc_candidates_ms": {"p50": float(np.median(no_ms[cand])) if cand.any() else None},
        "no_mpc_without_fast_paths_ms": {
            "p50": float(np.median(slow_ms)),
            "p99": float(np.percentile(slow_ms, 99)),
            "candidates_p50": float(np.median(slow_ms[cand])) if cand.any() else None,
        },
        "fast_paths_speedup_p50": float(np.median(slow_ms) / np.median(no_ms)),
        "nlp_mpc_warm_ms": {"p50": float(np.median(nlp_ms)), "p99": float(np.percentile(nlp_ms, 99))},
        "ratio_p50": float(np.median(nlp_ms) / np.median(no_ms)),
        "operator_share_of_no_replan_p50": float(np.median(share)),
    }


def episode_rate(n: int = 10, seed: int = 5000) -> dict:
    """NO-MPC episodes per second on one core (no video), planners built once."""
    import dataclasses

    from nomj.eval.episode.limits import reference_time
    from nomj.eval.episode.runner import make_planners, run
    from nomj.eval.episode.spec import EpisodeSpec, sample_task

    spec = EpisodeSpec(video=False)
    planners = make_planners(spec)
    specs = [dataclasses.replace(spec, seed=seed + i) for i in range(n)]

    t0 = time.perf_counter()
    t_refs = [reference_time(s, sample_task(s)[1]) for s in specs]
    t_ref_s = time.perf_counter() - t0
    run(specs[0], write=False, progress=False, planners=planners, t_ref=t_refs[0])  # warm-up (traces)
    t0 = time.perf_counter()
    outcomes = [
        run(s, write=False, progress=False, planners=planners, t_ref=t).metrics["termination"]
        for s, t in zip(specs, t_refs)
    ]
    wall = time.perf_counter() - t0
    return {
        "episodes": n,
        "seed": seed,
        "episodes_per_s_per_core_t_ref_given": n / wall,
        "episodes_per_s_per_core_t_ref_solved": n / (wall + t_ref_s),
        "mean_episode_s": wall / n,
        "mean_t_ref_solve_s": t_ref_s / n,
        "terminations": outcomes,
    }


def step_loop_cost(n: int = 10, seed: int = 5000, rounds: int = 2) -> dict:
    """Where a NO-MPC control step's time goes (µs a step): MuJoCo's ``mj_step``, the controller's
    ``act``, and the step loop's own Python (the rest of the episode's wall time: records, contacts,
    clearance, safety, sensing, set-up and metrics) — with :func:`~nomj.sim.driver.young_gc`, as
    every episode runs, and without it (the cyclic collector walking the whole heap). Each mode
    runs in a fresh process, as a sweep worker does (``n`` episodes after a warm-up, twice over;
    the modes alternate for ``rounds`` rounds); the rows of both are checked identical (a digest)."""
    import json
    import subprocess
    import sys

    runs: dict = {"young_gc": [], "full_gc": []}
    for r in range(rounds):
        for mode in ("young_gc", "full_gc") if r % 2 == 0 else ("full_gc", "young_gc"):
            code = f"from nomj.eval.bench.latency import _step_loop_process as f; f({mode!r}, {int(n)}, {int(seed)})"
            done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
            runs[mode].append(json.loads(done.stdout.strip().splitlines()[-1]))
    out = {"episodes": n, "seed": seed, "rounds": rounds}
    for mode, parts in runs.items():
        wall, act, phys, steps = (sum(p[k] for p in parts) for k in ("wall", "act", "physics", "steps"))
        out[mode] = {
            "steps": steps,
            "step_us": 1e6 * wall / steps,
            "mj_step_us": 1e6 * phys / steps,
            "act_us": 1e6 * act / steps,
            "loop_own_us": 1e6 * (wall - act - phys) / steps,
            "full_collections": sum(p["full_collections"] for p in parts),
        }
    out["records_identical"] = len({p["digest"] for parts in runs.values() for p in parts}) == 1
    out["loop_own_ratio"] = out["full_gc"]["loop_own_us"] / out["young_gc"]["loop_own_us"]
    out["step_ratio"] = out["full_gc"]["step_us"] / out["young_gc"]["step_us"]
    return out


def _step_loop_process(mode: str, n: int, seed: int) -> None:
    """One process of :func:`step_loop_cost`: prints one JSON line."""
    import dataclasses
    import gc
    import hashlib
    import inspect
    import json

    import mujoco

    import nomj.sim.driver as episode_module
    from nomj.eval.episode.runner import make_planners, run
    from nomj.eval.episode.spec import EpisodeSpec

    spec = EpisodeSpec(video=False)
    planners = make_planners(spec)
    if mode == "full_gc":  # run_episode without young_gc: the same arguments, in its order
        signature = inspect.signature(episode_module.run_episode)

        def plain(*args, **kwargs):
            bound = signature.bind(*args, **kwargs)
            bound.apply_defaults()
            return episode_module._run_episode(*bound.arguments.values())

        episode_module.run_episode = plain
    run(dataclasses.replace(spec, seed=seed - 1), write=False, progress=False, planners=planners, t_ref=40.0)
    physics = [0.0]
    mj_step = mujoco.mj_step

    def timed_step(m, d, nstep=1):
        t0 = time.perf_counter()
        mj_step(m, d, nstep)
        physics[0] += time.perf_counter() - t0

    mujoco.mj_step = timed_step
    digest, wall, act, steps = hashlib.sha256(), 0.0, 0.0, 0
    full0 = gc.get_stats()[2]["collections"]
    for _ in range(2):
        for i in range(n):
            t0 = time.perf_counter()
            ep = run(
                dataclasses.replace(spec, seed=seed + i), write=False, progress=False, planners=planners, t_ref=40.0
            )
            wall += time.perf_counter() - t0
            act += sum(x.get("act_s", 0.0) for x in ep.result.records)
            steps += len(ep.result.records)
            rows = [{k: v for k, v in x.items() if k != "act_s"} for x in ep.result.records]
            digest.update(json.dumps(rows, sort_keys=True).encode())
    mujoco.mj_step = mj_step
    full = gc.get_stats()[2]["collections"] - full0
    print(
        json.dumps(
            {
                "wall": wall,
                "act": act,
                "physics": physics[0],
                "steps": steps,
                "digest": digest.hexdigest(),
                "full_collections": full,
            }
        )
    )


def bench_latency(families=LATENCY_FAMILIES, n_tasks: int = 20, episodes: int = 10) -> dict:
    from nomj.eval.bench.solve import cpu_model, versions

    torch.set_num_threads(1)
    return {
        "machine": {"cpu": cpu_model(), "torch_threads": 1, **versions()},
        "plan_latency": [plan_latency(f, n_tasks=n_tasks) for f in families],
        "cost": cost_latency(),
        "replan": replan_latency(),
        "episodes": episode_rate(episodes),
        "step_loop": step_loop_cost(),
    }


def format_latency(r: dict) -> str:
    lines = [
        "plan latency, batch 1, end to end (µs, median; the fastest path in bold):",
        "| family | eager | torchscript | numpy | onnx | compiled | IPOPT zero start | speed-up |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for row in r["plan_latency"]:
        cells = []
        for k in ("eager", "torchscript", "numpy", "onnx", "compiled"):
            v = row["paths"].get(k)
            s = "-" if v is None else f"{v['median_us']:.0f}"
            cells.append(f"**{s}**" if k == row["best"] else s)
        lines.append(
            f"| {row['family']} | {' | '.join(cells)} | {row['ipopt_zero_start_median_us'] / 1e3:.1f} ms | "
            f"{row['speedup_vs_ipopt']:.0f}x |"
        )
    b11 = [row for row in r["plan_latency"] if "batch11" in row]
    if b11:
        lines += [
            "",
            "11 candidates in one forward pass (µs, median): "
            + ", ".join(
                f"{row['family']} numpy {row['batch11']['numpy']['median_us']:.0f} / onnx "
                f"{row['batch11']['onnx']['median_us']:.0f}"
                for row in b11
            ),
        ]
    cost = r.get("cost")
    if cost:
        lines += [
            "",
            f"J of a replan's plans ({cost['family']}, {cost['walls']} walls; µs, median): "
            + ", ".join(
                f"{b} plans fused {v['fused']['median_us']:.0f} / shared {v['shared']['median_us']:.0f} "
                f"({v['shared']['median_us'] / v['fused']['median_us']:.1f}x, |dJ| {v['max_abs_diff']:.0e})"
                for b, v in cost["widths"].items()
            ),
        ]
    rp, ep = r["replan"], r["episodes"]
    slow = rp.get("no_mpc_without_fast_paths_ms")
    if slow:
        lines += [
            "",
            f"NO-MPC replan with its fast paths p50 {rp['no_mpc_ms']['p50']:.2f} ms (with candidates "
            f"{rp['no_mpc_candidates_ms']['p50'] or float('nan'):.2f}, {rp['with_candidates']} replans), without "
            f"{slow['p50']:.2f} ms (with candidates {slow['candidates_p50'] or float('nan'):.2f}): "
            f"{rp['fast_paths_speedup_p50']:.1f}x, same observations",
        ]
    lines += [
        "",
        f"replan at the same observations ({rp['replans']} replans, seeds {rp['seeds']}): NO-MPC p50 "
        f"{rp['no_mpc_ms']['p50']:.2f} ms (p99 {rp['no_mpc_ms']['p99']:.2f}), NLP-MPC warm p50 "
        f"{rp['nlp_mpc_warm_ms']['p50']:.2f} ms (p99 {rp['nlp_mpc_warm_ms']['p99']:.2f}): {rp['ratio_p50']:.0f}x; "
        f"the operator's call is {100 * rp['operator_share_of_no_replan_p50']:.0f} % of a NO-MPC replan",
        f"NO-MPC episodes, one core, no video: {ep['episodes_per_s_per_core_t_ref_given']:.1f}/s with T* given "
        f"({ep['mean_episode_s'] * 1e3:.0f} ms an episode), {ep['episodes_per_s_per_core_t_ref_solved']:.2f}/s "
        f"solving T* ({ep['mean_t_ref_solve_s']:.2f} s a task)",
    ]
    sl = r.get("step_loop")
    if sl:
        y, f = sl["young_gc"], sl["full_gc"]
        lines += [
            f"a NO-MPC control step ({sl['episodes']} episodes twice, a fresh process per mode, {sl['rounds']} "
            f"rounds; rows identical: {sl['records_identical']}), µs: young_gc {y['step_us']:.0f} = mj_step "
            f"{y['mj_step_us']:.0f} + act {y['act_us']:.0f} + loop {y['loop_own_us']:.0f} ({y['full_collections']} "
            f"full collections); full GC {f['step_us']:.0f} = {f['mj_step_us']:.0f} + {f['act_us']:.0f} + "
            f"{f['loop_own_us']:.0f} ({f['full_collections']}): a step {sl['step_ratio']:.2f}x, the loop's own "
            f"Python {sl['loop_own_ratio']:.1f}x"
        ]
    return "\n".join(lines)
