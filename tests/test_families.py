"""Invariants over every registered family (in the manner of dm_control's suite_test)."""

import dataclasses

import numpy as np
import pytest
import torch

from nomj.problems import FAMILIES, make, make_from_config, resolve


@pytest.fixture(params=sorted(FAMILIES))
def problem(request):
    return make(request.param)


def test_zero_control_rollout_has_finite_cost(problem):
    tasks = problem.sample_tasks(4, seed=0)
    env = problem.tensors(tasks, dtype=torch.float64)
    u = torch.zeros(4, problem.n_steps, problem.nu, dtype=torch.float64)
    T = torch.ones(4, dtype=torch.float64) if problem.free_time else None
    J, xs = problem.cost(env, u, T, return_states=True)
    assert J.shape == (4,) and torch.all(torch.isfinite(J)) and torch.all(J >= 0)
    assert xs.shape == (4, problem.n_steps + 1, problem.nx)
    x0 = env["x0"]
    if problem.nx == 4:  # unicycle: heading and speed hold; the position coasts at v0
        T = 1.0 if problem.free_time else problem.config.horizon
        coast = x0[:, :2] + T * x0[:, 3:4] * torch.stack([torch.cos(x0[:, 2]), torch.sin(x0[:, 2])], -1)
        assert torch.allclose(xs[:, -1, 2:], x0[:, 2:]) and torch.allclose(xs[:, -1, :2], coast)
    else:
        assert torch.allclose(xs[:, -1], x0)  # zero control: nothing moves


def test_same_seed_same_tasks_other_seed_other_tasks(problem):
    a, b, c = problem.sample_tasks(3, 42), problem.sample_tasks(3, 42), problem.sample_tasks(3, 43)
    assert a == b
    assert a != c


def test_cost_gradient_reaches_every_control(problem):
    tasks = problem.sample_tasks(2, seed=1)
    env = problem.tensors(tasks, dtype=torch.float64)
    u = (0.1 * torch.randn(2, problem.n_steps, problem.nu, dtype=torch.float64)).requires_grad_()
    T = torch.full((2,), 1.5, dtype=torch.float64, requires_grad=True) if problem.free_time else None
    problem.cost(env, u, T).sum().backward()
    assert torch.all(torch.isfinite(u.grad))
    assert (u.grad.abs().sum(-1) > 0).float().mean() > 0.9
    if T is not None:
        assert torch.all(torch.isfinite(T.grad)) and torch.all(T.grad != 0)


def test_dimensions_are_consistent(problem):
    task = problem.sample(np.random.default_rng(0))
    arrays = problem.arrays([task])
    assert arrays["x0"].shape == (1, problem.nx)
    tok, mask, glob = problem.features(problem.tensors([task]))
    if task.kind == "navigation":  # no target: the route ahead is its tokens, with the walls and pedestrians
        assert arrays["route"].shape == (1, problem.config.route_points, 2)
        n_obstacles = len(task.route) + len(task.boxes) + len(task.bumps)
    else:
        assert arrays["target"].shape == (1, problem.nx)
        n_obstacles = len(getattr(task, "bumps", ())) + len(getattr(task, "walls", ()))
    assert tok.shape[:2] == mask.shape and glob.shape[0] == 1  # padding (delivery: up to max_bumps) is masked
    assert int(mask.sum()) == (n_obstacles if problem.has_tokens else 0)


def test_resolved_config_rebuilds_the_same_problem(problem):
    cfg = dataclasses.asdict(problem.config)
    import json

    again = make_from_config(problem.family_id, json.loads(json.dumps(cfg)))
    assert again.config == problem.config


def test_aliases_resolve_to_versioned_ids():
    assert resolve("unicycle") == "unicycle-v1"
    assert resolve("maze5") == "maze5-v3"  # an alias names the latest version
    with pytest.raises(ValueError, match="unicycle-v1"):
        resolve("unicycle-v7")


def test_intrinsic_dimensions_follow_the_paper():
    assert make("bumps2d").intrinsic_dim == (2 + 2) * 2
    assert make("bumps3d", n_bumps=3).intrinsic_dim == (3 + 2) * 3
    assert make("moving-bumps2d").intrinsic_dim == (2 * 2 + 2) * 2
    assert make("lqr3").intrinsic_dim + make("lqr3").initial_dim == 3


