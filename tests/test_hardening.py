"""Bad input gets a clear error naming the field (exit 2, one line, no traceback); faults end as
recorded reasons with every record kept; every file nomj writes is strict JSON."""

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from nomj.api.types import Action
from nomj.cli import main
from nomj.problems import DeliveryTask, UnicycleTask, Wall
from nomj.sim.driver import run_episode
from nomj.sim.runfolder import read_run, write_run
from nomj.sim.scene import build_scene
from nomj.sim.simulation import EpisodeConfig

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "nomj" / "checkpoints"


def _strict(text: str):
    def reject(name):
        raise ValueError(f"non-standard JSON constant {name}")

    return json.loads(text, parse_constant=reject)


def _exit2(argv, field, capsys):
    """``nomj ARGV`` exits 2 with one line naming ``field`` (argparse or nomj's own handler)."""
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse: 'argument --flag: ...'
        code = exc.code
    err = capsys.readouterr().err.strip()
    assert code == 2, (argv, err)
    assert field in err, (field, err)
    assert "Traceback" not in err
    last = err.splitlines()[-1]
    assert "error" in last and field in last, err


EPISODE_CASES = [
    (["--pedestrian-speed", "-0.5"], "pedestrian_speed"),
    (["--pedestrian-speed", "nan"], "pedestrian_speed"),
    (["--pedestrian-speed", "inf"], "pedestrian_speed"),
    (["--lidar-noise", "nan"], "lidar_noise"),
    (["--lidar-dropout", "1.5"], "lidar_dropout"),
    (["--terminal-radius", "-1"], "terminal_radius"),
    (["--width", "0"], "width"),
    (["--width", "100000"], "width"),
    (["--speed", "-4"], "speed"),
    (["--fps", "0"], "fps"),
    (["--max-time", "inf", "--goal-tolerance", "1e-9"], "max_time"),
    (["--goal-tolerance", "0"], "goal_tolerance"),
    (["--control-dt", "0"], "control_dt"),
    (["--sensing-radius", "-1"], "sensing_radius"),
    (["--seed", "-3"], "seed"),
    (["--camera", "side"], "camera"),
    (["--controller", "pid"], "controller"),
    (["--sensing", "sonar"], "sensing"),
    (["--family", "delivery-v9"], "family"),
    (["--checkpoint", "/nonexistent.pt"], "checkpoint"),
    (["--planner", "ipopt"], "planner"),
    (["--floor-friction", "nan"], "floor_friction"),
    (["--mass-scale", "0"], "mass_scale"),
    (["--wheel-radius-error", "0.7"], "wheel_radius_error"),
    (["--timestep", "0.5"], "timestep"),
    (["--action-delay", "-1"], "action_delay"),
    (["--detection-dropout", "1.5"], "detection_dropout"),
    (["--push-force", "-5"], "push_force"),
    (["--threads", "0"], "--threads"),
]


@pytest.mark.parametrize("flags,field", EPISODE_CASES, ids=[" ".join(c[0]) for c in EPISODE_CASES])
def test_bad_episode_flags_name_their_field(flags, field, capsys, tmp_path):
    _exit2(["episode", "--no-video", "--runs", str(tmp_path), "--quiet", *flags], field, capsys)
    assert not any(tmp_path.iterdir())  # nothing ran, nothing was written


OTHER_CASES = [
    (["train", "delivery-v1", "--set", "goal_low=[1.5,1.5]", "goal_high=[2,2]"], "goal_low"),
    (["train", "delivery-v1", "--set", "near_start=5"], "near_start"),
    (["train", "delivery-v1", "--set", "max_bumps=true"], "max_bumps"),
    (["train", "unicycle-v1", "--set", "horizon=abc"], "horizon"),
    (["train", "unicycle-v1", "--set", "warp=3"], "warp"),
    (["train", "unicycle-v1", "--resume", str(SHIPPED / "unicycle-v1.pt"), "--set", "horizon=2.0"], "set"),
    (["train", "delivery-v1", "--init", str(SHIPPED / "lqr2-v1.pt"), "--steps", "1"], "init"),
    (["eval", "delivery", "--episodes", "0"], "--episodes"),
    (["eval", "delivery", "--episodes", "2", "--controller", "no-mpc,pid"], "controller"),
    (["stress", "--episodes", "2", "--axes", "gravity"], "axes"),
    (["bench", "rollout", "--plans", "0"], "--plans"),
    (["render", "/nonexistent-run"], "run_dir"),
]


