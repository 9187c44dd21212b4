"""The crowd-navigation field's classical rows (nomj.controllers.reactive): ORCA through RVO2 and the
social force model, on the encounters their papers test (head-on, crossing, a wall's corner), driven as
unicycles by their own wheel commands, each seeing the other only as sensed positions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from nomj.api.types import Observation, TaskInfo, robot_limits
from nomj.problems.tasks import Bump, DeliveryTask, Wall
from nomj.units import DEFAULT_UNITS

L = DEFAULT_UNITS.length
SIGMA = 0.18 / L / 1.5  # a walker's disc as large as the robot's


def _agent(controller, start, goal, walls=()):
    task = DeliveryTask((*start, math.atan2(goal[1] - start[1], goal[0] - start[0]), 0.0), (*goal, 0.0, 0.0), walls)
    controller.reset(TaskInfo("delivery-onpath-v2", task, "radius", 0.3, robot_limits()))
    return {"ctl": controller, "state": np.array(task.x0, float), "goal": np.array(goal), "path": []}


def _drive(agents, walls=(), seconds=14.0, dt=0.05):
    """Each agent's controller, every ``dt``, sees the others as sensed discs (positions only, no
    velocity); its wheel commands are integrated as the unicycle they command."""
    r = robot_limits()
    for k in range(int(seconds / dt)):
        t = k * dt
        actions = []
        for a in agents:
            others = tuple(Bump(tuple(b["state"][:2]), SIGMA, 1.0) for b in agents if b is not a)
            s = a["state"]
            obs = Observation(t, s.copy(), DEFAULT_UNITS.state_to_si(s), np.array([*a["goal"], 0, 0]), walls, others)
            actions.append(a["ctl"].act(obs).wheel_speeds)
        for a, w in zip(agents, actions):
            w = np.clip(w, -r.wheel_speed_max, r.wheel_speed_max)
            v = r.wheel_radius_m * (w[0] + w[1]) / 2
            omega = r.wheel_radius_m * (w[1] - w[0]) / (2 * r.half_track_m)
            x, y, phi, _ = a["state"]
            speed = v / (L / DEFAULT_UNITS.time)  # the state is in paper units
            a["state"] = np.array(
                [x + dt * v * math.cos(phi) / L, y + dt * v * math.sin(phi) / L, phi + dt * omega, speed]
            )
            a["path"].append(a["state"][:2] * L)
    return [np.array(a["path"]) for a in agents]


def _gap(p, q):
    return float(np.min(np.hypot(*(p - q).T))) - 2 * 0.18


def _orca():
    from nomj.controllers.reactive import ORCA

    return ORCA()


def test_orca_head_on_both_deflect_without_contact():
    a = _agent(_orca(), (0.2, 0.5), (0.8, 0.5))
    b = _agent(_orca(), (0.8, 0.5), (0.2, 0.5))
    pa, pb = _drive([a, b])
    assert _gap(pa, pb) > 0.0
    assert np.abs(pa[:, 1] - 5.0).max() > 0.1 and np.abs(pb[:, 1] - 5.0).max() > 0.1  # both step aside
    assert np.hypot(*(pa[-1] - (8.0, 5.0))) < 0.3 and np.hypot(*(pb[-1] - (2.0, 5.0))) < 0.3


def test_orca_crossing_both_deflect_without_contact():
    a = _agent(_orca(), (0.2, 0.5), (0.8, 0.5))
    b = _agent(_orca(), (0.5, 0.2), (0.5, 0.8))
    pa, pb = _drive([a, b])
    assert _gap(pa, pb) > 0.0
    # without each other both would drive straight through (5, 5) at the same time
    assert np.abs(pa[:, 1] - 5.0).max() > 0.05 and np.abs(pb[:, 0] - 5.0).max() > 0.05
    assert np.hypot(*(pa[-1] - (8.0, 5.0))) < 0.3 and np.hypot(*(pb[-1] - (5.0, 8.0))) < 0.3


def test_orca_rounds_a_wall_corner_without_touching_it():
    wall = Wall(0.4, 0.6, 0.0, 0.55)  # the straight line from start to goal cuts its top corner
    a = _agent(_orca(), (0.25, 0.3), (0.75, 0.75), (wall,))
    (p,) = _drive([a], walls=(wall,), seconds=16.0)
    xl, xr, yb, yt = (v * L for v in wall.as_tuple())
    d = np.hypot(
        np.maximum(np.maximum(xl - p[:, 0], p[:, 0] - xr), 0), np.maximum(np.maximum(yb - p[:, 1], p[:, 1] - yt), 0)
    )
    assert d.min() > 0.18  # the robot's disc never reaches the wall
    assert np.hypot(*(p[-1] - (7.5, 7.5))) < 0.3


def test_orca_steps_agree_with_a_fresh_rvo2_simulator():
    """Walkers come and go between steps; RVO2 cannot remove an agent, so ORCA keeps a pool and parks
    the unused ones: each step must equal one step of a simulator built afresh."""
    import pyrvo

    from nomj.controllers.reactive import wall_polygons

    wall = Wall(0.45, 0.55, 0.6, 0.9)
    ctl = _orca()
    ctl.PERTURB = 0.0  # RVO2's symmetry-breaking jitter of the preferred velocity, off for the comparison
    _agent(ctl, (0.2, 0.5), (0.8, 0.5), (wall,))
    rng = np.random.default_rng(0)
    for n in (3, 0, 5, 1, 4):
        peds = [(rng.uniform(3, 7, 2), 0.2, rng.normal(0, 0.5, 2)) for _ in range(n)]
        pos, vel, pref = rng.uniform(3, 5, 2), rng.normal(0, 0.3, 2), np.array([1.0, 0.0])
        got = ctl.velocity(pos, vel, pref, peds)
        sim = pyrvo.RVOSimulator(
            0.05, ctl.neighbor_dist, ctl.max_neighbors, ctl.time_horizon, ctl.time_horizon_obst, 0.23, 1.0
        )
        for poly in wall_polygons([wall.as_tuple()], L):
            sim.add_obstacle(poly)
        sim.process_obstacles()
        args = (ctl.neighbor_dist, ctl.max_neighbors, ctl.time_horizon, ctl.time_horizon_obst)
        me = sim.add_agent(tuple(pos), *args, ctl.radius + ctl.safety, ctl.speed, tuple(vel))
        sim.set_agent_pref_velocity(me, tuple(pref))
        for c, r, v in peds:
            k = sim.add_agent(tuple(c), *args, r + ctl.safety, max(float(np.hypot(*v)), 0.1), tuple(v))
            sim.set_agent_pref_velocity(k, tuple(v))
        sim.do_step()
        np.testing.assert_allclose(got, sim.get_agent_velocity(me).to_tuple(), atol=1e-5)


def test_heading_control_turns_before_it_drives():
    from nomj.controllers.reactive import heading_control

    assert heading_control((1.0, 0.0), 0.0, 2.5, 3.0) == pytest.approx((1.0, 0.0))
    v, w = heading_control((0.0, 1.0), 0.0, 2.5, 3.0)  # 90 degrees off: turn on the spot
    assert v == pytest.approx(0.0, abs=1e-12) and w == pytest.approx(3.0)
    v, w = heading_control((1.0, 1.0), 0.0, 2.5, 3.0)
    assert v == pytest.approx(1.0) and w == pytest.approx(2.5 * math.pi / 4)
    assert heading_control((0.0, 0.0), 1.0, 2.5, 3.0) == (0.0, 0.0)


def test_orca_refuses_bad_parameters():
    from nomj.controllers.reactive import ORCA

    for bad in ({"speed": 0.0}, {"time_horizon": math.nan}, {"max_neighbors": 0}, {"safety": -0.1}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            ORCA(**bad)


def _social():
    from nomj.controllers.reactive import SocialForce

    ctl = SocialForce()
    _agent(ctl, (0.2, 0.5), (0.8, 0.5))
    return ctl


def test_social_force_is_helbing_molnar_on_the_gap_between_bodies():
    ctl = _social()
    v0, sigma = ctl.v0, ctl.sigma
    # a standing walker 1 m ahead of a robot that wants to go on: b is the gap, f = V0/sigma e^(-b/sigma) away
    f = ctl.pedestrian_force((0.0, 0.0), (1.0, 0.0), (1.0, 0.0), (0.0, 0.0), radii=0.48)
    assert f == pytest.approx((-v0 / sigma * math.exp(-0.52 / sigma), 0.0), rel=1e-4, abs=1e-9)
    behind = ctl.pedestrian_force((0.0, 0.0), (-1.0, 0.0), (1.0, 0.0), (0.0, 0.0), radii=0.48)
    assert behind == pytest.approx(0.5 * f, rel=1e-6)  # out of view: c = 0.5
    # 0.3 m beside its path: walking at the robot (its step toward it) pushes harder than standing, and
    # aside; walking away, less
    still, at, away = (
        ctl.pedestrian_force((0.0, 0.3), (1.0, 0.0), (1.0, 0.0), v, radii=0.48) for v in ((0, 0), (-1, 0), (1, 0))
    )
    assert np.hypot(*at) > np.hypot(*still) > np.hypot(*away) > 0 and at[1] > abs(at[0])
    # the ellipse's semi-minor axis: 2b = sqrt((|r| + |r - v dt e|)^2 - (v dt)^2) (a step of 2 m)
    b = 0.5 * math.sqrt((math.hypot(-0.52, 0.3) + math.hypot(-0.52 + 2.0, 0.3)) ** 2 - 2.0**2)
    assert ctl._potential(np.array([-0.52, 0.3]), np.array([-2.0, 0.0])) == pytest.approx(v0 * math.exp(-b / sigma))
    # a wall's nearest point 0.3 m to the robot's left: (U0/R) e^(-d/R) to its right
    ctl.boxes = np.array([[-1.0, 1.0, 0.3, 0.5]])
    assert ctl.wall_force((0.0, 0.0)) == pytest.approx((0.0, -ctl.u0 / ctl.r_wall * math.exp(-0.3 / ctl.r_wall)))


def test_social_force_rounds_a_standing_walker_and_a_wall_corner():
    from nomj.controllers.reactive import SocialForce

    walker = _agent(SocialForce(), (0.5, 0.5), (0.5, 0.5))  # standing: its target is where it is
    walker["ctl"].act = lambda obs: type("A", (), {"wheel_speeds": np.zeros(2)})()
    robot = _agent(SocialForce(), (0.2, 0.47), (0.8, 0.47))  # the walker 0.3 m beside the robot's line
    p, q = _drive([robot, walker], seconds=20.0)
    assert _gap(p, q) > 0.0 and np.hypot(*(p[-1] - (8.0, 4.7))) < 0.3
    wall = Wall(0.4, 0.6, 0.0, 0.55)
    a = _agent(SocialForce(), (0.25, 0.3), (0.75, 0.75), (wall,))
    (p,) = _drive([a], walls=(wall,), seconds=25.0)
    xl, xr, yb, yt = (v * L for v in wall.as_tuple())
    d = np.hypot(
        np.maximum(np.maximum(xl - p[:, 0], p[:, 0] - xr), 0), np.maximum(np.maximum(yb - p[:, 1], p[:, 1] - yt), 0)
    )
    assert d.min() > 0.18 and np.hypot(*(p[-1] - (7.5, 7.5))) < 0.3
