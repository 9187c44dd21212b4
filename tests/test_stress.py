"""The stress suite: each mismatch axis changes what it names, delays shift by exactly k steps,
the plan-vs-physics gap, sweeps that resume to the same rows, faults recorded, Ray = pool,
reports, and mujoco.rollout = stepping in Python."""

import dataclasses
import json

import numpy as np
import pytest

from nomj.api.types import Action
from nomj.problems import Bump, DeliveryTask, UnicycleTask
from nomj.sim.driver import run_episode
from nomj.sim.measures import plan_gaps
from nomj.sim.physics import Disturbances, PhysicsParams
from nomj.sim.scene import build_scene
from nomj.sim.sensing import RadiusSensor
from nomj.sim.simulation import EpisodeConfig, Simulation
from nomj.units import DEFAULT_UNITS


class Recorder:
    """Wheel speeds from a schedule; keeps every observation it was given."""

    def __init__(self, schedule):
        self.schedule, self.seen = schedule, []

    def reset(self, task):
        self.seen = []

    def act(self, obs):
        self.seen.append(obs)
        return Action(np.asarray(self.schedule(len(self.seen) - 1), dtype=float))


def _open_floor():
    return UnicycleTask((0.5, 0.5, 0.0, 0.0), (0.95, 0.95, 0.0, 0.0))


def _run(
    physics=PhysicsParams(), disturbances=Disturbances(), schedule=lambda k: (8.0, 8.0), t=2.0, task=None, sensor=None
):
    ctrl = Recorder(schedule)
    res = run_episode(
        build_scene(task or _open_floor()),
        ctrl,
        physics,
        EpisodeConfig(max_time=t, goal_tolerance=1e-9, seed=1),
        sensor=sensor,
        disturbances=disturbances,
    )
    return res, ctrl


# ---- axes -----------------------------------------------------------------------------------
def _rolling(res):
    """Distance per wheel radian after the spin-up (the effective rolling radius, m)."""
    q = np.array([s["qpos"] for s in res.records])
    return np.hypot(*(q[-1, :2] - q[40, :2])) / (q[-1, 7] - q[40, 7])


def test_wheel_radius_error_changes_the_rolling_radius_only():
    """+8 % and -5 % wheels: the robot rests on the resized wheels (casters keep their clearance)
    and rolls farther per wheel turn the larger they are (issue 10's probe: the grown geom kept the
    compile-time bounding sphere, lost floor contact and the robot barely moved)."""
    nominal, _ = _run(t=6.0)
    grown, _ = _run(PhysicsParams(wheel_radius_error=0.08), t=6.0)
    shrunk, _ = _run(PhysicsParams(wheel_radius_error=-0.05), t=6.0)
    assert _rolling(shrunk) < _rolling(nominal) < _rolling(grown)
    assert 1.015 < _rolling(grown) / _rolling(nominal) < 1.09
    assert 0.91 < _rolling(shrunk) / _rolling(nominal) < 0.985
    for res, r in ((grown, 0.0864), (shrunk, 0.076)):
        z = np.array([s["qpos"][2] for s in res.records[10:]])
        assert np.all(np.abs(z - r) < 2e-3)  # the axle rides on the resized wheels
    scene = build_scene(_open_floor())
    PhysicsParams(wheel_radius_error=0.08).apply(scene)
    g = scene.wheel_geoms[0]
    assert scene.model.geom_rbound[g] == pytest.approx(np.hypot(0.0864, 0.02))
    PhysicsParams().apply(scene)  # nominal restores size, bounds and ride height
    for name in ("geom_size", "geom_rbound", "geom_aabb", "qpos0", "geom_pos"):
        np.testing.assert_array_equal(getattr(scene.model, name), scene.nominal[name])


def test_action_delay_shifts_the_applied_commands_by_exactly_k_steps():
    sched = lambda k: (float(k % 7), float(k % 5))  # noqa: E731
    res, _ = _run(disturbances=Disturbances(action_delay=3), schedule=sched, t=1.0)
    cmd = np.array([r["cmd"] for r in res.records[:-1]])
    applied = np.array([r["applied"] for r in res.records[:-1]])
    np.testing.assert_array_equal(applied[3:], cmd[:-3])
    np.testing.assert_array_equal(applied[:3], 0.0)


