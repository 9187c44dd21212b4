"""The public controller door: the registry, what a controller is handed, row identity, the Gym env."""

from __future__ import annotations

import dataclasses
import math
import textwrap
from pathlib import Path

import numpy as np
import pytest

from nomj.api import Observation, TaskInfo
from nomj.controllers.registry import ControllerError, parse, resolve, split
from nomj.eval.episode.runner import run
from nomj.eval.episode.spec import EpisodeSpec, sample_task
from nomj.sim.simulation import SENSOR_OUTPUT

EXAMPLE = str(Path(__file__).resolve().parents[1] / "examples" / "pursuit.py") + ":PursuitController"


def test_references_parse_with_their_parameters():
    assert parse("no-mpc") == ("no-mpc", ())
    assert parse("m.sub:Ctl(speed=0.6, mode='fast', gains=[1, 2])") == (
        "m.sub:Ctl",
        (("gains", [1, 2]), ("mode", "fast"), ("speed", 0.6)),
    )
    assert split("no-mpc, m:C(a=1, b=2),open-loop") == ["no-mpc", "m:C(a=1, b=2)", "open-loop"]
    for bad, match in (("m:C(1)", "key=value"), ("m:C(a=b+1)", "literal"), ("m:C(a=1", "parentheses"), ("", "name")):
        with pytest.raises(ControllerError, match=match):
            parse(bad)


def test_unknown_and_broken_references_are_one_line_naming_them(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "broken.py").write_text("raise ImportError('no torch here')\n")
    (tmp_path / "fine.py").write_text("class C:\n    def __init__(self, k=1): pass\n    def reset(self, i): pass\n")
    cases = {
        "nope": "unknown controller 'nope'; registered: open-loop, no-mpc",
        "broken:C": "cannot import 'broken' for 'broken:C' (ImportError: no torch here)",
        "fine:D": "has no attribute 'D'",
        "fine:C(j=2)": "does not take the parameters",
        "missing.py:C": "no such file",
        "no-mpc(x=1)": "takes no parameters",
    }
    for ref, message in cases.items():
        with pytest.raises(ValueError, match="^controller: .*" + message.replace("(", r"\(").replace(")", r"\)")):
            EpisodeSpec(controller=ref)
    with pytest.raises(ControllerError, match="without act"):  # a class that is no controller: refused when built
        resolve("fine:C").build()


def test_identity_follows_parameters_version_and_source(tmp_path, monkeypatch):
    from nomj.eval.sweeps.runner import spec_key

    monkeypatch.chdir(tmp_path)
    src = "class C:\n    version = '{v}'\n    def __init__(self, k=1): pass\n    def reset(self, i): pass\n    def act(self, o): pass\n"
    (tmp_path / "mine.py").write_text(src.format(v="1"))
    a = resolve("mine.py:C")
    assert a.identity() == {"name": "mine.py:C", "params": {}, "version": "1"}
    key = spec_key(EpisodeSpec(controller="mine.py:C"))
    assert spec_key(EpisodeSpec(controller="mine.py:C(k=2)")) != key
    import sys

    for mod in [m for m in sys.modules if m.startswith("nomj_user_")]:  # a new process reads the new file
        del sys.modules[mod]
    (tmp_path / "mine.py").write_text(src.format(v="2"))
    assert resolve("mine.py:C").version == "2" and spec_key(EpisodeSpec(controller="mine.py:C")) != key
    # without a declared version, the source file's hash
    (tmp_path / "plain.py").write_text("def make():\n    return None\n")
    assert resolve("plain.py:make").version.startswith("src-")
    assert resolve("no-mpc").version.startswith("src-") and resolve("no-mpc").builtin is not None


class Spy:
    """Records what nomj hands a controller; drives as the example does."""

    def __init__(self):
        self.inner = resolve(EXAMPLE).build()

    def reset(self, info):
        self.info, self.observations = info, []
        self.inner.reset(info)

    def act(self, obs):
        self.observations.append(obs)
        return self.inner.act(obs)


