"""casadi NLP baselines: built once, re-solved with parameters, matching oracles and each other."""

import numpy as np
import pytest

from nomj.problems import LQRTask, make
from nomj.problems.lqr import optimal_control, optimal_cost
from nomj.solvers import NLPSolver, evaluate_cost


@pytest.mark.parametrize("case", [(0.8, 0.4), (0.6, 1.5), (0.9, -0.5)])
def test_nlp_matches_the_lqr_closed_form(case):
    task = LQRTask(x0=case[0], xi=case[1])
    costs, errors = {}, {}
    for n in (1000, 2000):
        plan = NLPSolver(make("lqr2", n_steps=n), "ipopt").solve(task)
        assert plan.success
        costs[n] = plan.cost
        errors[n] = np.abs(plan.controls[:, 0] - optimal_control(np.arange(n) / n, *case)).max()
    exact = optimal_cost(*case)
    # Euler is first order: Richardson extrapolation of two grids removes the O(1/N) term
    assert abs(2 * costs[2000] - costs[1000] - exact) < 1e-4
    assert abs(costs[2000] - exact) < 1e-3
    assert errors[2000] < 2e-3 and errors[2000] < 0.6 * errors[1000]


@pytest.mark.parametrize("family", ["unicycle", "bumps2d"])
def test_ipopt_and_fatrop_agree(family):
    problem = make(family)
    ipopt, fatrop = NLPSolver(problem, "ipopt"), NLPSolver(problem, "fatrop")
    agree = 0
    for task in problem.sample_tasks(6, seed=11):
        a, b = ipopt.solve(task), fatrop.solve(task)
        assert a.success and b.success
        # both are local solvers from the same start: they agree on most tasks ...
        agree += abs(a.cost - b.cost) < 1e-5 * max(1.0, a.cost)
        # ... and started at IPOPT's optimum, fatrop stays there: it solves the same NLP
        c = fatrop.solve(task, warm_start=a)
        assert c.success and c.cost == pytest.approx(a.cost, rel=1e-6)
    assert agree >= 3


def test_built_once_parameters_really_change_the_solution():
    problem = make("unicycle")
    solver = NLPSolver(problem, "ipopt")
    a, b = problem.sample_tasks(2, seed=3)
    pa, pb, pa2 = solver.solve(a), solver.solve(b), solver.solve(a)
    assert np.allclose(pa.controls, pa2.controls, atol=1e-9)
    assert not np.allclose(pa.controls, pb.controls, atol=1e-3)
    # the reported cost is the problem's own J of the returned controls
    assert pa.cost == pytest.approx(evaluate_cost(problem, a, pa), rel=1e-12)
    # and the states are the Euler rollout of the controls
    states = problem.dynamics.rollout_numpy(a.x0, pa.controls, problem.config.horizon / problem.n_steps)
    assert np.abs(states - pa.states).max() < 1e-6


def test_warm_start_from_the_solution_converges_at_once():
    problem = make("unicycle")
    solver = NLPSolver(problem, "ipopt")
    task = problem.sample_tasks(1, seed=5)[0]
    cold = solver.solve(task)
    warm = solver.solve(task, warm_start=cold)
    assert warm.success and warm.iterations < cold.iterations and warm.cost == pytest.approx(cold.cost, rel=1e-6)


def test_multistart_is_never_worse_than_the_zero_start():
    problem = make("unicycle")
    solver = NLPSolver(problem, "ipopt")
    for i, task in enumerate(problem.sample_tasks(4, seed=8)):
        zero = solver.solve(task)
        best = solver.solve_multistart(task, k=4, seed=i)
        assert best.cost <= zero.cost + 1e-9 and len(best.extra["start_costs"]) == 4


def test_free_time_delivery_solves_with_positive_T():
    problem = make("delivery")
    solver = NLPSolver(problem, "ipopt")
    for task in problem.sample_tasks(3, seed=3):
        plan = solver.solve(task)
        assert plan.success, plan.status
        lo, hi = solver.horizon_bounds
        assert lo <= plan.horizon <= hi and plan.horizon > 0.5
        # the plan ends near the target: the terminal term dominates a bad ending
        assert np.linalg.norm(plan.states[-1, :2] - np.array(task.target[:2])) < 0.05


def test_bad_solver_and_oversized_task_are_clear_errors():
    with pytest.raises(ValueError, match="solver"):
        NLPSolver(make("unicycle"), "snopt")
    problem = make("unicycle")
    big = make("unicycle", n_bumps=4).sample_tasks(1, seed=0)[0]
    solver = NLPSolver(problem, "ipopt")
    with pytest.raises(ValueError, match="bump_c"):  # the parameter vector of this NLP has no room for it
        solver.parameters(big)
    assert solver.solve(big).controls.shape == (problem.n_steps, problem.nu)  # a wider NLP solves it
    assert (solver._pad["max_walls"], 4) in solver._larger