def test_samplers_follow_the_stated_distributions():
    rng = np.random.default_rng(0)
    uni = make("unicycle")
    targets = np.array([uni.sample(rng).target for _ in range(400)])
    assert targets[:, :2].min() >= 0.9 and targets[:, :2].max() <= 1.0
    assert targets[:, 2].min() < -2.5 and targets[:, 2].max() > 2.5 and np.all(targets[:, 3] == 0)
    bumps = make("bumps2d")
    tasks = [bumps.sample(rng) for _ in range(400)]
    c = np.array([b.center for t in tasks for b in t.bumps])
    s = np.array([b.sigma for t in tasks for b in t.bumps])
    assert c.min() >= 0.3 and c.max() <= 0.6 and s.min() >= 0.05 and s.max() <= 0.1
    x0 = np.array([t.x0 for t in tasks])
    in_l = ((x0[:, 1] >= 0.9) & (x0[:, 0] >= 0.5)) | ((x0[:, 0] >= 0.9) & (x0[:, 1] >= 0.5))
    assert np.all(in_l) and (x0[:, 0] < 0.9).mean() > 0.3 and (x0[:, 1] < 0.9).mean() > 0.3
    moving = make("moving-bumps2d")
    v = np.array([b.velocity for t in moving.sample_tasks(200, 1) for b in t.bumps])
    assert np.abs(v).max() <= 0.15 and np.abs(v).max() > 0.14


def test_delivery_pedestrians_stay_clear_of_walls():
    p = make("delivery")
    counts = []
    for task in p.sample_tasks(300, seed=2):
        counts.append(len(task.bumps))
        for b in task.bumps:
            assert b.sigma == 0.02
            assert min(w.distance(b.center) for w in task.walls) >= 3 * 0.02
            assert 0.25 <= min(b.center) and max(b.center) <= 0.8
    assert set(counts) == {0, 1, 2}


def test_robot_delivery_mixes_box_and_free_starts_and_places_pedestrians_near_the_start():
    p = make("delivery-robot-v2")
    tasks = p.sample_tasks(1000, seed=4)
    x0 = np.array([t.x0 for t in tasks])
    box = (x0[:, 0] <= 0.1) & (x0[:, 1] <= 0.1) & (x0[:, 2] >= 0) & (x0[:, 2] <= np.pi / 2)
    assert 0.45 < box.mean() < 0.6  # half from the box (and a few free starts fall in it)
    assert (x0[:, 2] < -0.5).mean() > 0.2  # free headings
    peds = [(t, b) for t in tasks for b in t.bumps]
    near = np.array([max(abs(b.center[0] - t.x0[0]), abs(b.center[1] - t.x0[1])) <= 0.15 for t, b in peds])
    assert 0.4 < near.mean() < 0.6
    for t, b in peds:
        assert b.height == 4.0 and np.hypot(b.center[0] - t.x0[0], b.center[1] - t.x0[1]) > 1.5 * b.sigma
        assert min(w.distance(b.center) for w in t.walls) >= b.sigma  # wall_clearance 1
    # the paper's placement for comparison: almost never near the start
    far = make("delivery-robot-v2", near_start=0.0).sample_tasks(1000, seed=4)
    near0 = [max(abs(b.center[0] - t.x0[0]), abs(b.center[1] - t.x0[1])) <= 0.15 for t in far for b in t.bumps]
    assert np.mean(near0) < 0.05
    with pytest.raises(ValueError, match="start_region"):
        make("delivery-robot-v2", start_region="corner")


def test_heading_representative_is_within_pi_of_the_target():
    from nomj.controllers.mpc import heading_near_target

    target = np.array([0.9, 0.9, 0.3, 0.0])
    for phi in (-3.1, 3.1, 0.3 + 2 * np.pi * 3, -7.0):
        out = heading_near_target(np.array([0.1, 0.2, phi, 0.5]), target)
        assert abs(out[2] - 0.3) <= np.pi + 1e-12
        assert np.isclose(np.cos(out[2]), np.cos(phi)) and np.isclose(np.sin(out[2]), np.sin(phi))
        np.testing.assert_array_equal(out[[0, 1, 3]], [0.1, 0.2, 0.5])


def test_the_numpy_cost_is_the_torch_cost(problem):
    """One definition, three backends: the numpy evaluation (the fast path) of the cost and the
    Euler states equals the torch one to rounding."""
    tasks = problem.sample_tasks(3, seed=2)
    rng = np.random.default_rng(0)
    u = rng.normal(0, 0.5, (3, problem.n_steps, problem.nu))
    T = rng.uniform(0.5, 2.0, 3) if problem.free_time else None
    Jt, xt = problem.cost(
        problem.tensors(tasks, dtype=torch.float64),
        torch.as_tensor(u),
        None if T is None else torch.as_tensor(T),
        return_states=True,
    )
    Jn, xn = problem.cost(problem.arrays(tasks), u, T, return_states=True)
    assert isinstance(Jn, np.ndarray) and Jn.shape == (3,)
    np.testing.assert_allclose(Jn, Jt.numpy(), rtol=1e-12)
    np.testing.assert_allclose(xn, xt.numpy(), rtol=0, atol=1e-12)
