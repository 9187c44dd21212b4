"""A row is never wrong: unstable physics, out-of-range numbers, corrupted checkpoints, mixed
sweeps and torn files end in a recorded fault or one exit-2 line, never in a result that looks right."""

from __future__ import annotations

import dataclasses
import json

import pytest

from nomj.cli import main
from nomj.eval.episode.runner import run
from nomj.eval.episode.spec import EpisodeSpec
from nomj.sim.physics import Disturbances, PhysicsParams


def test_an_unstable_simulation_is_a_fault_naming_it_and_the_clock_never_runs_back():
    spec = EpisodeSpec(seed=7, max_time=30.0, video=False, disturbances=Disturbances(push_force=1e9))
    ep = run(spec, write=False, progress=False)
    m = ep.metrics
    assert m["termination"] == "fault" and "physics unstable" in m["fault"] and "BADQACC" in m["fault"]
    times = [r["t"] for r in ep.result.records]
    assert all(b > a for a, b in zip(times, times[1:])) and times[-1] < 30.0
    # with pushes every step it ends too (it once never did: the clock kept restarting at 0)
    spec = dataclasses.replace(spec, max_time=5.0, disturbances=Disturbances(push_force=1e9, push_rate=100.0))
    assert run(spec, write=False, progress=False).metrics["termination"] == "fault"


