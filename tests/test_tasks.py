"""Tasks are data: JSON round trip, validation that names the field, the wall-tuple reading."""

import math

import numpy as np
import pytest

from nomj.problems import (
    DELIVERY_WALLS,
    FAMILIES,
    Bump,
    BumpsTask,
    DeliveryTask,
    LQRTask,
    MazeTask,
    UnicycleTask,
    Wall,
    make,
    task_from_dict,
    task_from_json,
)


@pytest.mark.parametrize("family", sorted(FAMILIES))
def test_json_round_trip(family):
    problem = make(family)
    for task in problem.sample_tasks(3, seed=5):
        again = task_from_json(task.to_json())
        assert again == task
        assert type(again) is type(task)
        np.testing.assert_array_equal(problem.arrays([again])["x0"], problem.arrays([task])["x0"])


def test_appendix_d_walls_are_rectangles_only_in_the_x_left_x_right_reading():
    # [x_left, x_right, y_bottom, y_top]: three thin walls
    sizes = [(w[1] - w[0], w[3] - w[2]) for w in DELIVERY_WALLS]
    assert all(a > 0 and b > 0 for a, b in sizes)
    assert [tuple(round(v, 3) for v in s) for s in sizes] == [(0.15, 0.03), (0.2, 0.03), (0.03, 0.1)]
    # the corner reading (a, b) lower-left, (c, d) upper-right makes two of them degenerate
    corner = [(w[2] - w[0], w[3] - w[1]) for w in DELIVERY_WALLS]
    assert corner[1][1] == pytest.approx(0.0) and corner[2][0] < 0
    # and the delivery family's walls are exactly these, and valid
    task = make("delivery-v1").sample(np.random.default_rng(0))
    assert [w.as_tuple() for w in task.walls] == [tuple(map(float, w)) for w in DELIVERY_WALLS]


@pytest.mark.parametrize(
    "build, field",
    [
        (lambda: BumpsTask((0.5, math.nan), ()), "x0"),
        (lambda: BumpsTask((0.5, 0.5), (Bump((0.3, 0.3), 0.0),)), r"bumps\[0\].sigma"),
        (lambda: BumpsTask((0.5, 0.5), (Bump((0.3, 0.3), 0.1), Bump((0.3, 0.3), -1.0))), r"bumps\[1\].sigma"),
        (lambda: BumpsTask((0.5, 0.5), (Bump((0.3, 0.3, 0.3), 0.1),)), r"bumps\[0\].center"),
        (lambda: BumpsTask((0.5, 0.5, 0.5, 0.5), ()), "x0"),
        (lambda: UnicycleTask((0, 0, 0), (1, 1, 0, 0)), "x0"),
        (lambda: UnicycleTask((0, 0, 0, 0), (1, 1, float("inf"), 0)), "target"),
        (lambda: DeliveryTask((0, 0, 0, 0), (1, 1, 0, 0), (Wall(0.1, 0.2, 0.3, 1.6),)), r"walls\[0\]"),
        (lambda: DeliveryTask((0, 0, 0, 0), (1, 1, 0, 0), (Wall(1.1, 1.2, 0.3, 0.4),)), r"walls\[0\].*overlap"),
        (lambda: DeliveryTask((0, 0, 0, 0), (1, 1, 0, 0), (Wall(0.3, 0.2, 0.3, 0.4),)), r"walls\[0\]"),
        (lambda: MazeTask((1, 1), (0, 0), (Wall(-0.6, 0.2, 0.3, 0.4),)), r"walls\[0\]"),
        (lambda: LQRTask(x0=1.0, xi=0.0, r=0.0), "r"),
        (lambda: LQRTask(x0=math.nan, xi=0.0), "x0"),
        (lambda: task_from_dict({"kind": "teleport"}), "kind"),
        (lambda: task_from_dict({"kind": "lqr", "x0": 1, "xi": 0, "speed": 3}), "speed"),
        (lambda: make("unicycle-v9"), "family"),
        (lambda: make("unicycle", w_B=-1.0), "w_B"),
        (lambda: make("unicycle", wheel_radius=1.0), "wheel_radius"),
        (lambda: make("delivery", bump_normalization="gauss"), "bump_normalization"),
        (lambda: make("bumps2d", sigma_low=0.0), "sigma_low"),
    ],
)
def test_bad_input_raises_value_error_naming_the_field(build, field):
    with pytest.raises(ValueError, match=field):
        build()


def test_unknown_family_error_lists_valid_ids():
    with pytest.raises(ValueError) as info:
        make("segway")
    for fid in FAMILIES:
        assert fid in str(info.value)


def test_problem_rejects_a_task_of_another_family():
    with pytest.raises(ValueError, match="UnicycleTask"):
        make("unicycle").arrays([LQRTask(x0=1.0, xi=0.0)])
