"""Input nomj did not write, or wrote for another purpose: each is refused in one line naming the file
or field (exit 2) before any work, or handled by one rule, never a traceback or a silently wrong board."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from nomj.cli import main

#: a short time limit: no reference NLP is solved, an episode takes a second or two
FAST = ["--episodes", "1", "--workers", "0", "--max-time", "5", "--quiet"]


def _axes():
    from nomj.eval.stress import AXES

    return {name: axis.nominal for name, axis in AXES.items()}


def _row(key, controller="route-pursuit", seed=6000, **kw) -> dict:
    """A finished row as a sweep writes it (the fields the report and the board read)."""
    row = {
        "key": key,
        "setting": "nominal",
        "controller": controller,
        "seed": seed,
        "family": "delivery-onpath-v2",
        "sensing": "radius",
        "axes": _axes(),
        "success": True,
        "termination": "goal",
        "collision_with": "",
        "fault": "",
        "score": 0.5,
        "time_to_goal_s": 20.0,
        "path_length_m": 10.0,
        "gap_max_m": 0.1,
    }
    row.update(kw)
    return row


def _sweep(folder: Path, rows, meta=None, raw_lines=()) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    lines = [json.dumps(r) for r in rows] + list(raw_lines)
    (folder / "rows.jsonl").write_text("".join(line + "\n" for line in lines))
    (folder / "sweep.json").write_text(json.dumps(meta or {"command": "eval delivery", "base": {}}))
    return folder


def _error(capsys) -> str:
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return err


# ---- 4: calibration files ------------------------------------------------------------------------
def _calibration(tmp_path, change) -> Path:
    from nomj import compute

    data = compute.load()
    change(data)
    path = tmp_path / "cal.json"
    path.write_text(json.dumps(data))
    return path


def _set(name, field, value):
    def change(data):
        data["controllers"][name][field] = value

    return change


@pytest.mark.parametrize(
    "change, field",
    [
        (_set("route-pursuit", "per_unit_s", {"route_searches": -0.5}), "per_unit_s.route_searches"),
        (_set("route-pursuit", "intercept_s", "0.001"), "intercept_s"),
        (_set("route-pursuit", "intercept_s", math.nan), "intercept_s"),
        (_set("route-pursuit", "replan_s", -1e-3), "replan_s"),
        (_set("route-pursuit", "per_unit_s", [1.0]), "per_unit_s"),
        (lambda data: data.update(controllers=[]), "controllers"),
    ],
)
def test_a_calibration_with_a_bad_model_is_refused_naming_file_and_field(tmp_path, capsys, change, field):
    import dataclasses

    from nomj.eval.episodes import EpisodeSpec

    path = _calibration(tmp_path, change)
    assert main(["compute", "show", str(path)]) == 2
    err = _error(capsys)
    assert str(path) in err and field in err
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        dataclasses.replace(
            EpisodeSpec(video=False), controller="route-pursuit", compute="modelled", compute_calibration=str(path)
        )


@pytest.mark.parametrize("content", [b"", b"\x00\xff\xfe binary", b"[1, 2]", b'"text"', b"{not json"])
def test_a_calibration_that_is_not_one_is_refused_naming_the_file(tmp_path, capsys, content):
    path = tmp_path / "cal.json"
    path.write_bytes(content)
    assert main(["compute", "show", str(path)]) == 2
    assert f"{path}:" in _error(capsys)


def test_compute_show_prints_every_term_of_a_model(tmp_path, capsys):
    path = _calibration(tmp_path, _set("route-pursuit", "per_unit_s", {"route_searches": 0.0, "route_checks": 2e-6}))
    assert main(["compute", "show", str(path)]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith("| route-pursuit |"))
    assert "µs/route_searches" in line and "µs/route_checks" in line


# ---- 7: a layout margin the generator cannot honour ----------------------------------------------
def test_a_layout_margin_the_floor_plans_cannot_honour_is_refused(tmp_path, capsys):
    assert main(["dataset", "delivery-office-v1", "--set", "layout_margin=0.5", "--n", "1"] + [
        "--out", str(tmp_path / "d.npz"), "--no-progress"
    ]) == 2  # fmt: skip
    assert "layout_margin" in _error(capsys)
    assert not (tmp_path / "d.npz").exists()
    from nomj.problems import make
    from nomj.problems.floorplan import FloorPlanConfig, largest_margin

    bound = largest_margin()
    assert 0 < bound <= FloorPlanConfig().clearance
    with pytest.raises(ValueError, match="layout_margin"):
        make("delivery-office-v1", layout_margin=bound)
    # just inside the bound, no task's start or target lies in the grown walls
    problem = make("delivery-office-v1", layout_margin=0.999 * bound)
    for task in problem.sample_tasks(64, seed=3):
        for point in (task.x0[:2], task.target[:2]):
            assert not any(w.x_left < point[0] < w.x_right and w.y_bottom < point[1] < w.y_top for w in task.walls), (
                point
            )