@pytest.mark.parametrize("sensing", ["radius", "lidar", "full"])
def test_a_controller_sees_only_what_its_sensor_gives(sensing, monkeypatch):
    """Under radius and lidar sensing nothing handed to a controller holds a true pedestrian
    position that the sensor has not reported; full sensing hands the truth explicitly."""
    import nomj.eval.episode.runner as episodes

    spy = Spy()
    monkeypatch.setattr(episodes, "make_controller", lambda spec, units, planners=None: spy)
    spec = EpisodeSpec(seed=7, sensing=sensing, max_time=20.0, video=False, pedestrian_speed=0.1)
    _, task = sample_task(spec)
    truth = np.array([b.center for b in task.bumps])
    ep = run(spec, write=False, progress=False)
    assert isinstance(spy.info, TaskInfo) and spy.info.sensing == sensing
    assert spy.info.walls and spy.info.robot.wheel_speed_max == 40.0
    if sensing == "full":
        assert spy.info.pedestrians == task.bumps
        return
    assert spy.info.pedestrians == () and spy.info.task.bumps == ()
    R = spec.sensing_radius
    for obs, rec in zip(spy.observations, ep.result.records):
        assert isinstance(obs, Observation) and set(obs.detections) <= set(SENSOR_OUTPUT)
        for b in obs.bumps:
            assert b.velocity is None  # a sensor measures positions, not the task's velocities
            if sensing == "radius":  # the true centre, but only within R (‖c − x‖∞ ≤ R)
                assert np.abs(np.asarray(b.center) - obs.state[:2]).max() <= R + 1e-9
        if sensing == "radius":
            now = np.asarray(rec["pedestrians"]) / 10.0
            inside = np.abs(now - np.asarray(rec["state"][:2])).max(1) <= R
            assert len(obs.bumps) == int(inside.sum())
    assert len(truth) and any(len(o.bumps) for o in spy.observations)  # it did meet a pedestrian


def test_a_user_controller_runs_through_the_cli_and_a_version_change_reruns_its_rows(tmp_path, monkeypatch):
    from nomj.cli import main

    monkeypatch.chdir(tmp_path)
    src = Path(EXAMPLE.split(":")[0]).read_text()
    (tmp_path / "mine.py").write_text(src)
    args = ["eval", "delivery", "--controller", "mine:PursuitController(speed=0.7)", "--episodes", "2"]
    args += ["--workers", "0", "--max-time", "30", "--out", "sweep", "--quiet"]
    assert main(args) == 0
    rows = (tmp_path / "sweep" / "rows.jsonl").read_text().splitlines()
    assert len(rows) == 2 and '"version": "1"' in rows[0]
    assert main(args) == 0 and len((tmp_path / "sweep" / "rows.jsonl").read_text().splitlines()) == 2  # resumed
    import sys

    sys.modules.pop("mine", None)
    (tmp_path / "mine.py").write_text(src.replace('version = "1"', 'version = "2"'))
    assert main(args) == 0 and len((tmp_path / "sweep" / "rows.jsonl").read_text().splitlines()) == 4  # re-run


# ---- the Gym env ------------------------------------------------------------------------------
def test_env_v4_passes_check_env_with_walking_pedestrians():
    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env

    env = gym.make("nomj.envs:nomj/Delivery-v4", pedestrian_speed=0.25, max_time=10.0)
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=3)
    assert env.unwrapped.scenario.family == "delivery-onpath-v2" and isinstance(info["task_info"], TaskInfo)
    assert obs["walls"].shape == (16, 4) and obs["wall_mask"].sum() == len(info["task_info"].walls)
    moved = []
    for _ in range(60):
        obs, r, term, trunc, info = env.step(np.array([12.0, 12.0]))
        moved.append(np.asarray(env.unwrapped.sim.records[-1]["pedestrians"]))
        assert math.isfinite(r)
        if term or trunc:
            break
    assert np.abs(moved[-1] - moved[0]).max() > 0.05  # the pedestrians walk
    with pytest.raises(ValueError, match="seed"):
        env.reset(seed=True)
    with pytest.raises(ValueError, match="options"):
        env.reset(seed=1, options={"difficulty": 3})


def test_env_honours_the_spec_family_and_refuses_a_conflict():
    import gymnasium as gym

    env = gym.make("nomj.envs:nomj/Delivery-v4", spec=EpisodeSpec(family="delivery-v3"))
    assert env.unwrapped.scenario.family == "delivery-v3"
    with pytest.raises(ValueError, match="family: the spec says"):
        gym.make("nomj.envs:nomj/Delivery-v4", spec=EpisodeSpec(family="delivery-v3"), family="delivery-v2")
    hi = gym.make("nomj.envs:nomj/Delivery-v3").action_space.high
    assert hi[0] > 300 and hi[1] > 300  # the robot's own limits in paper units, not 0.5 rad/s and 0.25 m/s²


def test_one_controller_through_the_env_and_through_nomj_eval_ends_alike():
    """The same controller, the same seeds: the env (its Observation in info, wheel actions) and
    ``nomj eval``'s runner give the same terminations and times."""
    import gymnasium as gym

    from nomj.controllers.registry import resolve

    env = gym.make("nomj.envs:nomj/Delivery-v4", max_time=40.0)
    for seed in range(10):
        ctrl = resolve(EXAMPLE).build()
        obs, info = env.reset(seed=seed)
        ctrl.reset(info["task_info"])
        done = False
        while not done:
            obs, _, term, trunc, info = env.step(ctrl.act(info["observation"]).wheel_speeds)
            done = term or trunc
        ep = run(EpisodeSpec(controller=EXAMPLE, seed=seed, max_time=40.0, video=False), write=False, progress=False)
        got = info["episode"]
        assert (got["termination"], got["sim_time_s"]) == (ep.metrics["termination"], ep.metrics["sim_time_s"]), seed
        assert got["path_length_m"] == pytest.approx(ep.metrics["path_length_m"], rel=1e-9)


