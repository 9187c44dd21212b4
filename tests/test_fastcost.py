"""The replan's fast paths compute what the shared definitions compute.

* :mod:`nomj.fastcost`: the delivery cost J and states of a batch of plans, equal to
  ``problem.cost`` (float64) for standing and walking pedestrians, both bump normalizations, the
  prediction horizon, fixed and office layouts — and refused for a problem it does not compute;
* :class:`nomj.fastpath.OnnxDeepSets`: the operator's forward pass, equal to torch to float32
  rounding, at batch 1 and for candidates, fixed- and free-time operators;
* :func:`nomj.controllers.mpc.pedestrian_gaps`: the candidates' clearances, equal to the loop.
"""

import dataclasses

import numpy as np
import pytest
import torch
from conftest import assert_float32_close

from nomj import fastcost
from nomj.problems import make


def _plans(problem, rng, b):
    u = rng.normal(0.0, 25.0, (b, problem.n_steps, problem.nu))
    T = rng.uniform(0.3, 1.5, b) if problem.free_time else None
    return u, T


@pytest.mark.parametrize(
    "family, overrides",
    [
        ("delivery-robot-v4", {}),
        ("delivery-robot-v3", {"bump_normalization": "peak"}),
        ("delivery-robot-crowd-v1", {}),  # walking pedestrians, prediction horizon
        ("delivery-robot-crowd-v1", {"prediction_horizon": 0.0}),  # the paper's unbounded line
        ("delivery-robot-office-v2", {}),  # generated walls
    ],
)
def test_the_fused_cost_is_the_shared_definition(family, overrides, rng):
    problem = make(family, **overrides) if overrides else make(family)
    assert fastcost.supports(problem)
    for task in problem.sample_tasks(4, seed=31):
        arrays = problem.arrays([task])
        for b in (1, 2, 11):
            u, T = _plans(problem, rng, b)
            env = {**arrays, "x0": np.repeat(arrays["x0"], b, 0)}
            J, xs = problem.cost(env, u, T, return_states=True)
            Jf, xf = fastcost.delivery_cost(problem, arrays, u, T)
            np.testing.assert_allclose(Jf, J, rtol=1e-10)
            np.testing.assert_allclose(xf, xs, rtol=0, atol=1e-12)


def test_the_fused_cost_charges_a_robot_at_rest_the_barrier_it_stands_in():
    """Standing still for T on a pedestrian's centre costs w2·T·h (/(2πσ²) for density bumps) more than without it, and
    inside a wall w2·T·σ(λ·half-width)⁴ more (worked by hand, not by the shared definition)."""
    problem = make("delivery-robot-v4")
    c = problem.config
    T, sigma = 0.5, 0.02
    x0 = np.array([[0.5, 0.5, 0.0, 0.0]])
    u = np.zeros((1, problem.n_steps, 2))
    none = {
        "x0": x0,
        "target": np.array([[0.9, 0.9, 0.0, 0.0]]),
        "wall": np.array([[[0.4, 0.6, 0.4, 0.6]]]),
        "wall_w": np.zeros((1, 1)),
        "bump_c": np.array([[[0.5, 0.5]]]),
        "bump_sigma": np.full((1, 1), sigma),
        "bump_h": np.zeros((1, 1)),
        "bump_mask": np.ones((1, 1)),
    }
    J0 = fastcost.delivery_cost(problem, none, u, np.array([T]))[0][0]
    ped = {**none, "bump_h": np.ones((1, 1))}
    J_ped = fastcost.delivery_cost(problem, ped, u, np.array([T]))[0][0]
    peak = 1.0 / (2 * np.pi * sigma**2) if c.bump_normalization == "density" else 1.0
    assert J_ped - J0 == pytest.approx(c.w2 * T * peak, rel=1e-12)
    wall = {**none, "wall_w": np.ones((1, 1))}
    J_wall = fastcost.delivery_cost(problem, wall, u, np.array([T]))[0][0]
    assert J_wall - J0 == pytest.approx(c.w2 * T / (1 + np.exp(-c.sharpness * 0.1)) ** 4, rel=1e-12)


def test_the_fused_cost_refuses_a_problem_it_does_not_compute():
    from nomj.problems.delivery import DeliveryProblem

    class Other(DeliveryProblem):
        def integrand(self, t, x, u, env, ops):
            return 2.0 * super().integrand(t, x, u, env, ops)

    base = make("delivery-robot-v4")
    assert not fastcost.supports(Other(base.family_id, base.config))
    assert not fastcost.supports(make("delivery-robot-v4", sharpness=1000.0))  # exp(λ x) would overflow
    assert not fastcost.supports(make("unicycle-v1"))