def test_observation_delay_shows_the_state_of_k_steps_ago():
    res, ctrl = _run(disturbances=Disturbances(observation_delay=2), t=1.0)
    true = np.array([r["state"] for r in res.records[:-1]])
    seen = np.array([o.state for o in ctrl.seen])
    np.testing.assert_allclose(seen[2:], true[:-2], atol=1e-12)
    np.testing.assert_allclose(seen[:2], true[[0, 0]], atol=1e-12)
    np.testing.assert_allclose([o.t for o in ctrl.seen], [r["t"] for r in res.records[:-1]], atol=1e-9)  # clock: now


def test_state_and_command_noise_have_their_std_and_separate_streams():
    res, ctrl = _run(disturbances=Disturbances(state_noise=0.02, command_noise=1.0), t=5.0)
    true = np.array([r["state"] for r in res.records[:-1]])
    seen = np.array([o.state for o in ctrl.seen])
    err_m = (seen[:, :2] - true[:, :2]) * DEFAULT_UNITS.length
    assert np.std(err_m) == pytest.approx(0.02, rel=0.15)
    d = np.array([np.subtract(r["cmd"], 8.0) for r in res.records[:-1]])
    assert np.std(d) == pytest.approx(1.0, rel=0.15)
    only_state, ctrl2 = _run(disturbances=Disturbances(state_noise=0.02), t=0.5)
    # switching command noise on does not change the state-noise draws
    first = np.array([o.state for o in ctrl2.seen])[0] - np.array(only_state.records[0]["state"])
    np.testing.assert_allclose(first, seen[0] - true[0], atol=1e-12)


def _pedestrian_task(velocity=None):
    return DeliveryTask(
        (0.4, 0.4, 0.0, 0.0), (0.95, 0.95, 0.0, 0.0), (), (Bump((0.45, 0.42), 0.02, velocity=velocity),)
    )


def test_detection_dropout_and_stuck_tracks():
    still = lambda k: (0.0, 0.0)  # noqa: E731
    res, ctrl = _run(
        disturbances=Disturbances(detection_dropout=0.4),
        schedule=still,
        t=10.0,
        task=_pedestrian_task(),
        sensor=RadiusSensor(0.15),
    )
    missing = np.mean([len(o.bumps) == 0 for o in ctrl.seen])
    assert missing == pytest.approx(0.4, abs=0.07)
    assert res.metrics["interaction"] is True  # the sensor saw it; the controller missed some steps

    # a walking pedestrian: a stuck track repeats the previous report instead of the new position
    from nomj.eval.episode.runner import pedestrian_motion

    task = _pedestrian_task(velocity=(0.05, 0.0))
    ctrl = Recorder(still)
    run_episode(
        build_scene(task),
        ctrl,
        config=EpisodeConfig(max_time=10.0, goal_tolerance=1e-9, seed=2),
        sensor=RadiusSensor(0.15),
        pedestrian_motion=pedestrian_motion(task, DEFAULT_UNITS),
        disturbances=Disturbances(detection_stuck=0.3),
    )
    xs = np.array([o.bumps[0].center[0] for o in ctrl.seen if o.bumps])
    assert np.mean(np.diff(xs) == 0) == pytest.approx(0.3, abs=0.07)
    assert xs[-1] > xs[0] + 0.02  # it still moves on between stuck steps


def test_pushes_apply_a_force_on_the_chassis():
    calm, _ = _run(t=6.0)  # driving straight; braked wheels (zero command) would hold the robot
    pushed, _ = _run(disturbances=Disturbances(push_force=40.0, push_rate=1.0, push_duration=0.2), t=6.0)
    pushes = [r["push"] for r in pushed.records if "push" in r]
    assert pushed.metrics["pushes"] >= 2 and len(pushes) >= 2 * 4  # 0.2 s = 4 control steps each
    assert all(np.hypot(*p) == pytest.approx(40.0) for p in pushes)
    end = lambda r: np.array(r.records[-1]["qpos"][:2])  # noqa: E731
    assert abs(end(calm)[1] - 5.0) < 0.005  # straight without pushes
    assert np.hypot(*(end(pushed) - end(calm))) > 0.05