def test_env_time_limit_is_that_of_nomj_eval(monkeypatch):
    import gymnasium as gym

    import nomj.eval.episode.limits as limits

    monkeypatch.setattr(limits, "reference_time", lambda spec, task, solver=None: 70.0)
    monkeypatch.setenv("NOMJ_CACHE", "/nonexistent/nomj-cache")  # no cache entry: the NLP's T* (stubbed)
    env = gym.make("nomj.envs:nomj/Delivery-v4")
    env.reset(seed=2)
    assert env.unwrapped.max_time == pytest.approx(1.5 * 70.0 + 20.0)
    env = gym.make("nomj.envs:nomj/Delivery-v4", max_time=95.0)
    env.reset(seed=2)
    assert env.unwrapped.max_time == 95.0 and env.spec.max_episode_steps is None


def test_the_example_is_a_plain_public_api_user():
    text = Path(EXAMPLE.split(":")[0]).read_text()
    imports = [ln for ln in textwrap.dedent(text).splitlines() if ln.startswith(("import ", "from "))]
    assert all(
        ln.startswith(("from nomj.api", "from nomj.problems.paths", "import math", "import numpy", "from __future__"))
        for ln in imports
    ), imports
    assert dataclasses.is_dataclass(TaskInfo)


def test_a_users_planner_runs_inside_nomjs_mpc(monkeypatch):
    """nomj.api.mpc wraps any planner (task view -> Plan) in nomj's receding-horizon loop and tracker."""
    import nomj.eval.episode.runner as episodes
    from nomj.api import Planner, mpc
    from nomj.plan import Plan
    from nomj.problems import make
    from nomj.problems.dynamics import UNICYCLE

    calls = []

    def straight(task, warm_start=None):  # a user's planner: drive at the target, 60 steps over T = 2
        calls.append(task)
        x0, target = np.asarray(task.x0, float), np.asarray(task.target, float)
        heading = math.atan2(*(target[1::-1] - x0[1::-1]))
        u = np.zeros((60, 2))
        u[:3, 0] = (heading - x0[2]) / (3 * 2.0 / 60)
        u[:10, 1], u[-10:, 1] = 1.0, -1.0
        return Plan(controls=u, states=UNICYCLE.rollout_numpy(x0, u, 2.0 / 60), horizon=2.0, source="mine")

    assert isinstance(straight, Planner)
    ctrl = mpc(straight, make("delivery-robot-v4"), replan_every=0.04)
    monkeypatch.setattr(episodes, "make_controller", lambda spec, units, planners=None: ctrl)
    ep = run(EpisodeSpec(seed=3, max_time=6.0, video=False), write=False, progress=False)
    assert ep.metrics["replans"] >= 7 and len(calls) == ep.metrics["replans"] and ep.metrics["path_length_m"] > 0.1
    assert all(t.bumps == () or len(t.bumps) <= 2 for t in calls)  # sensed pedestrians only


def test_a_docstring_edit_keeps_the_identity_a_code_edit_changes_it(tmp_path, monkeypatch):
    import sys

    monkeypatch.chdir(tmp_path)
    code = 'class C:\n    """{doc}"""\n\n    def reset(self, i):  # {comment}\n        return {ret}\n\n    def act(self, o):\n        pass\n'
    versions = []
    for i, (doc, comment, ret) in enumerate((("one", "a", 1), ("two", "b", 1), ("two", "b", 2))):
        (tmp_path / f"v{i}.py").write_text(code.format(doc=doc, comment=comment, ret=ret))
        versions.append(resolve(f"v{i}.py:C").version)
        assert f"v{i}" not in sys.modules
    assert versions[0] == versions[1] != versions[2]


def test_a_rows_key_holds_the_operators_it_plans_with():
    import json as _json

    from nomj.checkpoint_arrays import shipped_checkpoint
    from nomj.eval.sweeps.runner import operator_hashes

    hashes = operator_hashes(EpisodeSpec())  # NO-MPC: the v4 operator and its companion v3
    for fam in ("delivery-robot-v4", "delivery-robot-v3"):
        side = shipped_checkpoint(fam).with_suffix(".pt.json")
        assert hashes[fam] == _json.loads(side.read_text())["weights_sha256"]
    assert operator_hashes(EpisodeSpec(controller="nlp-mpc")) == {}
    assert operator_hashes(EpisodeSpec(controller="route-pursuit")) == {}
    # one that plans with an operator of its own (no planner of the episode's): its checkpoint too
    nav = operator_hashes(EpisodeSpec(controller="nav-no-mpc"))
    side = shipped_checkpoint("nav-v1").with_suffix(".pt.json")
    assert nav == {"nav-v1": _json.loads(side.read_text())["weights_sha256"]}
    assert operator_hashes(EpisodeSpec(controller="nav-nlp-mpc")) == {}