def test_the_operator_planner_scores_with_the_fused_cost_and_gets_the_shared_numbers():
    from nomj.eval.bench.latency import without_fast_paths
    from nomj.eval.episode.runner import make_planners
    from nomj.eval.episode.spec import EpisodeSpec, planning_view

    planner = make_planners(EpisodeSpec(companions=False)).main
    slow = without_fast_paths(planner)
    assert planner._fused_cost and not slow._fused_cost
    view = planning_view(EpisodeSpec())
    from nomj.controllers.mpc import side_views

    for task in make("delivery-onpath-v2").sample_tasks(3, seed=12):
        task = view(task)
        variants = side_views(task, planner.problem.config.max_bumps)
        plans, costs = planner.plan_candidates(task, [], variants)
        plans_s, costs_s = slow.plan_candidates(task, [], variants)
        assert len(costs) == len(variants) + 1
        np.testing.assert_allclose(costs, costs_s, rtol=1e-4)  # the network: float32 on two paths
        for p, q in zip(plans, plans_s):
            assert_float32_close(p.states, q.states)


@pytest.mark.parametrize("family", ["delivery-robot-v4", "unicycle-v1"])
def test_the_onnx_forward_pass_is_the_torch_one(family):
    from nomj.checkpoint_arrays import shipped_checkpoint
    from nomj.fastpath import OnnxDeepSets, numpy_features
    from nomj.training import load_checkpoint

    problem, op, _, _ = load_checkpoint(shipped_checkpoint(family), family=family)
    onnx = OnnxDeepSets(op)
    tasks = problem.sample_tasks(11, seed=5)
    for b in (1, 11):
        feats = numpy_features(problem, arrays=problem.arrays(tasks[:b]))
        with torch.no_grad():
            u_t, T_t = op(*(torch.as_tensor(f) for f in feats))
        u_o, T_o = onnx(*feats)
        assert u_o.shape == tuple(u_t.shape)
        assert_float32_close(u_o, u_t.numpy())
        if T_t is None:
            assert T_o is None
        else:
            assert_float32_close(T_o, T_t.numpy())


def test_the_onnx_graph_is_exported_once_and_reloaded(tmp_path, monkeypatch):
    from nomj.checkpoint_arrays import shipped_checkpoint
    from nomj.fastpath import OnnxDeepSets
    from nomj.training import load_checkpoint

    monkeypatch.setenv("NOMJ_CACHE", str(tmp_path))
    _, op, _, _ = load_checkpoint(shipped_checkpoint("lqr2-v1"), family="lqr2-v1")
    OnnxDeepSets(op)
    files = list((tmp_path / "onnx").glob("*.onnx"))
    assert len(files) == 1
    stamp = files[0].stat().st_mtime_ns
    OnnxDeepSets(op)
    assert files[0].stat().st_mtime_ns == stamp
    with torch.no_grad():  # other weights, another graph
        next(op.parameters()).add_(1.0)
    OnnxDeepSets(op)
    assert len(list((tmp_path / "onnx").glob("*.onnx"))) == 2


def test_the_candidates_gaps_are_the_loop_s(rng):
    from nomj.controllers.mpc import pedestrian_gap, pedestrian_gaps
    from nomj.plan import Plan
    from nomj.problems.tasks import Bump

    for trial in range(100):
        plans = [
            Plan(
                controls=np.zeros((80, 2)), states=rng.uniform(0, 1, (81, 4)), horizon=rng.uniform(0.2, 1.5), source="x"
            )
            for _ in range(rng.integers(1, 8))
        ]
        bumps = [
            Bump(tuple(rng.uniform(0, 1, 2)), 0.03, 1.0, tuple(rng.normal(size=2)) if rng.uniform() < 0.5 else None)
            for _ in range(rng.integers(1, 5))
        ]
        tau = (0.0, 0.15)[trial % 2]
        loop = [pedestrian_gap(p, bumps, 0.02, tau, within=tau or None) for p in plans]
        np.testing.assert_allclose(
            pedestrian_gaps(plans, bumps, 0.02, tau, within=tau or None), loop, rtol=0, atol=1e-12
        )
    assert pedestrian_gaps(plans, (), 0.02) == [np.inf] * len(plans)
    mixed = [*plans, dataclasses.replace(plans[0], states=plans[0].states[:40], controls=plans[0].controls[:39])]
    np.testing.assert_allclose(
        pedestrian_gaps(mixed, bumps, 0.02), [pedestrian_gap(p, bumps, 0.02) for p in mixed], rtol=0, atol=1e-12
    )


