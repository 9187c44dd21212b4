"""Adding a family or a controller is one registry entry: a toy family (a variant of unicycle-v1)
and a toy controller, registered by a module on PYTHONPATH that every process imports at start
(``sitecustomize``, as docs/families.md says), run through ``nomj episode`` and a sweep in this
process and in worker processes."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

TOY = textwrap.dedent(
    """
    import dataclasses

    from nomj.controllers.registry import Builtin, register as register_controller
    from nomj.problems.registry import FAMILIES, register as register_family

    base = FAMILIES["unicycle-v1"]
    register_family(
        "toy-unicycle-v1",
        dataclasses.replace(
            base,
            config=dataclasses.replace(base.config, n_bumps=1),
            summary="unicycle-v1 with one bump (a test's family)",
            planner="toy-unicycle-v1",
        ),
    )


    def build(scenario, planners, units, view):
        from nomj.controllers.baselines import DWA

        return DWA()


    register_controller(
        Builtin("toy-dwa", "DWA under another name (a test's controller)", ("unicycle",), ("none", None), "toy_entries",
                build="toy_entries:build")
    )
    """
)


@pytest.fixture
def toy_env(tmp_path):
    (tmp_path / "toy_entries.py").write_text(TOY)
    (tmp_path / "sitecustomize.py").write_text("import toy_entries  # noqa: F401\n")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(tmp_path), os.environ.get("PYTHONPATH")]))}
    return tmp_path, env


def test_register_refuses_a_taken_id_and_unknown_names():
    import dataclasses

    from nomj.controllers.registry import BUILTINS, ControllerError
    from nomj.controllers.registry import register as register_controller
    from nomj.problems.registry import FAMILIES, register

    with pytest.raises(ValueError, match="registered already"):
        register("unicycle-v1", dataclasses.replace(FAMILIES["unicycle-v1"], summary="other"))
    with pytest.raises(ValueError, match="planner"):
        register("toy-x-v1", dataclasses.replace(FAMILIES["unicycle-v1"], planner="nope-v1"))
    with pytest.raises(ValueError, match="versioned"):
        register("toy", FAMILIES["unicycle-v1"])
    with pytest.raises(ControllerError, match="registered already"):
        register_controller(dataclasses.replace(BUILTINS["dwa"], description="other"))


def test_a_toy_family_and_controller_run_as_episode_and_sweep(toy_env):
    tmp, env = toy_env
    out = subprocess.run(
        [str(Path(sys.executable).parent / "nomj"), "episode", "--family", "toy-unicycle-v1", "--controller", "toy-dwa",
         "--no-video", "--max-time", "3", "--seed", "1", "--runs", str(tmp / "runs")],
        env=env, capture_output=True, text=True, timeout=300, cwd=tmp,
    )  # fmt: skip
    assert out.returncode == 0, out.stdout + out.stderr
    assert "toy-dwa" in out.stdout
    script = textwrap.dedent(
        f"""
        import json
        from nomj.eval.episode.spec import EpisodeSpec, scenario_of
        from nomj.eval.sweeps.runner import Job, run_sweep
        specs = [EpisodeSpec(family="toy-unicycle-v1", controller="toy-dwa", seed=s, video=False, max_time=3.0)
                 for s in (0, 1)]
        sc = scenario_of(specs[0])
        assert sc.planner_id == "toy-unicycle-v1" and sc.family.kinds == ("unicycle",) and not sc.maze
        for workers in (0, 1):
            rows = run_sweep([Job(s) for s in specs], {str(tmp)!r} + f"/sweep{{workers}}", workers=workers,
                             progress=False)
            print(json.dumps([(r["termination"], r["family"], r["controller"]) for r in rows]))
        """
    )
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=600, cwd=tmp)
    assert out.returncode == 0, out.stdout + out.stderr
    lines = [json.loads(x) for x in out.stdout.splitlines() if x.startswith("[")]
    assert len(lines) == 2
    for rows in lines:
        assert [r[1:] for r in rows] == [["toy-unicycle-v1", "toy-dwa"]] * 2
        assert all(r[0] != "fault" for r in rows), rows