@pytest.mark.parametrize(
    "flag, value, field",
    [
        ("--mass-scale", "1e300", "mass_scale"),
        ("--timestep", "1e-7", "timestep"),
        ("--timestep", "0.003", "control_dt"),
        ("--control-dt", "0.01", "control_dt"),  # with --timestep 0.05 below: shorter than one physics step
        ("--seed", "18446744073709551616", "seed"),
    ],
)
def test_numbers_outside_their_documented_range_are_one_line(flag, value, field, tmp_path, capsys):
    extra = ["--timestep", "0.05"] if flag == "--control-dt" else []
    assert main(["episode", flag, value, *extra, "--no-video", "--quiet", "--runs", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"error: {field}:" in err[0]


def test_the_control_period_is_a_whole_number_of_physics_steps():
    EpisodeSpec(control_dt=0.05, physics=PhysicsParams(timestep=0.0125))  # 4 steps: fine
    with pytest.raises(ValueError, match="control_dt: must be a whole number"):
        EpisodeSpec(control_dt=0.05, physics=PhysicsParams(timestep=0.003))
    ep = run(EpisodeSpec(seed=3, max_time=1.0, video=False, physics=PhysicsParams(timestep=0.01)), write=False)
    times = [r["t"] for r in ep.result.records]
    assert times[1] - times[0] == pytest.approx(0.05)  # the period the spec records


def test_a_gym_seed_must_be_a_plain_integer():
    import gymnasium as gym

    env = gym.make("nomj.envs:nomj/Delivery-v3", max_time=5.0)
    for bad in (True, -1, 2.5, 2**64):
        with pytest.raises(ValueError, match="seed"):
            env.reset(seed=bad)


def test_rows_record_a_sweep_that_cannot_be_mixed(tmp_path):
    out = tmp_path / "sweep"
    args = ["eval", "delivery", "--controller", "no-mpc", "--episodes", "1", "--max-time", "3", "--workers", "0"]
    assert main([*args, "--out", str(out), "--quiet"]) == 0
    assert main([*args, "--pedestrian-speed", "0.1", "--out", str(out), "--quiet"]) == 2
    assert len((out / "rows.jsonl").read_text().splitlines()) == 1
    meta = json.loads((out / "sweep.json").read_text())
    assert meta["base"]["pedestrian_speed"] == 0.0


def test_a_checkpoint_with_one_flipped_byte_is_refused_naming_the_file(tmp_path, capsys):
    import shutil

    import torch

    from nomj.checkpoint_arrays import shipped_checkpoint
    from nomj.training import load_checkpoint

    src = shipped_checkpoint("delivery-robot-v4")
    load_checkpoint(src)  # the shipped one verifies
    payload = torch.load(src, weights_only=True)
    state = payload["state_dict"]
    name = max(state, key=lambda k: state[k].numel())
    raw = bytearray(src.read_bytes())
    needle = state[name].numpy().tobytes()[:64]
    at = raw.find(needle)  # a byte inside the largest weight tensor
    assert at > 0
    for i, where in enumerate((at + 8, len(raw) // 2)):
        bad = tmp_path / f"copy{i}.pt"
        data = bytearray(raw)
        data[where] ^= 0x10
        bad.write_bytes(bytes(data))
        with pytest.raises(ValueError, match=str(bad.name)):
            load_checkpoint(bad)
        assert main(["episode", "--checkpoint", str(bad), "--no-video", "--quiet", "--runs", str(tmp_path)]) == 2
        assert str(bad) in capsys.readouterr().err
    twin = tmp_path / "twin.pt"  # a verbatim copy with its .json: fine; the .json of another file: refused
    shutil.copy(src, twin)
    shutil.copy(src.with_suffix(".pt.json"), tmp_path / "twin.pt.json")
    load_checkpoint(twin)
    other = shipped_checkpoint("delivery-robot-v3").with_suffix(".pt.json")
    shutil.copy(other, tmp_path / "twin.pt.json")
    with pytest.raises(ValueError, match="does not match the sha256"):
        load_checkpoint(twin)


def _a_run(tmp_path):
    ep = run(EpisodeSpec(seed=3, max_time=4.0, video=False), out_root=tmp_path / "runs", progress=False)
    return ep.run_dir


def test_render_refuses_a_run_that_is_not_whole(tmp_path, capsys):
    import shutil

    from nomj.sim.runfolder import read_run

    good = _a_run(tmp_path)
    read_run(good)
    lines = (good / "episode.jsonl").read_text().splitlines()

    def variant(name, text=None, drop_metrics=False):
        d = tmp_path / name
        shutil.copytree(good, d)
        if text is not None:
            (d / "episode.jsonl").write_text(text)
        if drop_metrics:
            (d / "metrics.json").unlink()
        return d

    steps = [ln for ln in lines if '"type": "step"' in ln or '"type":"step"' in ln]
    cases = {
        "no plans": ("\n".join(steps) + "\n", False, "plan records"),
        "no metrics": ("\n".join(lines[:40]) + "\n", True, "metrics.json"),
        "bad type": ("\n".join([lines[0].replace('"step"', '"stp"', 1), *lines[1:]]) + "\n", False, "record type"),
        "nan time": (
            "\n".join([lines[0], lines[1].replace('"t": 0.05', '"t": NaN', 1), *lines[2:]]) + "\n",
            False,
            "time",
        ),
    }
    assert '"t": 0.05' in lines[1]
    for name, (text, drop, match) in cases.items():
        d = variant(name.replace(" ", "_"), text, drop)
        with pytest.raises(ValueError, match=match):
            read_run(d)
        assert main(["render", str(d), "--out", str(tmp_path / f"{name}.mp4")]) == 2, name
        assert not (tmp_path / f"{name}.mp4").exists()
    assert main(["render", str(good), "--out", str(tmp_path / "x.avi")]) == 2
    assert "must end in .mp4 or .gif" in capsys.readouterr().err


def test_report_refuses_rows_that_lie_and_leaves_a_torn_file_alone(tmp_path):
    out = tmp_path / "sweep"
    args = ["eval", "delivery", "--controller", "no-mpc", "--episodes", "2", "--max-time", "3", "--workers", "0"]
    assert main([*args, "--out", str(out), "--quiet"]) == 0
    rows_path = out / "rows.jsonl"
    good = rows_path.read_text()
    assert main(["report", str(out), "--quiet"]) == 0
    rows_path.write_text(good + good.splitlines()[0][:40])  # a torn last line: read around, not rewritten
    assert main(["report", str(out), "--quiet"]) == 0 and rows_path.read_text() != good
    row = json.loads(good.splitlines()[0])
    for bad in (
        {**row, "success": "yes"},
        {**row, "success": True, "termination": "timeout"},
        {**row, "score": "high"},
    ):
        rows_path.write_text(good + json.dumps(bad) + "\n")
        assert main(["report", str(out), "--quiet"]) == 2
    rows_path.write_text(good)
    (out / "sweep.json").unlink()
    assert main(["report", str(out), "--quiet"]) == 2


class _Slow:
    """Drives straight; each act call takes `sleep` seconds of wall time."""

    def __init__(self, sleep):
        self.sleep, self.calls = sleep, 0

    def reset(self, info):
        self.info = info

    def act(self, obs):
        import time

        import numpy as np

        from nomj.api import Action

        self.calls += 1
        time.sleep(self.sleep)
        return Action(wheel_speeds=np.array([10.0, 10.0]))


def test_measured_compute_costs_simulated_time(monkeypatch):
    """Under ``compute = measured`` the world does not wait: a controller that thinks 0.12 s a call
    (x compute_scale) acts on every third control period or so, the robot keeping its last command,
    and starts late (at rest) — under ``free`` it acts every period."""
    import nomj.eval.episode.runner as episodes

    ctrls = {}

    def make(spec, units, planners=None):
        ctrls[spec.compute] = _Slow(0.012)
        return ctrls[spec.compute]

    monkeypatch.setattr(episodes, "make_controller", make)
    base = EpisodeSpec(seed=3, max_time=3.0, video=False)
    free = run(base, write=False, progress=False)
    slow = run(dataclasses.replace(base, compute="measured", compute_scale=10.0), write=False, progress=False)
    assert free.metrics["deadline_misses"] is None and ctrls["free"].calls == free.metrics["control_steps"]
    m = slow.metrics
    assert ctrls["measured"].calls < 0.5 * ctrls["free"].calls and m["deadline_misses"] == ctrls["measured"].calls
    assert 100 <= m["delay_ms_p50"] <= 400
    recs = slow.result.records[:-1]
    held = [0.0, 0.0]  # braking at the start
    for r in recs:  # a busy period holds the last command the controller gave, no new one
        if r.get("busy"):
            assert r["cmd"] == held
        else:
            held = r["cmd"]
    assert recs[0]["busy"] and any(r.get("busy") and r["cmd"] == [10.0, 10.0] for r in recs)
    times = [r["t"] for r in slow.result.records]
    assert all(b > a for a, b in zip(times, times[1:]))
    x_free, x_slow = free.result.records[10]["state"][0], slow.result.records[10]["state"][0]
    assert abs(x_slow - slow.result.records[0]["state"][0]) < abs(x_free - free.result.records[0]["state"][0])


def test_no_record_time_decreases_in_any_episode_of_a_stress_sweep():
    from nomj.eval.sweeps.stress import stress_jobs

    base = EpisodeSpec(video=False, max_time=4.0)
    jobs = stress_jobs(base, ["no-mpc"], [7], preset="hard")  # every axis at every level, the presets
    assert len(jobs) > 40
    for job in jobs:
        spec = job.spec if job.spec.compute == "free" else dataclasses.replace(job.spec, compute_scale=1.0)
        ep = run(spec, write=False, progress=False)
        times = [r["t"] for r in ep.result.records]
        assert all(b > a for a, b in zip(times, times[1:])), job.labels
        assert ep.metrics["termination"] != "fault" or "physics" in (ep.metrics["fault"] or ""), job.labels


def test_a_state_mujoco_resets_is_a_fault_even_on_the_first_step():
    """MuJoCo resets a NaN velocity before stepping (mjWARN_BADQVEL) and the clock still advances from
    0: only its warning tells; the fault names it."""
    import math

    from nomj.eval.episode.spec import sample_task
    from nomj.sim.scene import SceneOptions, build_scene
    from nomj.sim.simulation import EpisodeConfig, Simulation
    from nomj.units import DEFAULT_UNITS

    _, task = sample_task(EpisodeSpec(seed=3))
    sim = Simulation(build_scene(task, DEFAULT_UNITS, SceneOptions()), config=EpisodeConfig(max_time=5.0))
    assert sim.reset() is not None
    sim.data.qvel[0] = math.nan
    assert sim.step([0.0, 0.0]) is None
    assert sim.termination == "fault" and "mjWARN_BADQVEL" in sim.fault and "velocity" in sim.fault