def test_the_compiled_rollout_is_the_euler_recursion(rng):
    from nomj.problems.dynamics import UNICYCLE

    for _ in range(20):
        x0, u, dt = rng.normal(size=4), rng.normal(0.0, 10.0, (80, 2)), float(rng.uniform(0.001, 0.05))
        np.testing.assert_allclose(
            fastcost.unicycle_rollout(x0, u, dt), UNICYCLE.rollout_numpy(x0, u, dt), rtol=0, atol=1e-12
        )


def test_the_unicycle_planner_rolls_out_compiled_and_gets_the_shared_states():
    from nomj.checkpoint_arrays import shipped_checkpoint
    from nomj.eval.bench.latency import without_fast_paths
    from nomj.planners import OperatorPlanner
    from nomj.training import load_checkpoint

    problem, op, _, _ = load_checkpoint(shipped_checkpoint("unicycle-v1"), family="unicycle-v1")
    fast = OperatorPlanner(problem, op)
    slow = without_fast_paths(fast)
    assert fast._fast_rollout and not slow._fast_rollout and fast._compiled_plan and not slow._compiled_plan
    fast._compiled_plan = None  # the features and network in Python: the rollout alone is compiled
    slow._fast = fast._fast  # the same network path: the rollout alone differs
    for task in problem.sample_tasks(5, seed=8):
        a, b = fast(task), slow(task)
        np.testing.assert_array_equal(a.controls, b.controls)  # the same network path
        np.testing.assert_allclose(a.states, b.states, rtol=0, atol=1e-12)


def test_the_unicycle_plan_compiled_in_one_call_equals_features_network_and_rollout():
    import dataclasses

    from nomj.checkpoint_arrays import shipped_checkpoint
    from nomj.eval.bench.latency import without_fast_paths
    from nomj.planners import OperatorPlanner
    from nomj.problems.tasks import Bump
    from nomj.training import load_checkpoint

    problem, op, _, _ = load_checkpoint(shipped_checkpoint("unicycle-v1"), family="unicycle-v1")
    fast = OperatorPlanner(problem, op)
    assert fast._compiled_plan is not None
    slow = without_fast_paths(fast)  # numpy features, the numpy network, the shared rollout
    tasks = problem.sample_tasks(20, seed=9)
    tasks += [
        dataclasses.replace(tasks[0], bumps=()),  # no pedestrian: the pooled encoder is zero
        dataclasses.replace(tasks[1], bumps=(*tasks[1].bumps, Bump((0.5, 0.7), 0.08, 0.9))),  # three
    ]
    for task in tasks:
        a, b = fast(task), slow(task)
        assert a.horizon == b.horizon and a.controls.shape == b.controls.shape and a.states.shape == b.states.shape
        # float32 network: the loops sum in another order than BLAS
        np.testing.assert_allclose(a.controls, b.controls, rtol=1e-4, atol=2e-5)
        np.testing.assert_allclose(a.states, b.states, rtol=1e-4, atol=2e-5)
        np.testing.assert_allclose(a.states[0], task.x0, atol=1e-12)


def test_the_compiled_unicycle_plan_takes_only_what_it_reproduces_and_counts_its_work():
    from nomj import compute
    from nomj.checkpoint_arrays import shipped_checkpoint
    from nomj.fastcost import CompiledUnicyclePlan
    from nomj.planners import OperatorPlanner
    from nomj.problems import make
    from nomj.problems.unicycle import UnicycleProblem
    from nomj.training import load_checkpoint

    problem, op, _, _ = load_checkpoint(shipped_checkpoint("unicycle-v1"), family="unicycle-v1")

    class OtherFeatures(UnicycleProblem):
        def features(self, env):
            return super().features(env)

    other = OtherFeatures(problem.family_id, problem.config)
    assert CompiledUnicyclePlan.supports(problem, op) and not CompiledUnicyclePlan.supports(other, op)
    assert OperatorPlanner(other, op)._compiled_plan is None  # a subclass goes the general way
    _, delivery_op, _, _ = load_checkpoint(shipped_checkpoint("delivery-robot-v3"), family="delivery-robot-v3")
    assert not CompiledUnicyclePlan.supports(make("delivery-robot-v3"), delivery_op)
    planner = OperatorPlanner(problem, op)
    task = problem.sample_tasks(1, seed=3)[0]
    compute.take()
    planner(task)
    work = compute.take()
    assert work["forward_passes"] == 1 and work["forward_rows"] == 1 and work["forward_tokens"] == len(task.bumps)
    import pytest

    with pytest.raises(ValueError, match="task"):
        planner(make("delivery-robot-v3").sample_tasks(1, seed=0)[0])