def test_slippery_patches_change_the_floor_friction_under_the_robot_only():
    task = UnicycleTask((0.2, 0.5, 0.0, 0.0), (0.8, 0.5, 0.0, 0.0))
    scene = build_scene(task)
    dist = Disturbances(slip_friction=0.2, slip_patches=1, slip_patch_size=0.2)
    sim = Simulation(scene, PhysicsParams(floor_friction=0.9), dist, EpisodeConfig(max_time=30.0, seed=0))
    sim.reset()
    np.testing.assert_allclose(sim.patches, [[4.0, 6.0, 4.0, 6.0]])  # centred mid-route, 2 m wide
    floor = scene._floor
    frictions, inside = [], []
    obs = sim.reset()
    while obs is not None and sim.data.time < 25.0:
        obs = sim.step((6.0, 6.0))
        frictions.append(scene.model.geom_friction[floor, 0])
        inside.append(4.0 <= sim.records[-2]["state"][0] * 10 <= 6.0)
    frictions, inside = np.array(frictions), np.array(inside)
    assert inside.any() and (~inside).any()
    np.testing.assert_allclose(frictions[inside], 0.2)
    np.testing.assert_allclose(frictions[~inside], 0.9)


def test_every_axis_names_a_spec_field_and_presets_set_all_of_them():
    from nomj.eval.episode.spec import EpisodeSpec
    from nomj.eval.sweeps.stress import AXES, PRESETS, axis_values, preset_spec

    base = EpisodeSpec()
    assert axis_values(base) == {n: a.nominal for n, a in AXES.items()}
    for i, p in enumerate(PRESETS, start=1):
        vals = axis_values(preset_spec(base, p))  # the compute axis stresses the machine: in no preset
        assert vals == {n: (a.levels[i] if a.in_presets else a.nominal) for n, a in AXES.items()}
    assert not AXES["compute"].in_presets and AXES["compute"].apply(base, 10.0).compute == "modelled"
    measured = dataclasses.replace(base, compute="measured")
    assert (
        AXES["compute"].apply(measured, 3.0).compute == "measured"
        and AXES["compute"].apply(measured, 0).compute == "free"
    )
    assert AXES["compute"].value(AXES["compute"].apply(base, 10.0)) == 10.0
    with pytest.raises(ValueError, match="preset"):
        preset_spec(base, "brutal")


def test_plan_gap_measures_the_followed_part_of_each_plan():
    U = DEFAULT_UNITS
    states = np.zeros((11, 4))
    states[:, 0] = np.linspace(0.1, 0.6, 11)  # 0.5 paper units over T = 1 (20 s)
    plan = {"t": 0.0, "horizon": 1.0, "states": states.tolist()}
    ts = np.arange(0, 10.01, 0.5)  # 10 s of it followed, then a new plan
    records = [{"t": t, "state": [0.1 + 0.5 * t / 20, 0.03, 0.0, 0.0]} for t in ts]
    later = states.copy()
    later[:, 0] += 0.25  # replanned at 10 s from where the plan then was
    g = plan_gaps(records, [plan, {**plan, "t": 10.0, "states": later.tolist()}], U)
    assert g["gap_max_m"] == pytest.approx(0.3) and g["gap_mean_m"] == pytest.approx(0.3)
    assert g["gap_final_m"] is None
    single = plan_gaps(records, [plan], U)
    assert single["gap_final_m"] == pytest.approx(np.hypot(0.25, 0.03) * 10)  # ended at 10 s, plan end at 0.6


# ---- sweeps ---------------------------------------------------------------------------------
def _jobs(n=4, **kw):
    from nomj.eval.episode.spec import EpisodeSpec
    from nomj.eval.sweeps.runner import Job

    base = EpisodeSpec(video=False, max_time=6.0, **kw)
    return [
        Job(dataclasses.replace(base, seed=5000 + i, physics=PhysicsParams(floor_friction=f)), {"setting": f"f{f}"})
        for i in range(n)
        for f in (1.0, 0.5)
    ]