def _versions_with_module_edited(module: str, refs, tmp_path, monkeypatch) -> dict:
    """The versions of the controllers ``refs`` while ``module``'s file has one more line of code (the
    registry finds modules by ``importlib.util.find_spec``; its caches cleared before and after)."""
    import importlib.util
    import shutil

    from nomj.controllers import registry

    real = importlib.util.find_spec
    edited = tmp_path / (module.rsplit(".", 1)[-1] + ".py")
    shutil.copy(real(module).origin, edited)
    edited.write_text(edited.read_text() + "\nEDITED = 1\n")

    class Spec:
        def __init__(self, origin):
            self.origin = origin

    def find_spec(name, *a, **k):
        return Spec(str(edited)) if name == module else real(name, *a, **k)

    monkeypatch.setattr(registry.importlib.util, "find_spec", find_spec)
    registry._user_version.cache_clear()
    registry._builtin_version.cache_clear()
    try:
        return {n: registry.resolve(n).version for n in refs}
    finally:
        monkeypatch.undo()
        registry._user_version.cache_clear()
        registry._builtin_version.cache_clear()


def test_a_builtin_that_plans_is_versioned_by_its_planner_modules_too(tmp_path, monkeypatch):
    """A change in how nomj's planners compute plans (the fast paths) changes rows: it must change the
    identity of every builtin that plans with them, and of no other."""

    from nomj.controllers import registry

    versions = {n: registry.resolve(n).version for n in ("no-mpc", "nlp-mpc", "route-pursuit")}
    after = _versions_with_module_edited("nomj.fastcost", versions, tmp_path, monkeypatch)
    assert after["no-mpc"] != versions["no-mpc"] and after["nlp-mpc"] != versions["nlp-mpc"]
    assert after["route-pursuit"] == versions["route-pursuit"]  # plans without nomj's planners
    assert {n: registry.resolve(n).version for n in versions} == versions


def test_a_user_controller_on_the_door_is_versioned_by_the_navigation_mpc_too(tmp_path, monkeypatch):
    """A user's controller built on ``nav_mpc`` drives nomj's navigation MPC: a change in that MPC
    (controllers/nav.py) changes its identity, as it does a builtin's; one that imports no nomj does not."""

    from nomj.controllers import registry

    monkeypatch.chdir(tmp_path)
    (tmp_path / "alone.py").write_text("def make():\n    return None\n")
    (tmp_path / "door.py").write_text("from nomj.api import nav_mpc\n\ndef make():\n    return nav_mpc(None)\n")
    before = {n: registry.resolve(n).version for n in ("alone.py:make", "door.py:make", "route-pursuit")}
    assert before["alone.py:make"] == registry._source_hash(registry._import_attr("alone.py:make"))
    assert before["door.py:make"] != registry._source_hash(registry._import_attr("door.py:make"))
    after = _versions_with_module_edited("nomj.controllers.nav", before, tmp_path, monkeypatch)
    assert after["door.py:make"] != before["door.py:make"]
    assert after["alone.py:make"] == before["alone.py:make"] and after["route-pursuit"] == before["route-pursuit"]


def test_a_row_key_holds_the_worlds_code(tmp_path, monkeypatch):
    """A change in the code that decides an episode besides the controller (here nomj/units.py)
    changes every row's key; a docstring does not."""
    import importlib.util
    import shutil

    from nomj.eval.episode.spec import EpisodeSpec
    from nomj.eval.sweeps import runner as sweep

    real = importlib.util.find_spec
    spec = EpisodeSpec(controller="route-pursuit")
    before = sweep.spec_key(spec)
    edited = tmp_path / "units.py"
    shutil.copy(real("nomj.units").origin, edited)

    class Spec:
        origin, submodule_search_locations = str(edited), None

    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a, **k: Spec() if name == "nomj.units" else real(name, *a, **k)
    )
    keys = {}
    try:
        for label, text in (("doc", '"""another docstring"""\n'), ("code", "EDITED = 1\n")):
            edited.write_text(text + real("nomj.units").loader.get_source("nomj.units").split('"""', 2)[2])
            sweep.world_digest.cache_clear()
            keys[label] = sweep.spec_key(spec)
    finally:
        monkeypatch.undo()
        sweep.world_digest.cache_clear()
    assert keys["doc"] == before and keys["code"] != before
    assert sweep.spec_key(spec) == before