def _delivery_tasks(problem, view, seed: int):
    """The planner's views of sampled tasks (the family's own pedestrians, walking where its tasks' do),
    and one view without any pedestrian."""
    tasks = [view(t) for t in problem.sample_tasks(4, seed=seed)]
    return tasks + [dataclasses.replace(tasks[0], bumps=())]  # no pedestrian: the walls alone pooled


@pytest.mark.parametrize("family", ["delivery-robot-v4", "delivery-robot-crowd-v1", "delivery-robot-office-v2"])
def test_the_compiled_delivery_replan_equals_features_network_and_fused_cost(family):
    """Views to scored plans in one compiled call: the plans those of numpy features + the network
    to float32 rounding (the loops sum in another order than BLAS), J that of :func:`delivery_cost`
    for the same controls to the last bit, candidates and the previous plan's tail included."""
    from nomj.checkpoint_arrays import shipped_checkpoint
    from nomj.controllers.mpc import side_views
    from nomj.planners import OperatorPlanner
    from nomj.sim.scene import robot_view
    from nomj.training import load_checkpoint

    problem, op, _, _ = load_checkpoint(shipped_checkpoint(family), family=family)
    fast = OperatorPlanner(problem, op)
    assert fast._compiled_views is not None
    general = OperatorPlanner(problem, op)
    general._compiled_views = None  # the general path: numpy features, the numpy network, the fused J
    for task in _delivery_tasks(problem, robot_view, seed=21):
        a, b = fast(task), general(task)
        assert a.controls.shape == b.controls.shape and a.states.shape == b.states.shape
        np.testing.assert_allclose(a.horizon, b.horizon, rtol=1e-5)
        np.testing.assert_allclose(a.controls, b.controls, rtol=1e-4, atol=1e-3)  # |u| up to ~10^3
        np.testing.assert_allclose(a.states[0], task.x0, atol=1e-12)
        tail = dataclasses.replace(b, horizon=0.8 * b.horizon)
        variants = side_views(task, problem.config.max_bumps)
        plans, costs = fast.plan_candidates(task, [tail], variants) if variants else fast.plan_and_score(task, [tail])
        plans = plans if isinstance(plans, list) else [plans]
        plans_g, costs_g = (
            general.plan_candidates(task, [tail], variants) if variants else general.plan_and_score(task, [tail])
        )
        np.testing.assert_allclose(costs, costs_g, rtol=1e-4)
        # J of the compiled path's own controls, by delivery_cost on the padded arrays: the same bits
        arrays = problem.arrays([task, *variants])
        arrays = {k: v[:1] for k, v in arrays.items()}
        u = np.stack([p.controls for p in plans] + [tail.controls])
        T = np.array([p.horizon for p in plans] + [tail.horizon])
        J, xs = fastcost.delivery_cost(problem, arrays, u, T)
        np.testing.assert_array_equal(costs, J)
        np.testing.assert_array_equal(np.stack([p.states for p in plans]), xs[: len(plans)])
        if variants:  # a companion's unscored candidates: the same plans, the states by the Euler loop
            unscored = fast.candidate_plans(task, variants)
            assert [p.extra["candidate"] for p in unscored] == [p.extra["candidate"] for p in plans]
            for p, q in zip(unscored, plans):
                np.testing.assert_array_equal(p.controls, q.controls)
                assert p.horizon == q.horizon
                np.testing.assert_allclose(p.states, q.states, rtol=0, atol=1e-12)