@pytest.mark.slow
def test_resumed_sweep_gives_the_rows_of_an_uninterrupted_one(tmp_path, monkeypatch):
    from nomj.eval.sweeps.runner import comparable, run_sweep

    monkeypatch.chdir(tmp_path)
    jobs = _jobs(3)
    whole = run_sweep(jobs, tmp_path / "whole", workers=2, progress=False)
    run_sweep(jobs[:2], tmp_path / "parts", workers=0, progress=False)
    with open(tmp_path / "parts" / "rows.jsonl", "a") as fh:
        fh.write('{"key": "torn')  # a process killed mid-write
    parts = run_sweep(jobs, tmp_path / "parts", workers=2, progress=False)
    assert [comparable(r) for r in parts] == [comparable(r) for r in whole]
    lines = (tmp_path / "parts" / "rows.jsonl").read_text().splitlines()
    assert len(lines) == len(jobs) == len({json.loads(x)["key"] for x in lines})
    assert {r["setting"] for r in whole} == {"f1.0", "f0.5"} and all(r["termination"] for r in whole)
    with pytest.raises(ValueError, match="out"):
        run_sweep(jobs, tmp_path / "parts", resume=False, progress=False)


def test_faults_are_recorded_and_the_sweep_finishes(tmp_path, monkeypatch):
    from nomj.eval.sweeps.runner import run_sweep

    monkeypatch.chdir(tmp_path)
    jobs = _jobs(1)[:1]
    for fault in ("nan-plan", "solver-failure", "kill-worker"):
        jobs += [
            dataclasses.replace(j, spec=dataclasses.replace(j.spec, fault_injection=fault), labels={"setting": fault})
            for j in _jobs(1)[:1]
        ]
    rows = {r["setting"]: r for r in run_sweep(jobs, tmp_path / "sweep", workers=2, progress=False)}
    assert rows["f1.0"]["termination"] != "fault"
    assert rows["nan-plan"]["termination"] == "fault" and "non-finite" in rows["nan-plan"]["fault"]
    assert (
        rows["solver-failure"]["termination"] == "fault"
        and "injected solver failure" in rows["solver-failure"]["fault"]
    )
    assert rows["kill-worker"]["termination"] == "fault" and "worker died (exit code 7)" in rows["kill-worker"]["fault"]


def test_bad_names_are_refused_before_any_work(tmp_path):
    from nomj.cli import main

    out = tmp_path / "s"
    assert main(["stress", "--controllers", "no-mpc,mpc9", "--episodes", "2", "--out", str(out), "--quiet"]) == 2
    assert main(["stress", "--axes", "friction,gravity", "--episodes", "2", "--out", str(out), "--quiet"]) == 2
    assert main(["stress", "--preset", "brutal", "--out", str(out), "--quiet"]) == 2
    assert main(["stress", "--floor-friction", "-1", "--out", str(out), "--quiet"]) == 2
    assert not out.exists()


@pytest.mark.slow
def test_ray_backend_gives_the_rows_of_the_process_pool(tmp_path, monkeypatch):
    pytest.importorskip("ray", reason="ray is not installed (pip install 'nomj[ray]')")
    from nomj.eval.sweeps.runner import comparable, run_sweep

    monkeypatch.chdir(tmp_path)
    jobs = _jobs(2)
    jobs.append(
        dataclasses.replace(
            jobs[0], spec=dataclasses.replace(jobs[0].spec, fault_injection="kill-worker"), labels={"setting": "kill"}
        )
    )
    pool = run_sweep(jobs, tmp_path / "pool", workers=2, progress=False)
    ray_rows = run_sweep(jobs, tmp_path / "ray", workers=2, backend="ray", progress=False)
    strip = lambda r: {k: v for k, v in comparable(r).items() if k != "fault"}  # noqa: E731
    assert [strip(r) for r in ray_rows] == [strip(r) for r in pool]
    assert ray_rows[-1]["termination"] == "fault" and ray_rows[-1]["fault"]


@pytest.mark.slow
def test_report_has_every_axis_of_the_sweep(tmp_path, monkeypatch):
    import matplotlib.image

    from nomj.eval.board.report import axis_levels, build
    from nomj.eval.episode.spec import EpisodeSpec
    from nomj.eval.sweeps.runner import run_sweep
    from nomj.eval.sweeps.stress import stress_jobs

    monkeypatch.chdir(tmp_path)
    base = EpisodeSpec(video=False, max_time=5.0)
    axes = ["friction", "action_delay", "slip"]
    jobs = stress_jobs(base, ["no-mpc"], [5000, 5001], axes=axes, preset="easy", grid=("friction", "mass"))
    rows = run_sweep(jobs, tmp_path / "s", workers=2, progress=False)
    assert set(axis_levels(rows)) == set(axes) | {"mass"}
    info = build(tmp_path / "s")
    html = info["html"].read_text()
    assert html.count("data:image/png;base64,") == len(info["figures"]) >= 6
    for f in info["figures"]:
        assert matplotlib.image.imread(f).shape[0] > 100
    md = info["markdown"].read_text()
    assert "preset:easy" in md and "friction=0.7" in md