@pytest.mark.parametrize("argv,field", OTHER_CASES, ids=[" ".join(c[0][:3]) + f" [{c[1]}]" for c in OTHER_CASES])
def test_bad_arguments_of_other_commands_name_their_field(argv, field, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    _exit2(argv, field, capsys)
    if argv[0] == "eval":
        assert not (tmp_path / "runs").exists() or not list((tmp_path / "runs").rglob("episodes.csv"))


@pytest.mark.parametrize("kind", ["empty", "text", "truncated", "json"])
def test_a_corrupted_checkpoint_is_named(kind, capsys, tmp_path):
    bad = tmp_path / f"{kind}.pt"
    good = (SHIPPED / "delivery-robot-v3.pt").read_bytes()
    bad.write_bytes(
        {
            "empty": b"",
            "text": b"hello, I am not a checkpoint\n",
            "truncated": good[: len(good) // 2],
            "json": b'{"meta_json": 1}',
        }[kind]
    )
    _exit2(
        ["episode", "--no-video", "--checkpoint", str(bad), "--runs", str(tmp_path), "--quiet"], "checkpoint", capsys
    )


def test_render_names_a_missing_config_and_a_truncated_record(tmp_path, capsys):
    task = UnicycleTask((0.5, 0.5, 0.0, 0.0), (0.9, 0.9, 0.0, 0.0))
    res = run_episode(build_scene(task), _Cmd([5.0, 5.0]), config=EpisodeConfig(max_time=2.0))
    run_dir = write_run(tmp_path / "run", res, task, {"units": {}, "episode": {}})
    lines = (run_dir / "episode.jsonl").read_text().splitlines(keepends=True)
    (run_dir / "episode.jsonl").write_text("".join(lines[:4]))  # cut at a line boundary
    with pytest.raises(ValueError, match="episode.jsonl.*truncated"):
        read_run(run_dir)
    (run_dir / "episode.jsonl").write_text("".join(lines[:4]) + lines[4][:10])  # cut mid-line
    with pytest.raises(ValueError, match=r"episode.jsonl:5"):
        read_run(run_dir)
    (run_dir / "config.json").unlink()
    _exit2(["render", str(run_dir)], "config.json", capsys)


# ---- the runner records, never raises ------------------------------------------------------
class _Cmd:
    def __init__(self, cmd, after=0, clip=False, action=True):
        self.cmd, self.after, self.clip, self.action, self.k = cmd, after, clip, action, 0

    def reset(self, task):
        self.k = 0

    def act(self, obs):
        self.k += 1
        cmd = self.cmd if self.k > self.after else [5.0, 5.0]
        return Action(cmd, clip=self.clip) if self.action or self.k <= self.after else cmd


@pytest.mark.parametrize(
    "cmd,what",
    [
        ([1.0, 2.0, 3.0], "malformed"),
        ([np.nan, 1.0], "non-finite"),
        ([None, 1.0], "malformed"),  # None is not a number
        (["20", "20"], "malformed"),
        ([True, False], "malformed"),
        (None, "malformed"),
        ([np.inf, 0.0], "non-finite"),
        ("fast", "malformed"),
        ([1e12, 1e12], "outside the actuator range"),
    ],
)
def test_a_bad_command_is_a_fault_with_step_value_and_records(cmd, what):
    task = UnicycleTask((0.5, 0.5, 0.0, 0.0), (0.9, 0.9, 0.0, 0.0))
    res = run_episode(build_scene(task), _Cmd(cmd, after=7), config=EpisodeConfig(max_time=5.0))
    m = res.metrics
    assert m["termination"] == "fault" and what in m["fault"] and "step 7" in m["fault"]
    assert len(res.records) == 8 and all("cmd" in r for r in res.records[:7])


def test_clip_saturates_instead_and_a_non_action_is_a_fault():
    task = UnicycleTask((0.5, 0.5, 0.0, 0.0), (0.9, 0.9, 0.0, 0.0))
    res = run_episode(build_scene(task), _Cmd([1e12, 1e12], after=2, clip=True), config=EpisodeConfig(max_time=1.0))
    assert (
        res.metrics["termination"] == "timeout" and res.records[3]["cmd"] == [40.0, 40.0] and res.records[3]["clipped"]
    )
    res = run_episode(build_scene(task), _Cmd([1.0, 1.0], after=2, action=False), config=EpisodeConfig(max_time=1.0))
    assert res.metrics["termination"] == "fault" and "not an Action" in res.metrics["fault"] and len(res.records) == 3


@pytest.mark.parametrize(
    "x0,target,field",
    [
        ((0.5, 0.5, 0, 0), (0.9, 0.9, 0, 0), "x0"),  # inside the wall
        ((0.1, 0.1, 0, 0), (0.5, 0.5, 0, 0), "target"),  # inside the wall
        ((0.41, 0.5, 0, 0), (0.9, 0.9, 0, 0), "x0"),  # the footprint overlaps it
        ((1.3, 0.5, 0, 0), (0.9, 0.9, 0, 0), "x0"),  # outside the room
        ((0.1, 0.1, 0, 0), (0.9, -0.2, 0, 0), "target"),
    ],
)
def test_a_start_or_target_the_robot_cannot_stand_on_is_refused(x0, target, field):
    task = DeliveryTask(x0, target, (Wall(0.42, 0.58, 0.4, 0.6),))
    with pytest.raises(ValueError, match=f"task.{field}"):
        build_scene(task)


# ---- gymnasium -------------------------------------------------------------------------------
def test_gymnasium_conventions():
    import gymnasium as gym

    env = gym.make("nomj.envs:nomj/Delivery-v3").unwrapped
    space = env.observation_space
    assert np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))
    obs, _ = env.reset(seed=11)
    assert space.contains(obs)
    with pytest.raises(ValueError, match="action"):
        env.step(np.array([np.nan, 0.0], np.float32))
    with pytest.raises(ValueError, match="action"):
        env.step(np.zeros(3, np.float32))
    # reset(seed) is deterministic: the same actions give the same observations and rewards
    traj = []
    for _ in range(2):
        env.reset(seed=11)
        traj.append([env.step(np.array([0.5, 3.0], np.float32))[:2] for _ in range(30)])
    for (o1, r1), (o2, r2) in zip(*traj):
        np.testing.assert_array_equal(o1, o2)
        assert r1 == r2
    env.reset(seed=11)
    term = trunc = False
    while not (term or trunc):  # full speed into the room's wall: the episode ends
        _, _, term, trunc, info = env.step(np.array([0.0, 10.0], np.float32))
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(2, np.float32))
    from nomj.envs import DeliveryEnv

    for kw, field in (
        (dict(u_max=0), "u_max"),
        (dict(control_dt=0), "control_dt"),
        (dict(max_time=math.nan), "max_time"),
        (dict(render_mode="human"), "render_mode"),
    ):
        with pytest.raises(ValueError, match=field):
            DeliveryEnv(**kw)


