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
    from nomj.eval.sweeps import runner

    assert runner.TIMING_FIELDS == metrics.TIMING_FIELDS
    assert runner.SAFETY_FIELDS == metrics.SAFETY_FIELDS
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