def test_the_compiled_delivery_replan_takes_only_what_it_reproduces_and_counts_its_work():
    from nomj import compute
    from nomj.checkpoint_arrays import shipped_checkpoint
    from nomj.controllers.mpc import side_views
    from nomj.fastcost import CompiledDeliveryPlan
    from nomj.planners import OperatorPlanner
    from nomj.problems.delivery import DeliveryProblem
    from nomj.sim.scene import robot_view
    from nomj.training import load_checkpoint

    problem, op, _, _ = load_checkpoint(shipped_checkpoint("delivery-robot-v4"), family="delivery-robot-v4")

    class OtherFeatures(DeliveryProblem):
        def features(self, env):
            return super().features(env)

    other = OtherFeatures(problem.family_id, problem.config)
    assert CompiledDeliveryPlan.supports(problem, op) and not CompiledDeliveryPlan.supports(other, op)
    assert OperatorPlanner(other, op)._compiled_views is None  # a subclass goes the general way
    _, uni_op, _, _ = load_checkpoint(shipped_checkpoint("unicycle-v1"), family="unicycle-v1")
    assert not CompiledDeliveryPlan.supports(problem, uni_op)
    fast = OperatorPlanner(problem, op)
    general = OperatorPlanner(problem, op)
    general._compiled_views = None
    task = robot_view(problem.sample_tasks(1, seed=5)[0])
    variants = side_views(task, problem.config.max_bumps)
    assert variants
    tail = fast(task)
    works = []
    for planner in (fast, general):  # the work meter counts what the padded numpy path counts
        compute.take()
        planner(task)
        planner.plan_and_score(task, [tail])
        planner.plan_candidates(task, [tail], variants)
        works.append(compute.take())
    assert works[0] == works[1] and works[0]["forward_rows"] == 2 + len(variants) + 1
    with pytest.raises(ValueError, match="task"):
        fast(make("unicycle-v1").sample_tasks(1, seed=0)[0])


def _shift_by_numpy(plan, elapsed, min_horizon):
    """shift_plan as numpy wrote it: four ``np.interp`` calls and a gather."""
    from nomj.plan import Plan

    n = len(plan.controls)
    elapsed = max(0.0, float(elapsed))
    horizon = max(plan.horizon - elapsed, min_horizon)
    t_new = elapsed + np.arange(n + 1) * horizon / n
    states = np.stack([np.interp(t_new, plan.times, plan.states[:, i]) for i in range(plan.states.shape[1])], 1)
    idx = np.minimum((t_new[:-1] / plan.dt).astype(int), n - 1)
    return Plan(controls=plan.controls[idx].copy(), states=states, horizon=horizon)


def test_the_compiled_shift_is_numpy_s_interp_to_the_last_bit(rng):
    from nomj.controllers.mpc import shift_plan
    from nomj.plan import Plan

    for _ in range(500):
        n, H = int(rng.integers(1, 100)), float(rng.uniform(0.01, 2.0))
        plan = Plan(controls=rng.normal(size=(n, 2)), states=rng.normal(size=(n + 1, 4)), horizon=H)
        # inside, on a knot, at and past the end
        for e in (0.0, float(rng.uniform(0, H)), plan.dt * int(rng.integers(0, n + 1)), H, 2 * H):
            a, b = shift_plan(plan, e, 0.01), _shift_by_numpy(plan, e, 0.01)
            assert a.horizon == b.horizon
            np.testing.assert_array_equal(a.states, b.states)
            np.testing.assert_array_equal(a.controls, b.controls)


def test_the_tracker_s_compiled_set_up_is_the_units_conversions(rng):
    from nomj.plan import Plan
    from nomj.sim.tracking import PlanTracker
    from nomj.units import Units

    for i in range(200):
        n = int(rng.integers(1, 100))
        states = rng.normal(size=(n + 1, 4))
        states[:, 2] *= 0.1 if i % 2 else 5.0  # continuous headings, and jumps of more than π (unwrapped)
        plan = Plan(controls=rng.normal(size=(n, 2)), states=states, horizon=float(rng.uniform(0.01, 2.0)))
        units = Units(length=float(rng.uniform(1, 20)), time=float(rng.uniform(1, 30)))
        tr = PlanTracker(plan, units)
        ref = units.state_to_si(plan.states)
        if not (np.abs(np.diff(ref[:, 2])) < np.pi).all():
            ref[:, 2] = np.unwrap(ref[:, 2])
        np.testing.assert_array_equal(tr._states_si, ref)
        np.testing.assert_array_equal(tr._controls_si, units.controls_to_si(plan.controls))
        np.testing.assert_array_equal(tr._times_si, units.to_si_time(plan.times))
