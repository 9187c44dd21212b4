"""Generated floor plans (nomj.problems.floorplan): always usable, seeded, measured."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from nomj.problems import make
from nomj.problems.delivery import ROOM_WALLS
from nomj.problems.floorplan import FloorPlanConfig, check, difficulty, generate, route
from nomj.problems.tasks import Wall

BOUNDARY = tuple(Wall(*w) for w in ROOM_WALLS)


def _unusable(seeds) -> list:
    return [(s, why) for s in seeds if (why := check(generate(np.random.default_rng(s)), BOUNDARY))]


def test_generated_layouts_have_a_route_and_a_free_start():
    assert _unusable(range(100)) == []


@pytest.mark.slow
def test_no_layout_of_10000_seeds_is_unusable():
    assert _unusable(range(10_000)) == []


def test_layouts_are_seeded_and_varied():
    a, b = generate(np.random.default_rng(5)), generate(np.random.default_rng(5))
    assert a == b
    plans = [generate(np.random.default_rng(s)) for s in range(60)]
    assert len({p.spaces for p in plans}) >= 4 and sum(p.furniture for p in plans) > 60
    assert all(p.doors >= p.spaces - 1 for p in plans)  # a spanning tree of doorways at least


def test_the_office_family_samples_generated_layouts_and_runs_an_episode():
    from nomj.eval.episode.runner import run
    from nomj.eval.episode.spec import EpisodeSpec

    problem = make("delivery-office-v1")
    t1, t2 = problem.sample_tasks(2, seed=0)
    assert t1.walls[:4] == BOUNDARY and len(t1.walls) > 4 and t1.walls != t2.walls
    crowd = {"crowd_model": "jupedsim", "crowd_min": 3, "crowd_max": 3}
    spec = EpisodeSpec(family="delivery-office-v1", controller="route-pursuit", seed=4, crowd=crowd, video=False)
    ep = run(spec, write=False, progress=False)
    assert ep.metrics["pedestrians"] == 3 and ep.metrics["pedestrian_wall_steps"] == 0
    assert ep.metrics["termination"] in ("goal", "collision", "timeout")


def test_difficulty_measures_rank_a_cluttered_layout_harder():
    open_room = BOUNDARY
    clutter = BOUNDARY + tuple(Wall(x, x + 0.05, y, y + 0.05) for x in (0.25, 0.5, 0.75) for y in (0.25, 0.5, 0.75))
    start, target = (0.1, 0.1), (0.9, 0.9)
    d_open = difficulty(open_room, route(open_room, start, target))
    d_clut = difficulty(clutter, route(clutter, start, target))
    assert d_clut["closest_obstacle"] < d_open["closest_obstacle"]
    assert d_clut["dispersion"] > d_open["dispersion"]
    assert d_clut["characteristic_dimension"] < d_open["characteristic_dimension"]
    assert d_clut["route_turns"] > d_open["route_turns"] == pytest.approx(0.0)


def test_floorplan_fields_are_checked():
    with pytest.raises(ValueError, match="door_low: must leave the robot"):
        FloorPlanConfig(door_low=0.04, door_high=0.05)
    with pytest.raises(ValueError, match="rooms_x_max"):
        FloorPlanConfig(rooms_x_max=0)
    with pytest.raises(ValueError, match="layout: must be"):
        make("delivery-office-v1", layout="maze")


def test_a_row_of_a_generated_layout_records_its_difficulty():
    import dataclasses

    from nomj.eval.episode.spec import EpisodeSpec
    from nomj.eval.sweeps.runner import episode_row

    spec = EpisodeSpec(family="delivery-office-v1", controller="route-pursuit", seed=2, max_time=3.0, video=False)
    row = episode_row({"spec": dataclasses.asdict(spec), "labels": {"setting": "office"}, "key": "k"})
    assert set(row["layout"]) >= {"closest_obstacle", "dispersion", "characteristic_dimension", "route_length"}
    assert row["layout"]["route_length"] > 0.2
    fixed = episode_row(
        {"spec": dataclasses.asdict(EpisodeSpec(seed=2, max_time=2.0, video=False)), "labels": {}, "key": "k"}
    )
    assert fixed["layout"] is None


def test_success_against_difficulty_is_plotted_with_rank_correlations(tmp_path):
    from nomj.eval.board.report import DIFFICULTY, figure_difficulty, spearman

    assert spearman([1, 2, 3, 4], [10, 20, 30, 40]) == pytest.approx(1.0)
    assert spearman([1, 2, 3, 4], [1, 0, 0, 0]) == pytest.approx(-0.7745967, rel=1e-6)  # ties averaged
    assert spearman([1, 1, 1], [0, 1, 0]) is None
    rng = np.random.default_rng(0)
    rows = []
    for _ in range(40):
        layout = {m: float(rng.uniform()) for m in DIFFICULTY}
        rows.append({"controller": "a", "success": layout["closest_obstacle"] > 0.5, "layout": layout})
    out = figure_difficulty(rows, ["a"], tmp_path / "d.png")
    assert out.stat().st_size > 5000
    from nomj.eval.board.report import difficulty_table

    (row,) = difficulty_table(rows, ["a", "absent"])
    assert row[:2] == ["a", "40"] and float(row[2]) > 0.7  # success rises with the closest obstacle's distance


def test_the_office_planner_trains_on_the_train_split_layouts_in_the_episodes_view():
    """delivery-robot-office-v1 draws only layouts of office-v1's train seeds, its walls those of the
    episode's planning view (grown by the robot's margin), its pedestrians clear of them."""
    from nomj.eval.board.suites import SEEDS
    from nomj.eval.episode.spec import EpisodeSpec, planning_view, sample_task
    from nomj.problems.delivery import _pool_layout

    planner = make("delivery-robot-office-v1")
    c = planner.config
    assert c.layout_seeds == SEEDS["train"]
    assert c.layout_seeds[1] <= SEEDS["selection"][0] < SEEDS["test"][0]
    # the pool's layout k is episode seed k's, as its planner sees it
    for seed in (3, 17):
        _, task = sample_task(EpisodeSpec(family="delivery-office-v1", seed=seed))
        seen = planning_view(EpisodeSpec(family="delivery-office-v1", seed=seed))(task)
        pool = planner.walls + tuple(w.grown(c.layout_margin) for w in _pool_layout(seed).walls)
        np.testing.assert_allclose([w.as_tuple() for w in seen.walls], [w.as_tuple() for w in pool], atol=1e-12)
    rng = np.random.default_rng(0)
    tasks = [planner.sample(rng) for _ in range(40)]
    layouts = {tuple(w.as_tuple() for w in t.walls) for t in tasks}
    assert len(layouts) > 30  # a new layout (nearly) every task
    limit = c.wall_clearance * c.sigma
    for t in tasks:
        assert c.min_bumps <= len(t.bumps) <= c.max_bumps
        assert all(b.velocity is not None for b in t.bumps)
        assert all(min(w.distance(b.center) for w in t.walls) >= limit - 1e-12 for b in t.bumps)
    arrays = planner.arrays(tasks)
    assert arrays["wall"].shape[1] == max(len(t.walls) for t in tasks)  # walls are tokens, padded and masked
    # a pool of one layout: every start, on the floor or the layout's own, is outside its true walls
    one = make("delivery-robot-office-v1", layout_seeds=(17, 18))
    true_walls = _pool_layout(17).walls
    starts = [one.sample(rng).x0 for _ in range(40)]
    assert len({s[:2] for s in starts}) > 10
    assert all(min(w.distance(s[:2]) for w in true_walls) >= 0.018 - 1e-12 for s in starts)


def test_layout_seeds_are_checked():
    with pytest.raises(ValueError, match="layout_seeds"):
        make("delivery-robot-office-v1", layout_seeds=(10, 5))
    with pytest.raises(ValueError, match="layout_margin"):
        make("delivery-robot-office-v1", layout_margin=-0.1)


def test_the_route_guide_hands_the_planner_subgoals_in_sight_on_the_route():
    """An office episode's replanning controllers plan to a point of a walls-only route that the robot
    sees in a straight line (RouteGuide); T* and open loop keep the true target."""
    from nomj.eval.episode.spec import EpisodeSpec, RouteGuide, planning_view, sample_task, scenario_of
    from nomj.problems.paths import segments_hit_boxes

    spec = EpisodeSpec(family="delivery-office-v1", seed=4003, video=False)
    assert scenario_of(spec).guided and not scenario_of(EpisodeSpec(video=False)).guided
    _, task = sample_task(spec)
    guide = RouteGuide(planning_view(spec))
    seen = guide(task)
    sub = np.asarray(seen.target[:2])
    assert 0.05 < np.hypot(*(sub - np.asarray(task.x0[:2]))) <= RouteGuide.LOOKAHEAD + 1e-9
    assert seen.target[3] == 0.0 and len(seen.walls) == len(task.walls)
    on_route = min(
        np.hypot(*(sub - (a + np.clip(np.dot(sub - a, b - a) / max(np.dot(b - a, b - a), 1e-12), 0, 1) * (b - a))))
        for a, b in zip(guide.route[:-1], guide.route[1:])
    )
    assert on_route < 1e-6
    grown = np.array([w.as_tuple() for w in task.walls]) + 0.018 * np.array([-1, 1, -1, 1])
    if np.hypot(*(sub - np.asarray(task.x0[:2]))) > RouteGuide.LOOKAHEAD_MIN:
        assert not segments_hit_boxes(np.asarray(task.x0[:2])[None], sub[None], grown).any()
    # near the end of the route the target itself
    near = dataclasses.replace(task, x0=(task.target[0] - 0.05, task.target[1], 0.0, 0.0))
    assert guide(near).target == planning_view(spec)(near).target
