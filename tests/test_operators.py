"""Operators: shapes, permutation invariance, gradients to every parameter, padding."""

import pytest
import torch
from conftest import assert_float32_close

from nomj.operators import DeliveryOperator, MazeOperator, default_operator, featurize
from nomj.problems import make


def _small(problem):
    from nomj.problems import MazeProblem

    if isinstance(problem, MazeProblem) and problem.config.route_knots:
        op = default_operator(problem, width=32, layers=1, heads=2)
        torch.nn.init.normal_(op.head.weight, std=1e-3)  # zero at init: nothing upstream would get a gradient
        return op
    if isinstance(problem, MazeProblem):
        return default_operator(problem, width=32, enc_layers=2, head_layers=2)
    if problem.free_time:
        return default_operator(problem)
    return default_operator(problem, enc_width=32, head_width=32)


FAMILIES = ["bumps2d", "moving-bumps3d", "unicycle", "maze5-v2", "maze5-v3", "delivery", "lqr2"]


@pytest.mark.parametrize("family", FAMILIES)
def test_plan_shapes(family):
    problem = make(family)
    op = _small(problem)
    env = problem.tensors(problem.sample_tasks(3, seed=0))
    u, T = op.plan(problem, env)
    assert u.shape == (3, problem.n_steps, problem.nu)
    assert (T is not None) == problem.free_time
    if T is not None:
        assert T.shape == (3,) and torch.all(T > 0)


def _permuted(tokens, mask, seed):
    g = torch.Generator().manual_seed(seed)
    perm = torch.randperm(tokens.shape[1], generator=g)
    return tokens[:, perm], mask[:, perm]


@pytest.mark.parametrize(
    "op_factory",
    [
        lambda p: default_operator(p, enc_width=32, head_width=32),
        lambda p: default_operator(p, enc_width=32, head_width=32, time_mode="query"),
    ],
    ids=["deepsets-grid", "deepsets-query"],
)
def test_deepsets_permutation_invariance(op_factory):
    problem = make("bumps2d", n_bumps=5)
    op = op_factory(problem)
    tok, mask, glob = featurize(problem, problem.tensors(problem.sample_tasks(4, seed=1)))
    u, _ = op(tok, mask, glob)
    for seed in range(3):
        u2, _ = op(*_permuted(tok, mask, seed), glob)
        assert (u - u2).abs().max() < 1e-5
    # but the bumps matter
    u3, _ = op(tok[:, :1], mask[:, :1], glob)
    assert (u - u3).abs().max() > 1e-4


def test_maze_operator_permutation_invariance_and_padding():
    problem = make("maze5-v1")
    op = MazeOperator(n_steps=problem.n_steps, width=32, enc_layers=2, head_layers=2)
    tasks = problem.sample_tasks(3, seed=2)
    tok, mask, glob = featurize(problem, problem.tensors(tasks))
    u, _ = op(tok, mask, glob)
    for seed in range(3):
        assert (u - op(*_permuted(tok, mask, seed), glob)[0]).abs().max() < 1e-5
    # extra padding walls change nothing
    tok_p, mask_p, glob_p = featurize(problem, problem.tensors(tasks, max_walls=tok.shape[1] + 5))
    assert (u - op(tok_p, mask_p, glob_p)[0]).abs().max() < 1e-5


@pytest.mark.parametrize("attention", ["paper", "cross"])
def test_delivery_operator_permutation_invariance_and_bounds(attention):
    problem = make("delivery")
    op = DeliveryOperator(n_steps=problem.n_steps, attention=attention, u_max=3.0, a_max=2.0)
    tasks = [t for t in problem.sample_tasks(20, seed=3) if len(t.bumps) == 2][:3]
    tok, mask, glob = featurize(problem, problem.tensors(tasks))
    assert tok.shape[-1] == 12  # Appendix D's 12-d obstacle token
    u, T = op(tok, mask, glob)
    for seed in range(3):
        u2, T2 = op(*_permuted(tok, mask, seed), glob)
        assert (u - u2).abs().max() < 1e-5 and (T - T2).abs().max() < 1e-5
    assert u[..., 0].abs().max() <= 3.0 and u[..., 1].abs().max() <= 2.0


@pytest.mark.parametrize("family", FAMILIES)
def test_every_parameter_gets_a_gradient(family):
    problem = make(family)
    op = _small(problem)
    env = problem.tensors(problem.sample_tasks(4, seed=4))
    if family == "delivery":  # make sure pedestrians are present so every path is exercised
        env = problem.tensors([t for t in problem.sample_tasks(30, seed=4) if t.bumps][:4])
    u, T = op.plan(problem, env)
    problem.cost(env, u, T).mean().backward()
    missing = [n for n, p in op.named_parameters() if p.grad is None or not torch.any(p.grad != 0)]
    assert not missing, missing


