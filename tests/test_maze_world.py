"""Mazes end to end: NLP wall padding, wall crossings, MJCF maze worlds at scale, maze paths
within the robot's limits, a maze episode in MuJoCo."""

import numpy as np
import pytest

from nomj.problems import MazeTask, Wall, make
from nomj.solvers import NLPSolver
from nomj.units import DEFAULT_UNITS


@pytest.mark.slow
def test_the_nlp_pads_walls_to_the_family_maximum():
    p = make("maze9-v1")
    tasks = p.sample_tasks(60, seed=2024)
    many = max(tasks, key=lambda t: len(t.walls))
    seed0 = len(p.sample_tasks(1, seed=0)[0].walls)
    assert len(many.walls) > seed0  # the bug of issue 12: the NLP was padded to seed 0's 12 walls
    solver = NLPSolver(p, "ipopt")
    assert solver._pad["max_walls"] == p.max_walls >= len(many.walls)
    assert solver.parameters(many).shape == solver.parameters(tasks[0]).shape
    # a task beyond the family's maximum still solves (a wider NLP, built once)
    extra = MazeTask(
        many.x0,
        many.target,
        many.walls + tuple(Wall(0.0, 0.01, y, y + 0.01) for y in np.linspace(0.3, 0.6, p.max_walls)),
    )
    small = make("maze5-v1")
    s5 = NLPSolver(small, "ipopt", options={"ipopt": {"max_iter": 3}})
    big = MazeTask((1.0, 1.0), (0.0, 0.0), tuple(Wall(0.0, 0.01, y, y + 0.01) for y in np.linspace(0.1, 0.8, 8)))
    assert s5.solve(big).controls.shape == (500, 2) and (8, s5._pad["max_bumps"]) in s5._larger
    assert len(extra.walls) > p.max_walls


def test_a_path_built_to_cross_a_wall_is_detected():
    from nomj.controllers.maze import wall_crossing

    walls = (Wall(0.4, 0.6, 0.0, 0.5),)
    through = np.stack([np.linspace(0.1, 0.9, 50), np.full(50, 0.3)], 1)
    around = np.concatenate(
        [
            np.stack([np.full(20, 0.1), np.linspace(0.3, 0.8, 20)], 1),
            np.stack([np.linspace(0.1, 0.9, 30), np.full(30, 0.8)], 1),
        ]
    )
    grazing = np.stack([np.linspace(0.1, 0.9, 50), np.full(50, 0.501)], 1)  # along the face
    assert wall_crossing(through, walls) is not None
    assert wall_crossing(around, walls) is None and wall_crossing(grazing, walls) is None


def test_the_mjcf_maze_has_one_box_per_merged_wall_at_scale():
    from nomj.sim.scene import build_scene

    task = make("maze5-v2").sample_tasks(1, seed=3)[0]
    scene = build_scene(task)
    assert len(scene.wall_geoms) == len(task.walls)  # maze rectangles + the 4 boundary walls
    L = DEFAULT_UNITS.length
    for g, w in zip(scene.wall_geoms, task.walls):
        half = scene.model.geom_size[g][:2]
        np.testing.assert_allclose(half, [(w.x_right - w.x_left) / 2 * L, (w.y_top - w.y_bottom) / 2 * L])
    assert L / 5 == pytest.approx(2.0)  # 5x5 corridors are 2 m wide for a 0.36 m robot


def test_time_parameterization_keeps_the_robot_limits():
    from nomj.controllers.maze import A_MAX, V_MAX, path_limits, time_parameterize

    t = np.linspace(0, 1, 400)
    zigzag = np.stack([0.1 + 0.8 * t, 0.5 + 0.2 * np.sign(np.sin(12 * t)) * np.abs(np.sin(12 * t)) ** 0.3], 1)
    plan = time_parameterize(zigzag, DEFAULT_UNITS)
    v, a = path_limits(plan, DEFAULT_UNITS)
    assert v <= V_MAX + 1e-6 and a <= A_MAX * 1.05
    assert plan.states[0, 3] == 0.0 and plan.states[-1, 3] == 0.0
    np.testing.assert_allclose(plan.states[-1, :2], zigzag[-1], atol=1e-6)  # it ends where the path ends


