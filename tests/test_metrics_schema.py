"""One row schema (nomj.metrics): the rows, the timing and safety lists, the summaries and
docs/metrics.md's table all derive from it."""

from __future__ import annotations

import dataclasses
import importlib.util
from pathlib import Path

import pytest

from nomj import metrics

ROOT = Path(__file__).resolve().parents[1]


def test_the_docs_row_table_is_the_schema():
    text = (ROOT / "docs" / "metrics.md").read_text()
    table = text.split("<!-- row-fields: begin -->\n")[1].split("\n<!-- row-fields: end -->")[0]
    assert table == metrics.markdown_table()


def test_every_field_is_declared_once_with_an_aggregate_it_knows():
    names = [f.name for f in metrics.ROW_FIELDS]
    assert len(names) == len(set(names))
    assert all(f.aggregate in (None, *metrics.AGGREGATES) for f in metrics.ROW_FIELDS)
    assert all(f.doc and "|" not in f.doc for f in metrics.ROW_FIELDS)
    with pytest.raises(ValueError, match="aggregate"):
        metrics.Field("x", "", "average", "doc")


def test_timing_and_safety_fields_derive_from_the_schema():

    assert set(metrics.TIMING_FIELDS) == {
        "wall_time_s",
        "real_time_factor",
        "replan_ms_p50",
        "replan_ms_p99",
        "step_ms_p50",
        "step_ms_p99",
        "delay_ms_p50",
        "delay_ms_p99",
    }
    spec = importlib.util.spec_from_file_location("rows_oracle", ROOT / "tools" / "rows_oracle.py")
    oracle = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(oracle)
    assert set(metrics.TIMING_FIELDS) <= oracle.IGNORED


def test_aggregate_by_declaration():
    rows = [
        {"success": True, "time_to_goal_s": 10.0, "gap_max_m": 1.0, "fallbacks": 2, "interaction": True},
        {"success": True, "time_to_goal_s": 20.0, "gap_max_m": None, "fallbacks": None, "interaction": False},
        {"success": False, "time_to_goal_s": None, "gap_max_m": 3.0, "interaction": None},
    ]
    assert metrics.aggregate("time_to_goal_s", rows) == 15.0  # mean over successes
    assert metrics.aggregate("gap_max_m", rows) == 2.0  # median over rows that have one
    assert metrics.aggregate("fallbacks", rows) == 2 and metrics.aggregate("fallbacks", []) == 0
    assert metrics.aggregate("interaction", rows) == 0.5  # share of the rows that have a value
    assert metrics.aggregate("success", rows) == pytest.approx(2 / 3)
    assert metrics.aggregate("replan_ms_p99", rows) is None
    with pytest.raises(ValueError):
        metrics.aggregate("seed", rows)


def test_a_row_is_the_schema_in_its_order_and_its_episode_fields_are_the_episodes_metrics():
    from nomj.eval.episode.runner import run
    from nomj.eval.episode.spec import EpisodeSpec
    from nomj.eval.sweeps.runner import episode_row, fault_row

    spec = EpisodeSpec(seed=3, max_time=2.0, video=False)
    payload = {"spec": dataclasses.asdict(spec), "labels": {"setting": "nominal"}, "key": "k"}
    row = episode_row(payload)
    head = [f.name for f in metrics.HEAD_FIELDS if f.name in row]
    assert list(row) == head + [f.name for f in metrics.EPISODE_FIELDS]
    assert set(fault_row(payload, "boom")) <= set(metrics.FIELDS)
    m = run(spec, write=False, progress=False).metrics
    for f in metrics.EPISODE_FIELDS:
        if f.source == "episode" and f.name != "plan_wall_crossings":  # mazes only
            assert f.name in m, f.name


