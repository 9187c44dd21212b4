"""Input nomj did not write, or wrote for another purpose: each is refused in one line naming the file
or field (exit 2) before any work, or handled by one rule, never a traceback or a silently wrong board."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import pytest

from nomj.cli import main

#: a short time limit: no reference NLP is solved, an episode takes a second or two
FAST = ["--episodes", "1", "--workers", "0", "--max-time", "5", "--quiet"]


def _axes():
    from nomj.eval.sweeps.stress import AXES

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


def _live(row: dict, suite: str = "static-v1") -> dict:
    """``row`` with the spec of its suite, controller and seed and that spec's current key (the board
    keeps a row only while its key is its spec's)."""
    from nomj.eval.board.suites import get
    from nomj.eval.episode.spec import EpisodeSpec
    from nomj.eval.sweeps.runner import spec_key

    spec = get(suite).spec(EpisodeSpec(video=False), controller=row["controller"], seed=row["seed"])
    return {
        **row,
        "spec": spec.to_dict() if hasattr(spec, "to_dict") else dataclasses.asdict(spec),
        "key": spec_key(spec, row.get("suite_digest")),
    }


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


# ---- 1: a board keeps its split -----------------------------------------------------------------
def test_a_board_folder_refuses_rows_of_another_split(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "board"
    run = ["suite", "run", "static-v1", "--controllers", "route-pursuit", *FAST, "--out", str(out)]
    assert main(run) == 0
    before = (out / "rows.jsonl").read_text()
    capsys.readouterr()
    assert main([*run, "--split", "selection"]) == 2
    err = _error(capsys)
    assert "split" in err and "test" in err and str(out) in err
    assert (out / "rows.jsonl").read_text() == before  # nothing of the other split was run or written


def test_the_board_shows_only_its_own_splits_rows(tmp_path):
    """A folder that holds two splits already (written before the refusal): the board takes its own."""
    from nomj.eval.board.leaderboard import board_rows
    from nomj.eval.board.suites import get
    from nomj.eval.episode.spec import resolve_controller

    head = {
        "setting": "static-v1",
        "suite_digest": get("static-v1").digest(),
        "controller_identity": resolve_controller("route-pursuit").identity(),
    }
    rows = [_live(_row("a", split="test", **head)), _live(_row("b", seed=4000, split="selection", **head))]
    _sweep(tmp_path, rows)
    assert [r["seed"] for r in board_rows(tmp_path, ["route-pursuit"], ["static-v1"], split="selection")] == [4000]


def test_the_board_keeps_a_row_only_while_its_key_is_its_specs(tmp_path, monkeypatch):
    """Rows of another world's code (or another calibration, other weights) under a controller
    identity that is still current: not on the board, as a resumed run would not keep them. Until
    2026-12-24 they were, and a change of the world's code pooled two worlds' rows."""
    from nomj.eval.board.leaderboard import board_rows
    from nomj.eval.board.suites import get
    from nomj.eval.episode.spec import resolve_controller
    from nomj.eval.sweeps import runner

    head = {
        "setting": "static-v1",
        "suite_digest": get("static-v1").digest(),
        "controller_identity": resolve_controller("route-pursuit").identity(),
    }
    now = _live(_row("x", **head))
    stale = {**_live(_row("y", seed=6001, **head)), "key": "0" * 20}  # its spec's key under other code
    _sweep(tmp_path, [now, stale])
    assert [r["seed"] for r in board_rows(tmp_path, ["route-pursuit"], ["static-v1"])] == [6000]
    runner.world_digest.cache_clear()
    monkeypatch.setattr(runner, "world_digest", lambda: "another world")
    assert board_rows(tmp_path, ["route-pursuit"], ["static-v1"]) == []


# ---- 2: one rule for a key's rows; null scores; the report's own title ---------------------------
def test_the_report_counts_a_key_once_the_last_row_winning(tmp_path):
    from nomj.eval.board.report import build

    rows = [_row("k", success=False, termination="timeout", score=0.0), _row("k")]
    info = build(_sweep(tmp_path / "s", rows))
    md = info["markdown"].read_text()
    assert "| nominal | route-pursuit | 1 | 100 % " in md


def test_a_null_score_is_missing_in_the_report_and_on_the_board(tmp_path):
    from nomj.eval.board.leaderboard import summarize
    from nomj.eval.board.report import build

    info = build(_sweep(tmp_path / "s", [_row("k", score=None)]))
    md = info["markdown"].read_text()
    assert "nan" not in md and "| nominal | route-pursuit | 1 | 100 % " in md
    # excluded from the mean, as the report does: not counted as a 0
    assert summarize([_row("a", score=1.0), _row("b", score=None)])["score"] == pytest.approx(1.0)
    assert summarize([_row("b", score=None)])["score"] is None


def test_the_reports_title_and_family_come_from_its_rows(tmp_path):
    from nomj.eval.board.report import build
    from nomj.eval.board.suites import get

    rows = [_row("m", setting="maze-v1", suite_digest=get("maze-v1").digest(), family="maze5-v3", sensing="full")]
    meta = {"command": "leaderboard", "base": {"family": "delivery-onpath-v2", "sensing": "radius"}}
    md = build(_sweep(tmp_path / "s", rows, meta))["markdown"].read_text()
    title = md.splitlines()[0]
    assert "maze-v1" in title and "stress" not in title
    assert "maze5-v3" in md and "delivery-onpath-v2" not in md


# ---- 3: rows nomj did not write ------------------------------------------------------------------
@pytest.mark.parametrize(
    "field, value",
    [
        ("controller", 42),
        ("seed", "abc"),
        ("axes", {}),
        ("setting", ["x"]),
        ("layout", {"dispersion": 1.0}),
        ("collision_with", None),
        ("step_ms_p99", "fast"),
    ],
)
def test_the_report_refuses_a_malformed_row_naming_file_line_and_field(tmp_path, capsys, field, value):
    bad = _row("b", **{field: value})
    if field == "collision_with":
        bad.update(success=False, termination="collision", score=0.0)
    folder = _sweep(tmp_path / "s", [_row("a"), bad])
    assert main(["report", str(folder), "--quiet"]) == 2
    err = _error(capsys)
    assert f"rows.jsonl:2: {field}" in err


def test_the_board_reads_rows_with_the_same_check(tmp_path):
    """The board reads no axes: a row of an older nomj (before an axis existed) stays on it."""
    from nomj.eval.board.leaderboard import board_rows
    from nomj.eval.board.suites import get
    from nomj.eval.episode.spec import resolve_controller

    _sweep(tmp_path, [_row("a", controller=42)])
    with pytest.raises(ValueError, match=r"rows.jsonl:1: controller"):
        board_rows(tmp_path, ["route-pursuit"], ["static-v1"])
    older = {k: v for k, v in _axes().items() if k != "attention"}
    head = {"setting": "static-v1", "suite_digest": get("static-v1").digest()}
    _sweep(
        tmp_path,
        [_live(_row("a", axes=older, controller_identity=resolve_controller("route-pursuit").identity(), **head))],
    )
    assert len(board_rows(tmp_path, ["route-pursuit"], ["static-v1"])) == 1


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

    from nomj.eval.episode.spec import EpisodeSpec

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


def test_calibrate_checks_its_output_and_suites_before_any_episode(tmp_path, monkeypatch, capsys):
    import nomj.eval.board.calibrate as eval_compute

    ran = []
    monkeypatch.setattr(eval_compute, "calibrate", lambda *a, **k: ran.append(1) or {"path": ""})
    blocker = tmp_path / "file"
    blocker.write_text("")
    run = ["compute", "calibrate", "--controllers", "route-pursuit", "--episodes", "1", "--quiet"]
    assert main([*run, "--out", str(blocker / "x.json")]) == 2
    assert "out: " in _error(capsys) and not ran
    monkeypatch.undo()  # calibrate itself refuses an empty list, before its first episode
    assert main([*run, "--suites", ",", "--out", str(tmp_path / "c.json")]) == 2
    assert "suites: empty list" in _error(capsys)
    assert main(["compute", "calibrate", "--controllers", ",", "--out", str(tmp_path / "c.json")]) == 2
    assert "controllers: empty list" in _error(capsys)
    assert not (tmp_path / "c.json").exists()


# ---- 5: the leaderboard's suites -----------------------------------------------------------------
@pytest.mark.parametrize("suites", ["", ",", " , "])
def test_an_empty_suite_list_is_an_error(tmp_path, monkeypatch, capsys, suites):
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "lb"
    args = ["leaderboard", "--suites", suites, "--controllers", "route-pursuit", "--out", str(out), *FAST]
    assert main(args) == 2
    assert "suites: empty list" in _error(capsys)
    assert not (out / "rows.jsonl").exists()


def test_the_default_suites_are_the_documented_ones():
    from nomj.eval.board.suites import DEFAULT_SUITES

    doc = (Path(__file__).resolve().parents[1] / "docs" / "commands.md").read_text()
    line = next(x for x in doc.splitlines() if x.startswith("| `nomj leaderboard"))
    listed = line.split("default: ", 1)[1].split(")", 1)[0].split(";", 1)[0]
    assert ", ".join(f"`{s}`" for s in DEFAULT_SUITES) == listed


# ---- 6: controllers resolved before any episode --------------------------------------------------
@pytest.mark.parametrize("refs", ["nope", "nope,route-pursuit", "route-pursuit,nope"])
def test_an_unknown_controller_on_a_board_is_refused_before_any_episode(tmp_path, monkeypatch, capsys, refs):
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "b"
    assert main(["suite", "run", "static-v1", "--controllers", refs, *FAST, "--out", str(out)]) == 2
    err = _error(capsys)
    assert "controller: unknown controller 'nope'; registered: " in err and "route-pursuit" in err
    assert not (out / "rows.jsonl").exists()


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


# ---- 8: a board of faults only -------------------------------------------------------------------
BOOM = '''
class Boom:
    """A controller whose every act call raises."""

    tasks = ("delivery",)

    def reset(self, info):
        pass

    def act(self, observation):
        raise RuntimeError("boom in act")
'''


def test_a_board_whose_every_episode_faulted_says_so_and_exits_1(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "boom.py").write_text(BOOM)
    out = tmp_path / "b"
    assert main(["suite", "run", "static-v1", "--controllers", "boom.py:Boom", *FAST, "--out", str(out)]) == 1
    captured = capsys.readouterr()
    assert "every episode of boom.py:Boom ended as a fault: controller boom.py:Boom: act at step 0" in captured.err
    assert "RuntimeError: boom in act" in captured.err
    assert len((out / "rows.jsonl").read_text().splitlines()) == 1  # the rows are written all the same
    assert "every episode of boom.py:Boom ended as a fault" in (out / "leaderboard.md").read_text()


def test_a_dead_worker_is_a_fault_on_the_board(tmp_path):
    """A lost row (its worker died) is re-run on resume; until then the board counts it as a fault."""
    from nomj.eval.board.leaderboard import board_rows, rank
    from nomj.eval.board.report import all_faults
    from nomj.eval.board.suites import get
    from nomj.eval.episode.spec import resolve_controller

    lost = _live(
        _row(
            "k",
            setting="static-v1",
            split="test",
            suite_digest=get("static-v1").digest(),
            controller_identity=resolve_controller("route-pursuit").identity(),
            success=False,
            termination="fault",
            fault="worker died (exit code 7)",
            score=0.0,
        )
    )
    _sweep(tmp_path, [lost])
    rows = board_rows(tmp_path, ["route-pursuit"], ["static-v1"])
    m = rank(rows, ["route-pursuit"], ["static-v1"])["controllers"]["route-pursuit"]["all"]
    assert m["episodes"] == 1 and m["faults"] == 1
    assert all_faults(rows) == ["every episode of route-pursuit ended as a fault: worker died (exit code 7)"]


def test_eval_whose_worker_died_on_every_episode_exits_1(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "e"
    args = ["eval", "delivery", "--controller", "route-pursuit", "--fault-injection", "kill-worker"]
    assert main([*args, "--episodes", "1", "--workers", "1", "--max-time", "5", "--quiet", "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "every episode of route-pursuit ended as a fault: worker died (exit code 7)" in err
    assert (out / "rows.jsonl").is_file() and (out / "summary.md").is_file()


def test_a_stress_sweep_of_faults_only_exits_1(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    args = ["stress", "--axes", "friction", "--controllers", "route-pursuit", "--fault-injection", "kill-worker"]
    out = tmp_path / "s"
    assert main([*args, *FAST, "--no-report", "--out", str(out)]) == 1
    assert "every episode of route-pursuit ended as a fault: " in capsys.readouterr().err
    assert len((out / "rows.jsonl").read_text().splitlines()) == 4
