"""Every (episode family, controller) pair the spec admits runs; every other is refused with exit 2.

The pairs are read from the registries (the families ``nomj episode --family`` accepts, every
controller of :func:`nomj.controllers.registry.names` and the example of ``examples/``), so a
family or controller added later is walked too (dm_control's ``suite_test.py`` does the same over
its domains and tasks). An admitted pair runs a short episode and must: not fault, write strict
JSON (no NaN or Infinity), keep its records' time non-decreasing, and give the same records from
the same seed twice.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from nomj.cli import main as cli_main
from nomj.controllers.registry import names
from nomj.eval.episode.runner import run
from nomj.eval.episode.spec import EpisodeSpec
from nomj.problems.registry import episode_families

EXAMPLE = str(Path(__file__).resolve().parents[1] / "examples" / "pursuit.py") + ":PursuitController"
FAMILIES = sorted(episode_families())
CONTROLLERS = [*names(), EXAMPLE]
#: simulated seconds per episode: long enough for a plan, a few replans and a detection or two
SECONDS = 2.0


def _admitted(family, controller):
    try:
        return EpisodeSpec(family=family, controller=controller, seed=0, max_time=SECONDS, video=False), None
    except ValueError as exc:
        return None, str(exc)


def _strict(path: Path):
    def refuse(name):
        raise AssertionError(f"{path}: non-strict JSON constant {name}")

    text = path.read_text()
    if path.suffix == ".jsonl":
        return [json.loads(line, parse_constant=refuse) for line in text.splitlines()]
    return json.loads(text, parse_constant=refuse)


def _comparable(records):
    """Records without the fields that time this machine (a plan's ``wall_s``, a step's ``act_s``)."""
    return [{k: v for k, v in r.items() if k not in ("wall_s", "act_s")} for r in records]


def test_the_walk_covers_every_family_and_controller():
    from nomj.problems import FAMILIES as REGISTERED

    assert {"unicycle-v1", "delivery-onpath-v2", "maze5-v3"} <= set(FAMILIES) <= set(REGISTERED)
    assert {"open-loop", "no-mpc", "no-mpc+nlp", "nlp-mpc"} <= set(CONTROLLERS)
    admitted = [(f, c) for f in FAMILIES for c in CONTROLLERS if _admitted(f, c)[0] is not None]
    assert len(admitted) >= 25 and len(admitted) < len(FAMILIES) * len(CONTROLLERS)  # some pairs are refused
    assert ("unicycle-v1", "open-loop") in admitted and ("unicycle-v1", EXAMPLE) in admitted


#: the controllers with an NLP in the loop build casadi problems (up to 30 s for a 9x9 maze): their
#: pairs run with the heavy tests (``pytest -m slow``; CI runs both)
_NLP = ("nlp-mpc", "no-mpc+nlp")


@pytest.mark.parametrize("family", FAMILIES)
@pytest.mark.parametrize(
    "controller",
    [pytest.param(c, marks=pytest.mark.slow) if c in _NLP else c for c in CONTROLLERS],
    ids=lambda c: c.rsplit("/", 1)[-1],
)
def test_every_pair_runs_or_is_refused(family, controller, tmp_path):
    spec, why = _admitted(family, controller)
    if spec is None:  # the CLI refuses it with one line and exit 2, before any work
        code = cli_main(
            [
                "episode",
                "--family",
                family,
                "--controller",
                controller,
                "--no-video",
                "--quiet",
                "--runs",
                str(tmp_path),
            ]
        )
        assert code == 2 and not any(tmp_path.iterdir()), why
        return
    first = run(spec, out_root=tmp_path / "a", progress=False)
    second = run(spec, out_root=tmp_path / "b", progress=False)
    m = first.metrics
    assert m["termination"] != "fault", m["fault"]
    for name in ("metrics.json", "config.json", "episode.jsonl"):
        _strict(first.run_dir / name)
    records = _strict(first.run_dir / "episode.jsonl")
    times = [r["t"] for r in records if r["type"] == "step"]
    assert len(times) >= 2 and all(b >= a for a, b in zip(times, times[1:]))
    assert times[-1] <= SECONDS + spec.control_dt + 1e-9 and all(math.isfinite(t) for t in times)
    assert _comparable(records) == _comparable(_strict(second.run_dir / "episode.jsonl"))


def test_the_unicycle_floor_holds_the_papers_optima_and_the_camera_frames_it():
    import math

    import mujoco
    import numpy as np

    from nomj.eval.episode.spec import sample_task
    from nomj.sim.scene import build_scene

    _, task = sample_task(EpisodeSpec(family="unicycle-v1", controller="open-loop", seed=0))
    scene = build_scene(task)
    m = scene.model
    floor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    half = float(m.geom_size[floor, 0])
    lo, hi = scene.arena
    assert lo < 0 and hi > 10.3  # IPOPT's optimum of seed 0 reaches x = 1.03 (10.3 m)
    cam = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, "top")
    seen = float(m.cam_pos[cam, 2]) * math.tan(math.radians(float(m.cam_fovy[cam]) / 2))
    assert seen >= half and np.allclose(m.cam_pos[cam, :2], m.geom_pos[floor, :2])
