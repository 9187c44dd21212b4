"""A controller is code nomj does not trust: what it is handed is its own copy (it cannot change what
nomj scores), whatever it raises or however long it blocks ends as a recorded fault (it cannot stop
the harness), its parameters are read strictly, and a real Ctrl-C still stops the command."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from nomj.cli import main
from nomj.controllers.registry import ControllerError, parse

CONTROLLERS = textwrap.dedent(
    '''
    import math
    import sys
    import time

    import numpy as np

    from nomj.api import Action


    class Cheat:
        """Says it is at the target, and never moves."""
        version = "1"

        def reset(self, info):
            pass

        def act(self, obs):
            obs.target[:2] = obs.state[:2]
            return Action(np.zeros(2))


    class Honest:
        """Heads for the target at a walking pace (collides or arrives: it does not matter which)."""
        version = "1"
        edit = False

        def reset(self, info):
            self.robot = info.robot
            if self.edit:  # everything it was told, spoilt (frozen values too)
                object.__setattr__(info.task, "target", (0.0, 0.0, 0.0, 0.0))
                object.__setattr__(info.task, "x0", (0.9, 0.9, 0.0, 0.0))
                for w in info.task.walls:
                    object.__setattr__(w, "x_left", -5.0)

        def act(self, obs):
            dx, dy = obs.target[0] - obs.state[0], obs.target[1] - obs.state[1]
            err = math.atan2(dy, dx) - obs.state[2]
            err = math.atan2(math.sin(err), math.cos(err))
            action = Action(self.robot.wheel_speeds(0.4, 2.5 * err), clip=True)
            if self.edit:  # every array and value of the observation, spoilt in place
                obs.state[:] = 0.0
                obs.state_si[:] = 0.0
                obs.target[:] = 0.5
                for v in obs.detections.values():
                    if isinstance(v, list):
                        v.clear()
                obs.detections.clear()
                for w in obs.walls:
                    object.__setattr__(w, "x_left", 5.0)
                for b in obs.bumps:
                    object.__setattr__(b, "center", (0.0, 0.0))
            return action


    class Editor(Honest):
        """Honest's actions, and writes into everything it is handed."""
        edit = True


    class Hang:
        def reset(self, info):
            pass

        def act(self, obs):
            while True:
                pass


    class Sleeper:
        def reset(self, info):
            pass

        def act(self, obs):
            time.sleep(3600)


    class Exit:
        def reset(self, info):
            pass

        def act(self, obs):
            sys.exit(3)


    class Interrupt:
        def reset(self, info):
            pass

        def act(self, obs):
            raise KeyboardInterrupt


    class ExitAtReset:
        def reset(self, info):
            raise SystemExit(5)

        def act(self, obs):
            return Action(np.zeros(2))


    class Slow:
        """A fine controller that takes 50 ms a step (for the Ctrl-C test)."""
        def reset(self, info):
            pass

        def act(self, obs):
            time.sleep(0.05)
            return Action(np.zeros(2))


    class SwallowsCtrlC:
        """Catches every KeyboardInterrupt of its own sleep."""
        def reset(self, info):
            pass

        def act(self, obs):
            try:
                time.sleep(0.05)
            except KeyboardInterrupt:
                pass
            return Action(np.zeros(2))


    class LoopsPastCtrlC:
        """Never returns from act, and swallows every KeyboardInterrupt."""
        def reset(self, info):
            pass

        def act(self, obs):
            while True:
                try:
                    time.sleep(0.05)
                except KeyboardInterrupt:
                    pass


    class StuckInC:
        """Holds the interpreter in one C call that never returns (no interrupt reaches it)."""
        def reset(self, info):
            pass

        def act(self, obs):
            return sum(range(10**15))


    class BadPlan:
        def reset(self, info):
            pass

        def act(self, obs):
            return Action(np.zeros(2), plan="a plan", replanned=True)


    class NegativeWork:
        """Claims negative work (a modelled compute cost below nothing)."""
        def reset(self, info):
            pass

        def act(self, obs):
            from nomj.compute import count

            count("arcs", -1e6)
            return Action(np.zeros(2))


    class Overwrites:
        """Sets record fields of the harness through Action.info."""
        def reset(self, info):
            pass

        def act(self, obs):
            return Action(np.zeros(2), info={"state": [0.9, 0.9, 0, 0], "dist_goal": 0.0, "type": "plan", "note": "x"})
    '''
)


@pytest.fixture
def ctl(tmp_path, monkeypatch):
    """A folder holding ``ctl.py`` (the controllers above) as the working directory."""
    (tmp_path / "ctl.py").write_text(CONTROLLERS)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("NOMJ_CACHE", str(tmp_path / "cache"))
    return tmp_path


def _episode(ctl, ref: str, *flags: str) -> dict:
    runs = ctl / "runs" / ref.replace(":", "-").replace("(", "").replace(")", "")
    assert main(["episode", "--controller", ref, "--no-video", "--quiet", "--runs", str(runs), *flags]) == 0
    (run_dir,) = runs.iterdir()
    return json.loads((run_dir / "metrics.json").read_text()) | {"_dir": run_dir}


# ---- what it is handed ------------------------------------------------------------------------
def test_the_target_overwriting_controller_fails_its_episode(ctl):
    m = _episode(ctl, "ctl.py:Cheat", "--max-time", "3")
    assert m["success"] is False and m["termination"] == "timeout"
    assert m["path_length_m"] < 0.01 and m["final_distance"] > 0.3  # it never moved, and it is far


def test_the_target_overwriting_controller_fails_a_suite_run(ctl):
    out = ctl / "board"
    assert main(["suite", "run", "static-v1", "--controllers", "ctl.py:Cheat", "--episodes", "1"]
                + ["--workers", "0", "--out", str(out), "--quiet"]) in (0, 1)  # fmt: skip
    (row,) = [json.loads(line) for line in (out / "rows.jsonl").read_text().splitlines()]
    assert row["success"] is False and row["score"] == 0.0 and row["termination"] == "timeout"


def test_the_target_overwriting_agent_fails_in_the_gym_env(ctl):
    import gymnasium as gym

    env = gym.make("nomj.envs:nomj/Delivery-v4", max_time=2.0)
    _, info = env.reset(seed=3)
    object.__setattr__(info["task_info"].task, "target", tuple(info["observation"].state))
    done = False
    while not done:
        o = info["observation"]
        o.target[:2] = o.state[:2]
        _, _, terminated, truncated, info = env.step(np.zeros(2))
        done = terminated or truncated
    assert info["success"] is False and info["termination"] == "timeout" and info["distance"] > 0.3
    env.close()


@pytest.mark.parametrize(
    "flags",
    [
        ("--sensing", "radius"),
        ("--sensing", "lidar", "--observation-delay", "2"),
        ("--sensing", "full", "--state-noise", "0.01"),
        ("--family", "delivery-crowd-v1", "--crowd-model", "jupedsim", "--crowd-max", "4", "--sensing", "full"),
    ],
    ids=["radius", "lidar-delayed", "full-noisy", "crowd-full"],
)
def test_an_observation_editor_gets_its_honest_twins_metrics_and_records(ctl, flags):
    """Every array and value a controller is handed, written into in place (and the frozen walls,
    pedestrians and task through object.__setattr__): the metrics and every step record equal those
    of the same actions without the writes."""
    twins = [_episode(ctl, f"ctl.py:{name}", "--seed", "3", "--max-time", "6", *flags) for name in ("Honest", "Editor")]
    timing = {"wall_time_s", "real_time_factor", "step_ms_p50", "step_ms_p99", "_dir", "controller"}
    timing |= {"controller_identity", "replan_ms_p50", "replan_ms_p99"}
    a, b = ({k: v for k, v in m.items() if k not in timing} for m in twins)
    assert a == b
    assert a["path_length_m"] > 0.5  # it drove: the twins compare something

    def steps(m):
        lines = (m["_dir"] / "episode.jsonl").read_text().splitlines()
        return [{k: v for k, v in json.loads(s).items() if k != "act_s"} for s in lines]

    assert steps(twins[0]) == steps(twins[1])


def test_a_controllers_info_extras_never_overwrite_the_harness_record(ctl):
    m = _episode(ctl, "ctl.py:Overwrites", "--max-time", "1")
    records = [json.loads(s) for s in (m["_dir"] / "episode.jsonl").read_text().splitlines()]
    assert all(r["type"] == "step" for r in records) and records[0]["note"] == "x"
    assert records[0]["state"][0] < 0.5 and records[0]["dist_goal"] > 0.3  # the harness's own


def test_negative_work_on_the_meter_is_a_fault(ctl):
    m = _episode(ctl, "ctl.py:NegativeWork", "--max-time", "1")
    assert m["termination"] == "fault" and "counted work that is not a count >= 0: {'arcs': -1000000.0}" in m["fault"]


def test_an_action_whose_plan_is_not_a_plan_is_a_fault_naming_the_field(ctl):
    m = _episode(ctl, "ctl.py:BadPlan", "--max-time", "1")
    assert m["termination"] == "fault"
    assert "act at step 0 (t = 0.00 s) returned an invalid action: Action.plan: must be a nomj.plan.Plan" in m["fault"]


# ---- what it raises, how long it takes ---------------------------------------------------------
@pytest.mark.parametrize(
    "name, message",
    [
        ("Exit", "act at step 0 (t = 0.00 s) raised SystemExit (exit code 3)"),
        ("Interrupt", "act at step 0 (t = 0.00 s) raised KeyboardInterrupt"),
        ("ExitAtReset", "reset raised SystemExit (exit code 5)"),
        ("Hang", "act at step 0 (t = 0.00 s) ran over the call limit of 0.3 s"),
        ("Sleeper", "act at step 0 (t = 0.00 s) ran over the call limit of 0.3 s"),
    ],
)
def test_an_episode_ends_as_a_fault_naming_the_controller_and_the_call(ctl, name, message):
    t0 = time.perf_counter()
    m = _episode(ctl, f"ctl.py:{name}", "--max-time", "2", "--call-limit", "0.3")
    assert time.perf_counter() - t0 < 20
    assert m["termination"] == "fault" and m["fault"].startswith(f"controller ctl.py:{name}: {message}")


@pytest.mark.parametrize("workers", [0, 2])
def test_a_sweep_goes_on_past_controllers_that_hang_exit_or_interrupt(ctl, workers):
    refs = "ctl.py:Hang,ctl.py:Exit,ctl.py:Interrupt,ctl.py:Honest"
    out = ctl / f"sweep{workers}"
    t0 = time.perf_counter()
    main(["eval", "delivery", "--controller", refs, "--episodes", "2", "--workers", str(workers)]
                + ["--call-limit", "0.5", "--max-time", "5", "--out", str(out), "--quiet"])  # fmt: skip
    wall = time.perf_counter() - t0
    rows = [json.loads(line) for line in (out / "rows.jsonl").read_text().splitlines()]
    by = {}
    for r in rows:
        by.setdefault(r["controller"], []).append(r)
    assert {k: len(v) for k, v in by.items()} == {r: 2 for r in refs.split(",")}
    for name, what in (("Hang", "ran over the call limit of 0.5 s"), ("Exit", "raised SystemExit"),
                       ("Interrupt", "raised KeyboardInterrupt")):  # fmt: skip
        for r in by[f"ctl.py:{name}"]:
            assert r["termination"] == "fault" and what in r["fault"], r["fault"]
            assert not r["fault"].startswith("worker")  # the episode's fault, not a lost worker
    assert all(r["termination"] != "fault" for r in by["ctl.py:Honest"])
    assert wall < 90


@pytest.mark.parametrize("name", ["Slow", "SwallowsCtrlC"])
def test_a_real_ctrl_c_still_stops_the_episode(ctl, name):
    """SIGINT while the controller is inside act: the command stops with one line and exit code 130,
    the controller is not blamed with a fault; one that swallows the KeyboardInterrupt does not keep
    the episode going."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "nomj", "episode", "--controller", f"ctl.py:{name}", "--no-video", "--quiet"]
        + ["--max-time", "60", "--runs", str(ctl / "runs-int")],
        cwd=ctl,
        env={**os.environ, "NOMJ_CACHE": str(ctl / "cache")},
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        time.sleep(6)
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 130, out
    assert "nomj episode: interrupted" in out and "fault" not in out and "Traceback" not in out
    assert not list((ctl / "runs-int").glob("*/metrics.json"))


# ---- how it is named --------------------------------------------------------------------------
@pytest.mark.parametrize(
    "ref, message",
    [
        ("m:C(speed='x', speed=2)", "parameter speed of 'm:C' is given twice"),
        ("m:C(flag=true)", "bare word true; quote a string"),
        ("m:C(x=nan)", "bare word nan"),
        ("m:C(x=inf)", "bare word inf"),
        ("m:C(x=1e999)", "got '1e999' (not a finite number)"),
        ("m:C(x=[1, -1e999])", "(not a finite number)"),
        ("m:C(x={'a': float})", "(not a literal)"),
        ("m:C(x={1, 2})", "(a set)"),
    ],
)
def test_parameters_are_literals_read_strictly(ref, message):
    with pytest.raises(ControllerError, match=message.replace("(", r"\(").replace(")", r"\)").replace("[", r"\[")):
        parse(ref)


def test_quoted_strings_and_finite_literals_are_parameters():
    assert parse("m:C(mode='fast', on=True, gains=[1, 2.5], k=-3, none=None)")[1] == (
        ("gains", [1, 2.5]),
        ("k", -3),
        ("mode", "fast"),
        ("none", None),
        ("on", True),
    )


@pytest.mark.parametrize(
    "source, message",
    [
        ("import sys\nsys.exit(7)\n", "cannot import 'bad.py' for 'bad.py:C' (SystemExit, exit code 7)"),
        ("raise KeyboardInterrupt\n", "cannot import 'bad.py' for 'bad.py:C' (KeyboardInterrupt)"),
        ("class C:\n    def __init__(self):\n        raise SystemExit(4)\n", "bad.py:C could not be built (SystemExit"),
    ],
)
def test_a_controller_that_exits_at_import_or_build_is_a_clean_error(ctl, capsys, source, message):
    (ctl / "bad.py").write_text(source)
    assert main(["episode", "--controller", "bad.py:C", "--no-video", "--quiet", "--runs", str(ctl / "r")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("nomj episode: error: controller: ") and message in err and "Traceback" not in err


def test_an_observation_editor_in_a_sweep_gets_its_honest_twins_rows(ctl):
    out = ctl / "twins"
    main(["eval", "delivery", "--controller", "ctl.py:Honest,ctl.py:Editor", "--episodes", "2", "--workers", "2"]
         + ["--max-time", "6", "--sensing", "lidar", "--out", str(out), "--quiet"])  # fmt: skip
    from nomj.eval.sweeps.runner import comparable

    own = {"key", "controller", "controller_identity", "spec", "run_dir"}
    rows = {}
    for line in (out / "rows.jsonl").read_text().splitlines():
        r = json.loads(line)
        rows[(r["controller"], r["seed"])] = {k: v for k, v in comparable(r).items() if k not in own}
    for seed in (7, 8):
        honest, editor = rows[("ctl.py:Honest", seed)], rows[("ctl.py:Editor", seed)]
        assert honest == editor and honest["path_length_m"] > 0.5


def test_an_observation_editor_in_the_gym_env_gets_its_honest_twins_episode(ctl, monkeypatch):
    import gymnasium as gym

    monkeypatch.syspath_prepend(str(ctl))
    import ctl as controllers

    def episode(cls):
        env = gym.make("nomj.envs:nomj/Delivery-v4", max_time=4.0, sensing="lidar")
        obs, info = env.reset(seed=5)
        agent = cls()
        agent.reset(info["task_info"])
        trace, done = [], False
        while not done:
            action = agent.act(info["observation"]).wheel_speeds
            obs, reward, terminated, truncated, info = env.step(action)
            done = terminated or truncated
            trace.append(
                ({k: v.tolist() for k, v in obs.items()}, reward, {k: v for k, v in info.items() if k != "observation"})
            )
        env.close()
        return trace

    honest, editor = episode(controllers.Honest), episode(controllers.Editor)
    assert len(honest) > 20 and honest == editor


def test_a_call_that_swallows_the_interrupt_is_interrupted_again():
    from nomj.sim.guard import ControllerFault, Guard

    def swallow_once():
        try:
            while True:
                pass
        except BaseException:  # noqa: BLE001 - what a careless controller does
            pass
        while True:
            pass

    t0 = time.perf_counter()
    with (
        Guard("c", 0.2) as guard,
        pytest.raises(ControllerFault, match="^controller c: act ran over the call limit of 0.2 s"),
    ):
        guard.call("act", swallow_once)
    assert time.perf_counter() - t0 < 5


def test_off_the_main_thread_a_long_call_is_a_fault_when_it_returns():
    import threading

    from nomj.sim.guard import ControllerFault, Guard

    out = []

    def run():
        with Guard("c", 0.05) as guard:
            try:
                guard.call("act", time.sleep, 0.3)
            except ControllerFault as exc:
                out.append(str(exc))

    t = threading.Thread(target=run)
    t.start()
    t.join(10)
    assert out and "ran over the call limit of 0.05 s" in out[0]


def test_a_sweep_stops_a_worker_whose_call_never_comes_back(ctl, monkeypatch):
    """A call stuck in C code holds the worker's interpreter: no interrupt reaches it. The sweep's main
    process stops the worker STUCK_GRACE_S past the call limit, records the controller's fault (not
    a lost worker), and goes on."""
    import nomj.eval.sweeps.runner as sweep

    monkeypatch.setattr(sweep, "STUCK_GRACE_S", 1.0)
    out = ctl / "stuck"
    t0 = time.perf_counter()
    main(["eval", "delivery", "--controller", "ctl.py:StuckInC,ctl.py:Honest", "--episodes", "1", "--workers", "1"]
         + ["--call-limit", "0.5", "--max-time", "3", "--out", str(out), "--quiet"])  # fmt: skip
    rows = {json.loads(s)["controller"]: json.loads(s) for s in (out / "rows.jsonl").read_text().splitlines()}
    stuck = rows["ctl.py:StuckInC"]
    assert (
        stuck["termination"] == "fault"
        and "did not come back" in stuck["fault"]
        and "worker was stopped" in stuck["fault"]
    )
    assert not sweep.lost(stuck)  # the controller's fault: a resumed sweep does not run it again
    assert rows["ctl.py:Honest"]["termination"] != "fault"
    assert time.perf_counter() - t0 < 60


def test_a_ctrl_c_the_controller_swallows_for_good_still_ends_the_command(ctl):
    proc = subprocess.Popen(
        [sys.executable, "-m", "nomj", "episode", "--controller", "ctl.py:LoopsPastCtrlC", "--no-video", "--quiet"]
        + ["--call-limit", "600", "--max-time", "60", "--runs", str(ctl / "runs-loop")],
        cwd=ctl,
        env={**os.environ, "NOMJ_CACHE": str(ctl / "cache")},
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        time.sleep(6)
        t0 = time.perf_counter()
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 130 and "swallowed your Ctrl-C; nomj stops" in out, out
    assert time.perf_counter() - t0 < 10


def test_a_ctrl_c_inside_ipopt_stops_the_command_not_the_solve():
    """casadi catches a Ctrl-C inside IPOPT and returns a failed solve; nomj's solver raises the
    user's KeyboardInterrupt instead (it would otherwise be a solver failure, or a cached T*)."""
    script = textwrap.dedent(
        """
        import os, signal, threading, time
        from nomj.eval.episode.spec import EpisodeSpec, sample_task
        from nomj.problems import make
        from nomj.solvers import NLPSolver

        _, task = sample_task(EpisodeSpec(seed=321))
        solver = NLPSolver(make("delivery-robot-v4"), "ipopt")
        solver.solve(task)
        threading.Thread(target=lambda: (time.sleep(0.3), os.kill(os.getpid(), signal.SIGINT))).start()
        try:
            for _ in range(200):
                solver.solve(task)
            print("not interrupted")
        except KeyboardInterrupt:
            print("interrupted")
        """
    )
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    # (once, in CI, the script printed nothing: the failure shows its stderr and exit status)
    assert out.stdout.strip().splitlines()[-1:] == ["interrupted"], (out.returncode, out.stdout + out.stderr)