def test_a_maze_episode_runs_end_to_end(tmp_path):
    from nomj.eval.episode.runner import run
    from nomj.eval.episode.spec import EpisodeSpec

    spec = EpisodeSpec(family="maze5-v2", controller="open-loop", planner="ipopt", seed=4, max_time=6.0, video=False)
    ep = run(spec, out_root=tmp_path, progress=False)
    m = ep.metrics
    assert m["termination"] in ("timeout", "goal") and m["path_length_m"] > 0.5
    assert m["plan_wall_crossings"] == 0 and m["sensing"] == "none"
    assert (ep.run_dir / "episode.jsonl").is_file()
    with pytest.raises(ValueError, match="controller"):
        EpisodeSpec(family="maze5-v1", controller="no-mpc")


def test_a_gymnasium_robotics_maze_map_becomes_a_world():
    from nomj.problems.maze import task_from_maze_map
    from nomj.sim.scene import build_scene

    u_maze = [[1, 1, 1, 1, 1], [1, "r", 0, 0, 1], [1, 1, 1, 0, 1], [1, "g", 0, 0, 1], [1, 1, 1, 1, 1]]
    task = task_from_maze_map(u_maze)
    assert task.x0 == pytest.approx((0.3, 0.7)) and task.target == pytest.approx((0.3, 0.3))
    scene = build_scene(task)
    assert len(scene.wall_geoms) == len(task.walls) >= 4
    with pytest.raises(ValueError, match="maze_map"):
        task_from_maze_map([[1, 1], [1, "x"]])


@pytest.mark.slow
def test_the_maze_nlp_starts_on_a_route_and_crosses_no_wall():
    from nomj.controllers.maze import wall_crossing

    p = make("maze5-v2")
    solver = NLPSolver(p, "ipopt")
    for t in p.sample_tasks(3, seed=77):
        guess = solver.maze_route_guess(t)
        assert guess.shape == solver.initial_guess(t).shape
        plan = solver.solve_multistart(t, k=3, seed=0)
        assert plan.success and wall_crossing(plan.states, t.walls) is None


class _Paths:
    """A maze planner that answers with the given paths in turn (last one repeated)."""

    def __init__(self, paths):
        self.paths, self.calls = paths, 0

    def __call__(self, task, warm_start=None):
        from nomj.plan import Plan

        xy = self.paths[min(self.calls, len(self.paths) - 1)]
        self.calls += 1
        return Plan(controls=np.zeros((len(xy) - 1, 2)), states=xy, horizon=1.0, source="operator")


def test_the_maze_replanner_never_swaps_a_clear_route_for_a_shorter_one_through_a_wall():
    from nomj.api.types import Observation
    from nomj.controllers.maze import MazeReplanner, wall_crossing

    wall = Wall(0.4, 0.6, 0.0, 0.5)
    task = MazeTask(x0=(0.1, 0.3), target=(0.9, 0.3), walls=(wall,))
    around = np.concatenate(
        [
            np.stack([np.full(20, 0.1), np.linspace(0.3, 0.8, 20)], 1),
            np.stack([np.linspace(0.1, 0.9, 30), np.full(30, 0.8)], 1),
            np.stack([np.full(20, 0.9), np.linspace(0.8, 0.3, 20)], 1),
        ]
    )
    through = np.stack([np.linspace(0.1, 0.9, 50), np.full(50, 0.3)], 1)
    assert wall_crossing(around, task.walls) is None and wall_crossing(through, task.walls) is not None
    ctrl = MazeReplanner(_Paths([around, through]), DEFAULT_UNITS)
    ctrl.reset(task)

    def obs(t):
        state = np.array([0.1, 0.3, 0.0, 0.0])
        return Observation(t, state, DEFAULT_UNITS.state_to_si(state), np.array(task.target), task.walls, ())

    ctrl.act(obs(0.0))
    tracker = ctrl.tracker
    b = ctrl.act(obs(1.0))  # the replan answers through the wall: the clear route is kept
    assert ctrl.kept == 1 and ctrl.crossings == 0
    assert wall_crossing(ctrl._route, task.walls) is None
    # ... on its own timing: no new reference restarted beside the robot (it never turned onto the
    # route when re-timed from its position at every replan)
    assert ctrl.tracker is tracker and b.replanned and b.plan is None