@pytest.mark.parametrize("architecture", ["deepsets", "attention"])
def test_compiled_planner_matches_the_eager_operator(architecture):
    import dataclasses

    from nomj.planners import OperatorPlanner

    problem = make("delivery-robot-v2")
    op = default_operator(problem, architecture=architecture)
    fast, eager = OperatorPlanner(problem, op, compiled=True), OperatorPlanner(problem, op, compiled=False)
    tasks = problem.sample_tasks(12, seed=5)
    counts = set()
    for task in tasks + [dataclasses.replace(tasks[0], bumps=())]:
        a, b = fast(task), eager(task)
        counts.add(len(task.bumps))
        assert_float32_close(a.controls, b.controls)
        assert_float32_close(a.states, b.states)
        assert a.horizon == pytest.approx(b.horizon, abs=1e-5)
    assert counts == {0, 1, 2}  # tasks are padded: one trace (or the numpy path) serves every obstacle count
    # deepsets: plain plans take the numpy fast path and trace nothing; attention: one trace
    assert (fast._fast is not None, len(fast._traced)) == ((True, 0) if architecture == "deepsets" else (False, 1))
    for task in tasks[:3]:  # the keep-better replan (numpy or traced) plans what the plain call plans
        plan, costs = fast.plan_and_score(task, [])
        assert_float32_close(plan.controls, fast(task).controls)


def test_time_scaled_controls_retime_a_path_at_rest():
    from nomj.operators import DeepSetsOperator

    problem = make("delivery-robot-v2")
    scaled = default_operator(problem)  # deepsets, time_scaled
    raw = DeepSetsOperator(**{**scaled.spec()["kwargs"], "time_scaled": False})
    raw.load_state_dict(scaled.state_dict())
    env = problem.tensors(problem.sample_tasks(4, seed=3))
    env["x0"][:, 3] = 0.0  # at rest
    u, T = scaled.plan(problem, env)
    w, T2 = raw.plan(problem, env)
    torch.testing.assert_close(T, T2)
    torch.testing.assert_close(u * torch.stack([T, T**2], -1)[:, None], w)
    # the same normalized outputs over twice the horizon trace the same path, only slower
    u_slow = w / torch.stack([2 * T, (2 * T) ** 2], -1)[:, None]
    xs = problem.rollout(env, u, T)
    xs_slow = problem.rollout(env, u_slow, 2 * T)
    torch.testing.assert_close(xs[..., :3], xs_slow[..., :3], atol=1e-5, rtol=0)
    torch.testing.assert_close(xs_slow[..., 3], xs[..., 3] / 2, atol=1e-5, rtol=0)


def test_plan_and_score_matches_the_plan_and_the_problem_cost():
    import numpy as np

    from nomj.controllers.mpc import plan_costs, shift_plan
    from nomj.planners import OperatorPlanner

    problem = make("delivery-robot-v2")
    planner = OperatorPlanner(problem, default_operator(problem))
    tasks = problem.sample_tasks(4, seed=9)
    prev = planner(tasks[0])
    for task in tasks:
        tail = shift_plan(prev, 0.04)
        plan, costs = planner.plan_and_score(task, [tail])
        ref = planner(task)
        assert_float32_close(plan.controls, ref.controls)
        assert_float32_close(plan.states, ref.states)
        np.testing.assert_allclose(costs, plan_costs(problem, task, [ref, tail]), rtol=1e-4)
    alone, (c,) = planner.plan_and_score(tasks[0], [])
    assert c == pytest.approx(plan_costs(problem, tasks[0], [alone])[0], rel=1e-4)


@pytest.mark.parametrize("family", ["unicycle-v1", "moving-bumps3d-v1", "lqr3-v1", "delivery-robot-v3"])
def test_the_numpy_fast_path_computes_the_operators_outputs(family):
    import numpy as np

    from nomj.fastpath import NumpyDeepSets, numpy_features

    problem = make(family)
    torch.manual_seed(1)
    op = default_operator(problem).eval()
    for p in op.parameters():  # not a fresh init's near-zero outputs: weights of a trained scale
        p.data.mul_(3.0)
    fast = NumpyDeepSets(op)
    for task in problem.sample_tasks(5, seed=9):
        with torch.inference_mode():
            u, T = op.plan(problem, problem.tensors([task]))
        uf, Tf = fast(*numpy_features(problem, task))
        scale = float(u.abs().max())
        assert scale > 1e-3 and np.abs(uf - u.numpy()).max() <= 1e-5 * max(scale, 1.0)
        assert (T is None and Tf is None) or abs(float(Tf[0]) - float(T[0])) <= 1e-5 * float(T[0])
    with pytest.raises(ValueError, match="operator"):
        NumpyDeepSets(default_operator(make("maze5-v2")))