def _rows():
    base = {f.name: None for f in metrics.EPISODE_FIELDS}
    ok = {
        **base,
        "controller": "c",
        "setting": "s",
        "seed": 1,
        "success": True,
        "termination": "goal",
        "collision_with": "",
    }
    ok.update(time_to_goal_s=10.0, path_length_m=12.0, score=0.8, gap_max_m=0.1, gap_final_m=0.2, interaction=True)
    ok.update(min_clearance_m=0.3, closest_pedestrian_m=0.4, real_time_factor=50.0, replan_ms_p50=1.0, step_ms_p50=0.5)
    hit = {**base, "controller": "c", "setting": "s", "seed": 2, "success": False, "termination": "collision"}
    hit.update(collision_with="ped_0", score=0.0, gap_max_m=0.3, interaction=False, real_time_factor=40.0)
    lost = {**base, "controller": "c", "setting": "s", "seed": 3, "success": False, "termination": "fault"}
    return [ok, hit, lost]


def test_summary_names_follow_one_rule():
    assert metrics.summary_name("success") == "success"  # a rate keeps its name
    assert metrics.summary_name("score") == "score"  # a mean keeps its name
    assert metrics.summary_name("fallbacks") == "fallbacks"  # a sum keeps its name
    assert metrics.summary_name("gap_max_m") == "median_gap_max_m"  # a median is its prefix
    assert metrics.summary_name("gap_max_m", "mean") == "gap_max_m"
    assert metrics.summary_name("replan_ms_p50") == "replan_ms_p50"  # the name says its percentile
    assert metrics.summary_name("step_ms_p99") == "step_ms_p99"
    assert metrics.ci_name("success") == "success_ci"
    with pytest.raises(ValueError):
        metrics.summary_name("seed")
    rows = _rows()
    assert metrics.summary(rows, ("gap_max_m",)) == {"median_gap_max_m": pytest.approx(0.2)}
    assert metrics.ending_counts(rows) == {
        "collisions_wall": 0,
        "collisions_pedestrian": 1,
        "collisions_walker_fault": 0,
        "left_arena": 0,
        "timeouts": 0,
        "faults": 1,
    }


def test_the_four_summaries_use_one_vocabulary():
    """The delivery, maze, board and report summaries name each quantity as the vocabulary does:
    every key one of them shares with the vocabulary, or that names a row field, is the vocabulary's
    key of it, and no two summaries name one field differently."""
    from nomj.eval.board.leaderboard import summarize as board
    from nomj.eval.board.report import level_stats
    from nomj.eval.sweeps.eval_delivery import summarize as delivery
    from nomj.eval.sweeps.eval_maze import summarize as maze

    rows = _rows()
    vocab = metrics.vocabulary()
    summaries = {"delivery": delivery(rows), "maze": maze(rows), "board": board(rows), "report": level_stats(rows)}
    renamed = {f"{s}_{f.name}": f.name for f in metrics.ROW_FIELDS for s in ("mean", "median", "p99", "sum", "rate")}
    own = ("interactions", "success_with_interaction", "episodes_with_crossing_plans")  # one summary's own
    named = {}  # row field -> {summary key}
    for which, s in summaries.items():
        assert s["episodes"] == 3, which
        for key in s:
            if key.endswith("_ci"):  # an interval is named after its value's key
                assert key.removesuffix("_ci") in s, (which, key)
                continue
            field = renamed.get(key, key)
            if field in metrics.FIELDS and metrics.FIELDS[field].aggregate is not None:
                if (which, key) == ("report", "gap_max_m"):  # the report's mean of the gap (not its median)
                    assert key == metrics.summary_name("gap_max_m", "mean")
                    continue
                assert key == metrics.summary_name(field), (which, key)
                named.setdefault(field, set()).add(key)
            else:
                assert key in vocab or key in own, (which, key)
        assert not {"success_rate", "wall_collisions", "mean_score", "collision_rate"} & set(s), which
    assert all(len(keys) == 1 for keys in named.values()), named
    for which, s in summaries.items():
        assert s["success"] == pytest.approx(1 / 3) and s["faults"] == 1, which
        if "collisions_pedestrian" in s:
            assert s["collisions_pedestrian"] == 1 and s["collisions_wall"] == 0, which
    shared = set.intersection(*(set(s) for s in summaries.values()))
    assert {"episodes", "success", "faults", "timeouts"} <= shared
    assert summaries["board"]["median_closest_pedestrian_m"] == pytest.approx(0.4)
    assert summaries["delivery"]["score"] == summaries["board"]["score"] == summaries["report"]["score"]