# ---- files -----------------------------------------------------------------------------------
def test_every_file_of_a_faulty_run_is_strict_json(tmp_path):
    assert (
        main(
            [
                "episode",
                "--no-video",
                "--fault-injection",
                "nan-plan",
                "--max-time",
                "5",
                "--runs",
                str(tmp_path),
                "--quiet",
            ]
        )
        == 0
    )
    run_dir = next(tmp_path.iterdir())
    metrics = _strict((run_dir / "metrics.json").read_text())
    assert metrics["termination"] == "fault" and "non-finite" in metrics["fault"]
    _strict((run_dir / "config.json").read_text())
    plans = [_strict(line) for line in (run_dir / "episode.jsonl").read_text().splitlines()]
    nan_plans = [p for p in plans if p["type"] == "plan"]
    assert nan_plans and nan_plans[0]["states"][0][0] is None  # NaN written as null
    assert not list(run_dir.glob("*.tmp"))


def test_a_bad_mujoco_gl_does_not_break_work_without_video(tmp_path):
    env = {**os.environ, "MUJOCO_GL": "nonsense"}
    ok = subprocess.run(
        [sys.executable, "-m", "nomj", "episode", "--no-video", "--max-time", "2", "--quiet", "--runs", str(tmp_path)],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert ok.returncode == 0, ok.stderr
    bad = subprocess.run(
        [sys.executable, "-m", "nomj", "render", str(next(tmp_path.iterdir()))],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert bad.returncode == 2 and "MUJOCO_GL='nonsense'" in bad.stderr and "install" in bad.stderr
    assert "Traceback" not in bad.stderr


def test_building_the_cli_does_not_import_mujoco():
    """mujoco reads MUJOCO_GL once, at import: the CLI must be able to choose a GL backend after
    parsing its arguments, so nothing on the parser's import path may import mujoco."""
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    code = "import sys, nomj.cli; nomj.cli.build_parser(); print('mujoco' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert out.stdout.strip() == "False", out.stderr


def test_a_physics_fault_keeps_the_episodes_clock(tmp_path):
    """A push MuJoCo cannot integrate resets its clock; the result keeps the time the fault happened."""
    assert main(["episode", "--no-video", "--quiet", "--push-force", "1e9", "--runs", str(tmp_path)]) == 0
    run_dir = next(tmp_path.iterdir())
    metrics = json.loads((run_dir / "metrics.json").read_text())
    steps = [json.loads(s) for s in (run_dir / "episode.jsonl").read_text().splitlines()]
    assert metrics["termination"] == "fault" and "physics unstable" in metrics["fault"]
    times = [s["t"] for s in steps if s["type"] == "step"]
    assert times == sorted(times) and times[-1] > 1.0
    assert metrics["sim_time_s"] == pytest.approx(times[-1], abs=1e-6)
