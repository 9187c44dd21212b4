"""The route-conditioned maze families (maze*-v3): the cell route, its features, the operator
that bends it, and the NLP that ignores it."""

import numpy as np
import pytest
import torch
from conftest import assert_float32_close

from nomj.controllers.maze import wall_crossing
from nomj.problems import make
from nomj.problems.maze import grid_route, resample, route_features


@pytest.mark.parametrize("family", ["maze5-v3", "maze9-v3"])
def test_the_cell_route_runs_from_the_start_to_the_goal_through_free_cells(family):
    p = make(family)
    for t in p.sample_tasks(40, seed=11):
        grid = np.array([[ch == "0" for ch in row] for row in t.grid])
        route = grid_route(grid, t.x0, t.target)
        np.testing.assert_allclose(route[0], t.x0)
        np.testing.assert_allclose(route[-1], t.target)
        assert wall_crossing(route, t.walls) is None  # every segment stays in free cells
        # collinear cell centres are merged: no three consecutive points on one line
        for a, b, c in zip(route[:-2], route[1:-1], route[2:]):
            assert abs((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])) > 1e-12


def test_a_start_inside_a_wall_cell_leaves_from_the_nearest_free_cell():
    grid = np.array([[1, 1, 1], [0, 0, 1], [1, 1, 1]], dtype=bool)  # row y = 1 walled except x = 2
    route = grid_route(grid, (0.5, 0.48), (0.5, 0.1))  # start in wall cell (1, 1), goal in (1, 0)
    np.testing.assert_allclose(route[0], (0.5, 0.48))
    np.testing.assert_allclose(route[-1], (0.5, 0.1))
    assert len(route) == 2  # the nearest free cell of (1, 1) is (1, 0), the goal's own cell
    far = grid_route(grid, (1 / 6, 5 / 6), (1 / 6, 1 / 6))  # around the wall through column x = 2
    assert far[:, 0].max() == pytest.approx(5 / 6)
    walled = grid_route(np.array([[1, 0, 1]], dtype=bool), (1 / 6, 1 / 6), (5 / 6, 1 / 6))
    assert len(walled) == 2  # no route: the straight segment


def test_route_features_are_arc_length_points_with_their_cells():
    grid = np.array([[1, 1, 1], [0, 0, 1], [1, 1, 1]], dtype=bool)
    path = grid_route(grid, (1 / 6, 5 / 6), (1 / 6, 1 / 6))
    route = resample(path, 20)
    L = np.hypot(*np.diff(path, axis=0).T).sum()
    steps = np.hypot(*np.diff(route, axis=0).T)
    # equal arc-length steps: chords of L / 20, shorter only where a step turns a corner
    assert np.all(steps <= L / 20 + 1e-12) and np.median(steps) == pytest.approx(L / 20)
    f = route_features(grid, route)
    assert f.shape == (21, 11)
    # the first point's cell (0, 2) is a top-left corner: above and to the left lie outside (0)
    patch = f[0, 2:].reshape(3, 3)  # rows dy = -1, 0, 1
    assert patch[2].tolist() == [0, 0, 0] and patch[:, 0].tolist() == [0, 0, 0]
    assert patch[0].tolist() == [0, 0, 0]  # below it: the wall row (and outside)
    assert patch[1, 1] == 1 and patch[1, 2] == 1


def test_the_untrained_route_operator_follows_the_route_at_constant_speed():
    from nomj.operators import default_operator

    p = make("maze5-v3")
    tasks = p.sample_tasks(4, seed=5)
    env = p.tensors(tasks, dtype=torch.float64)
    op = default_operator(p).double().eval()
    with torch.no_grad():
        u, T = op.plan(p, env)
        J, xs = p.cost(env, u, None, return_states=True)
    assert T is None and u.shape == (4, p.n_steps, 2)
    for i, t in enumerate(tasks):
        knots = p.route(t)[:, :2]
        route = resample(knots, p.n_steps)
        np.testing.assert_allclose(xs[i].numpy(), route, atol=1e-6)  # the rollout of u is the route
        speed = np.hypot(*u[i].numpy().T)
        L = np.hypot(*np.diff(knots, axis=0).T).sum()  # T = 1: constant speed L, less on steps over a corner
        assert np.all(speed <= L * (1 + 1e-6)) and np.mean(np.abs(speed - L) < 1e-4 * L) > 0.9
        assert wall_crossing(xs[i].numpy(), t.walls) is None
    # one gradient step on the cost moves the plan (the head is zero, not frozen)
    op.train()
    opt = torch.optim.SGD(op.parameters(), lr=1e-3)
    loss = p.cost(env, op.plan(p, env)[0], None).mean()
    loss.backward()
    assert op.head.weight.grad.abs().sum() > 0
    opt.step()
    with torch.no_grad():
        assert not torch.allclose(op.plan(p, env)[0], u)