def test_rollout_equals_stepping_in_python():
    from nomj.eval.sweeps.rollout import feedforward_wheels, physics_models, python_rollout, rollout_open_loop
    from nomj.plan import Plan

    scene = build_scene(_open_floor())
    states = np.zeros((11, 4))
    states[:, 0] = np.linspace(0.5, 0.7, 11)
    states[:, 3] = 0.4
    plan = Plan(np.zeros((10, 2)), states, horizon=0.5)
    models = physics_models(scene, [PhysicsParams(), PhysicsParams(floor_friction=0.4, mass_scale=1.5)])
    wheels = feedforward_wheels(plan, DEFAULT_UNITS, 0.005)[:400]
    a, b = rollout_open_loop(models, wheels), python_rollout(models, wheels)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a[0, -1, 1:3], a[1, -1, 1:3])  # the second model really differs
    assert scene.model.geom_friction[scene._floor, 0] == 1.0  # and the scene is left nominal


def test_episode_flags_reach_the_run_config(tmp_path):
    from nomj.cli import main

    assert (
        main(
            [
                "episode",
                "--no-video",
                "--floor-friction",
                "0.6",
                "--action-delay",
                "2",
                "--max-time",
                "3",
                "--runs",
                str(tmp_path),
                "--quiet",
            ]
        )
        == 0
    )
    cfg = json.loads(next(tmp_path.glob("*/config.json")).read_text())
    assert cfg["episode"]["physics"]["floor_friction"] == 0.6
    assert cfg["episode"]["disturbances"]["action_delay"] == 2


def test_sweep_workers_start_with_one_blas_thread(monkeypatch):
    """Two workers on two cores with default OpenBLAS pools took ~32 ms for one replan an episode
    (the batched side candidates); spawned workers must see one thread, and the parent its own."""
    import multiprocessing as mp

    from nomj.eval.sweeps.runner import THREAD_ENV, child_threads

    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "7")
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    with child_threads(1):
        ctx = mp.get_context("spawn")
        q = ctx.Queue()
        p = ctx.Process(target=_report_env, args=(q, THREAD_ENV))
        p.start()
        seen = q.get(timeout=60)
        p.join(60)
    assert seen == {k: "1" for k in THREAD_ENV}
    import os

    assert os.environ["OPENBLAS_NUM_THREADS"] == "7" and "OMP_NUM_THREADS" not in os.environ


def _report_env(q, keys):
    import os

    q.put({k: os.environ.get(k) for k in keys})


def _child_that_watches(q):
    from nomj.eval.sweeps.runner import _exit_with_parent

    _exit_with_parent(poll_s=0.05)
    q.put(__import__("os").getpid())
    __import__("time").sleep(60)


def _parent_of_a_watcher(q):
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    child = ctx.Process(target=_child_that_watches, args=(q,))
    child.start()
    child.join()


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/status") as f:
            return "\nState:\tZ" not in f.read()  # a zombie has exited
    except FileNotFoundError:
        return False


@pytest.mark.skipif(not __import__("os").path.isdir("/proc"), reason="needs /proc")
def test_a_worker_exits_when_its_main_process_is_killed():
    """A killed ``nomj eval`` left its workers computing their episodes as orphans (minutes of NLP-MPC)."""
    import multiprocessing as mp
    import os
    import signal
    import time

    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    parent = ctx.Process(target=_parent_of_a_watcher, args=(q,))
    parent.start()
    child = q.get(timeout=60)
    assert _alive(child)
    os.kill(parent.pid, signal.SIGKILL)
    parent.join(10)
    deadline = time.time() + 5
    while _alive(child) and time.time() < deadline:
        time.sleep(0.05)
    assert not _alive(child)


