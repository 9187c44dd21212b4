"""nomj bench latency at a tiny size: every path measured, the ratios consistent with the timings."""

import numpy as np
import pytest
from conftest import assert_float32_close


def test_plan_latency_measures_every_cpu_path_and_the_nlp():
    from nomj.eval.bench.latency import plan_latency

    r = plan_latency("lqr2-v1", n_tasks=3, repeats=2, nlp_tasks=2)
    assert set(r["paths"]) == {"eager", "torchscript", "numpy", "onnx"}
    assert set(r["batch11"]) == {"numpy", "onnx"}
    assert r["planner_path"] == "NumpyDeepSets"  # lqr2-v1's small network: numpy (ONNX_MIN_PARAMETERS)
    best = min(r["paths"], key=lambda k: r["paths"][k]["median_us"])
    assert r["best"] == best
    assert r["speedup_vs_ipopt"] == pytest.approx(r["ipopt_zero_start_median_us"] / r["paths"][best]["median_us"])


def test_replan_latency_times_both_controllers_at_the_same_observations():
    from nomj.eval.bench.latency import replan_latency

    r = replan_latency(seeds=(5000,), max_replans=4)
    assert r["replans"] == 4
    assert r["no_mpc_ms"]["p50"] > 0 and r["nlp_mpc_warm_ms"]["p50"] > 0
    assert r["ratio_p50"] == pytest.approx(r["nlp_mpc_warm_ms"]["p50"] / r["no_mpc_ms"]["p50"])
    assert 0.0 < r["operator_share_of_no_replan_p50"] < 1.0
    slow = r["no_mpc_without_fast_paths_ms"]
    assert r["fast_paths_speedup_p50"] == pytest.approx(slow["p50"] / r["no_mpc_ms"]["p50"])


def test_cost_latency_times_both_definitions_on_the_same_plans():
    from nomj.eval.bench.latency import cost_latency

    r = cost_latency(widths=(1, 11), repeats=3)
    assert set(r["widths"]) == {"1", "11"}
    for v in r["widths"].values():
        assert v["fused"]["median_us"] > 0 and v["shared"]["median_us"] > 0
        assert v["max_abs_diff"] < 1e-8


def test_the_numpy_replan_scores_what_the_traced_one_scores():
    """The keep-better costs of the numpy fast path equal the traced torch path's (float32) ones."""
    from nomj.controllers.mpc import shift_plan
    from nomj.eval.episode.runner import make_planners
    from nomj.eval.episode.spec import EpisodeSpec, planning_view
    from nomj.problems import make

    planner = make_planners(EpisodeSpec(companions=False)).main
    view = planning_view(EpisodeSpec())
    for task in make("delivery-onpath-v1").sample_tasks(3, seed=11):
        task = view(task)
        tail = shift_plan(planner(task), 0.1)
        plan_np, costs_np = planner.plan_and_score(task, [tail])
        fast, planner._fast = planner._fast, None
        try:
            plan_t, costs_t = planner.plan_and_score(task, [tail])
        finally:
            planner._fast = fast
        np.testing.assert_allclose(costs_np, costs_t, rtol=1e-4)
        assert_float32_close(plan_np.states, plan_t.states)


@pytest.mark.slow
def test_the_step_loop_costs_split_and_the_gc_mode_never_changes_a_record():
    from nomj.eval.bench.latency import step_loop_cost

    r = step_loop_cost(n=1, rounds=1)
    for mode in ("young_gc", "full_gc"):
        m = r[mode]
        assert m["steps"] > 100 and m["mj_step_us"] > 0 and m["act_us"] > 0
        assert m["step_us"] == pytest.approx(m["mj_step_us"] + m["act_us"] + m["loop_own_us"])
    assert r["young_gc"]["full_collections"] <= r["full_gc"]["full_collections"]
    assert r["records_identical"]