def test_the_route_is_an_operator_input_only():
    from nomj.solvers import NLPSolver

    p = make("maze5-v3")
    task = p.sample_tasks(1, seed=3)[0]
    assert "route" in p.arrays([task]) and "route" not in make("maze5-v2").arrays([task])
    solver = NLPSolver(p, "ipopt", options={"ipopt": {"max_iter": 2}})
    assert "route" not in solver._keys
    v2 = NLPSolver(make("maze5-v2"), "ipopt", options={"ipopt": {"max_iter": 2}})
    np.testing.assert_array_equal(solver.parameters(task), v2.parameters(task))  # the same NLP as v2's
    # the same tasks and cost as maze5-v2
    a, b = make("maze5-v3").sample_tasks(3, seed=9), make("maze5-v2").sample_tasks(3, seed=9)
    assert a == b
    with pytest.raises(ValueError, match="route_knots"):
        make("maze5-v3", route_knots=-1)


def test_the_vectorized_segment_test_agrees_with_the_scalar_one():
    from nomj.problems.paths import segment_hits_box, segments_hit_boxes

    rng = np.random.default_rng(0)
    p = rng.uniform(-0.2, 1.2, (600, 2))
    q = p + rng.normal(0, 0.3, (600, 2))
    q[::7, 0], q[::11, 1] = p[::7, 0], p[::11, 1]  # axis-parallel segments
    boxes = np.sort(rng.uniform(0, 1, (8, 2, 2)), axis=2).reshape(8, 4)
    for eps in (0.002, -0.018):
        fast = segments_hit_boxes(p, q, boxes, eps)
        slow = np.array([[segment_hits_box(a, b, box, eps) for box in boxes] for a, b in zip(p, q)])
        np.testing.assert_array_equal(fast, slow)
        assert 0.05 < fast.mean() < 0.5  # both hits and misses are exercised


def test_the_numpy_route_operator_matches_the_torch_one():
    from nomj.fastpath import NumpyMazeRoute
    from nomj.operators import default_operator
    from nomj.planners import OperatorPlanner

    p = make("maze5-v3")
    op = default_operator(p, heads=2)
    torch.nn.init.normal_(op.head.weight, std=0.05)  # bend the route and its timing
    fast, eager = OperatorPlanner(p, op), OperatorPlanner(p, op, compiled=False)
    assert isinstance(fast._fast, NumpyMazeRoute)
    for t in p.sample_tasks(3, seed=21):
        a, b = fast(t), eager(t)
        # float32 both
        assert_float32_close(a.states, b.states)
        # the controls are state differences x N / T: their roundoff is the states' x 2 N / T
        assert_float32_close(a.controls, b.controls, scale=2 * p.n_steps / a.horizon)
        assert np.abs(a.states - resample(p.route(t)[:, :2], p.n_steps)).max() > 1e-3  # bent
        assert np.std(np.hypot(*a.controls.T)) > 0.05  # and not at constant speed


def test_the_shipped_route_operator_drives_the_robot_through_a_maze_in_mujoco(tmp_path):
    from nomj.eval.episode.runner import run
    from nomj.eval.episode.spec import EpisodeSpec

    spec = EpisodeSpec(family="maze5-v3", controller="no-mpc", seed=8005, max_time=60.0, video=False)
    ep = run(spec, out_root=tmp_path, progress=False)
    m = ep.metrics
    assert m["termination"] == "goal" and m["plan_wall_crossings"] == 0
    assert m["min_clearance_m"] > 0.1  # the base never touched a wall
    # the recorded plans are the references the robot tracks: the gap is a tracking error, not
    # the distance to a path on the single integrator's own clock
    assert m["gap_max_m"] < 0.5 and m["replans"] > 3


def test_a_maze_family_without_a_shipped_operator_says_how_to_plan():
    from nomj.eval.episode.spec import EpisodeSpec

    with pytest.raises(ValueError, match="family: no operator is shipped for maze5-v1.*--planner ipopt"):
        EpisodeSpec(family="maze5-v1", controller="open-loop")
    EpisodeSpec(family="maze5-v1", controller="open-loop", planner="ipopt")  # the NLP needs no checkpoint