def test_the_score_is_bounded_and_needs_no_solver():
    import dataclasses

    from nomj.eval.episode.limits import SCORE_CLIP, V_REF, route_time, score
    from nomj.eval.episode.spec import EpisodeSpec, sample_task
    from nomj.eval.sweeps.runner import episode_row

    spec = EpisodeSpec(video=False, seed=5, max_time=1.0)  # fixed limit: T* never solved
    row = episode_row({"spec": dataclasses.asdict(spec), "labels": {}, "key": "a"})
    assert row["termination"] == "timeout" and row["score"] == 0.0 and row["t_star_ratio"] is None
    known = episode_row({"spec": dataclasses.asdict(spec), "labels": {}, "key": "b", "t_ref": 30.0})
    assert known["t_star_ratio"] == 0.0
    _, task = sample_task(spec)
    t_ref = route_time(task)
    straight = float(np.hypot(*(np.asarray(task.target[:2]) - task.x0[:2]))) * 10.0 / V_REF
    assert t_ref > straight  # the route goes around the walls
    assert score(True, 0.5 * t_ref, t_ref) == 1.0  # faster than the reference: 1, never more
    assert score(True, 2 * t_ref, t_ref) == pytest.approx(0.5)
    assert score(True, 100 * t_ref, t_ref) == pytest.approx(1 / SCORE_CLIP) and score(False, None, t_ref) == 0.0


def test_a_dead_worker_costs_its_own_episode_only_and_a_rerun_retries_it(tmp_path, monkeypatch):
    """A worker's pipe and sentinel come ready together when it dies: the second must not be read
    as the death of the worker that replaced it (which once turned a healthy episode into a fault)."""
    from nomj.eval.sweeps.runner import run_sweep

    monkeypatch.chdir(tmp_path)
    healthy = [dataclasses.replace(j, labels={"setting": f"ok{i}"}) for i, j in enumerate(_jobs(3))]
    kill = dataclasses.replace(
        healthy[0], spec=dataclasses.replace(healthy[0].spec, fault_injection="kill-worker"), labels={"setting": "kill"}
    )
    jobs = [healthy[0], kill, *healthy[1:]]
    for attempt in range(3):
        rows = run_sweep(jobs, tmp_path / f"s{attempt}", workers=2, progress=False)
        faults = [r["setting"] for r in rows if r["termination"] == "fault"]
        assert faults == ["kill"], (attempt, faults)
    before = (tmp_path / "s0" / "rows.jsonl").read_text().splitlines()
    rows = run_sweep(jobs, tmp_path / "s0", workers=2, progress=False)  # the lost episode is retried, nothing else
    after = (tmp_path / "s0" / "rows.jsonl").read_text().splitlines()
    assert len(after) == len(before) + 1 and [r["setting"] for r in rows if r["termination"] == "fault"] == ["kill"]


def test_an_episodes_plan_gaps_are_those_of_its_recorded_plans():
    """The step loop hands plan_gaps the plans' own arrays (no reading the lists back): the gaps are
    those of the plans as recorded, and the search over records agrees with a plain mask."""
    from nomj.eval.episode.runner import run
    from nomj.eval.episode.spec import EpisodeSpec

    ep = run(EpisodeSpec(video=False, seed=5003, max_time=12.0), write=False, progress=False)
    res, U = ep.result, DEFAULT_UNITS
    assert len(res.plans) > 5
    g = plan_gaps(res.records, res.plans, U)
    assert {k: res.metrics[k] for k in g} == g  # bit for bit
    t_rec = np.array([r["t"] for r in res.records])
    xy = np.array([r["state"][:2] for r in res.records])
    want = []
    for i, p in enumerate(res.plans):  # the gap written out with masks, as it read before
        states = np.asarray(p["states"])
        t_grid = U.to_si_time(np.arange(len(states)) * p["horizon"] / (len(states) - 1))
        t_end = min(p["t"] + t_grid[-1], res.plans[i + 1]["t"]) if i + 1 < len(res.plans) else p["t"] + t_grid[-1]
        sel = (t_rec >= p["t"] - 1e-9) & (t_rec <= t_end + 1e-9)
        tau = t_rec[sel] - p["t"]
        pred = np.stack([np.interp(tau, t_grid, states[:, 0]), np.interp(tau, t_grid, states[:, 1])], 1)
        want.append(np.hypot(*(pred - xy[sel]).T) * U.length)
    assert g["gap_max_m"] == float(np.concatenate(want).max())
    assert g["gap_mean_m"] == float(np.concatenate(want).mean())
