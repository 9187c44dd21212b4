"""The docs say what the code does: lists generated from the registries agree with them, every
metric of the tables is defined, every spec field documented, the guide's code runs."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"


def test_readme_is_short_starts_with_the_two_commands_and_its_links_resolve():
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= 200
    first = re.search(r"```bash\n(.*?)```", text, re.S).group(1).strip().splitlines()
    assert len(first) == 2 and "pip install -c constraints.txt" in first[0] and "pytest" in first[1]
    for link in re.findall(r"\]\(((?:docs|examples)/[^)#]+)", text):
        assert (ROOT / link).is_file(), link
    for doc in DOCS.glob("*.md"):
        for link in re.findall(r"\]\(([^)#:]+\.(?:md|py))", doc.read_text()):
            assert (doc.parent / link).resolve().is_file(), f"{doc.name}: {link}"


def test_the_episode_families_table_is_the_registry():
    from nomj.controllers.registry import BUILTINS
    from nomj.eval.episode.spec import EpisodeSpec
    from nomj.problems.registry import FAMILIES, episode_families

    text = (DOCS / "families.md").read_text()
    table = text.split("<!-- episode-families: begin -->")[1].split("<!-- episode-families: end -->")[0]
    rows = {}
    for line in table.strip().splitlines()[2:]:
        cells = [c.strip() for c in line.strip("|").split("|")]
        rows[cells[0].strip("`")] = (cells[2].strip("`"), cells[3])
    assert set(rows) == set(episode_families())
    for family, (planner, controllers) in rows.items():
        assert planner == FAMILIES[family].planner
        admitted = []
        for c in BUILTINS:
            try:
                EpisodeSpec(family=family, controller=c)
                admitted.append(c)
            except ValueError:
                pass
        assert [c.strip() for c in controllers.split(",")] == admitted or (not admitted and "—" in controllers)


def test_every_metric_of_the_tables_and_rows_is_defined():
    from nomj.eval.sweeps.eval_delivery import markdown as delivery_md
    from nomj.eval.sweeps.eval_maze import markdown as maze_md

    metrics = (DOCS / "metrics.md").read_text()
    summary = dict.fromkeys(
        ("success", "collision", "interaction", "success_with_interaction", "median_min_clearance_m"), 0.5
    )
    summary.update(interactions=1, left_arena=0, collisions_wall=0, collisions_pedestrian=0, timeouts=0, faults=0)
    for k in ("time_to_goal_s", "path_length_m", "executed_cost", "score", "median_gap_max_m"):
        summary[k] = 1.0
    summary.update(replan_ms_p50=1.0, replan_ms_p99=2.0, median_real_time_factor=100.0)
    report = {"summary": {"x": summary}, "episodes": 1, "seed": 0, "spec": {"family": "f", "sensing": "radius"}}
    report["spec"]["sensing_radius"] = 0.15
    maze = {"family": "maze5-v3", "episodes": 1, "seed": 0, "summary": {"x": {"success": 1.0}}}
    maze["summary"]["x"].update(success_ci=(0.5, 1.0), collisions_wall=0, timeouts=0, faults=0)
    maze["summary"]["x"].update(episodes_with_crossing_plans=0, time_to_goal_s=1, median_gap_max_m=1)
    maze["summary"]["x"]["median_real_time_factor"] = 1
    for md in (delivery_md(report), maze_md(maze)):
        header = next(line for line in md.splitlines() if line.startswith("| controller"))
        for col in [c.strip() for c in header.strip("|").split("|")][1:]:
            assert f"| {col} |" in metrics or f"{col}," in metrics or f", {col}" in metrics, col
    from nomj.eval.episode.spec import EpisodeSpec
    from nomj.eval.sweeps.runner import episode_row

    spec = EpisodeSpec(seed=3, max_time=2.0, video=False)
    row = episode_row({"spec": dataclasses.asdict(spec), "labels": {"setting": "nominal"}, "key": "k"})
    for field in row:
        assert f"`{field}`" in metrics, field


def test_every_spec_field_is_documented():
    from nomj.eval.episode.spec import EpisodeSpec
    from nomj.sim.crowd import CrowdParams
    from nomj.sim.physics import Disturbances, PhysicsParams

    text = (DOCS / "spec.md").read_text()
    groups = ((EpisodeSpec, ""), (PhysicsParams, "physics."), (Disturbances, "disturbances."), (CrowdParams, "crowd."))
    for cls, prefix in groups:
        for f in dataclasses.fields(cls):
            assert f"`{prefix}{f.name}`" in text, f.name


def test_the_guides_controller_runs(tmp_path, monkeypatch):
    from nomj.eval.episode.runner import run
    from nomj.eval.episode.spec import EpisodeSpec

    code = re.findall(r"```python\n(.*?)```", (DOCS / "controllers.md").read_text(), re.S)[0]
    (tmp_path / "my_controller.py").write_text(code)
    monkeypatch.chdir(tmp_path)
    ep = run(EpisodeSpec(controller="my_controller:GoStraight(speed=0.4)", seed=3, max_time=5.0), write=False)
    assert ep.metrics["termination"] in ("timeout", "collision", "goal") and ep.metrics["path_length_m"] > 0.5


def test_every_suite_is_documented_with_its_digest():
    from nomj.eval.board.suites import SUITES

    text = (DOCS / "spec.md").read_text()
    for name, suite in SUITES.items():
        assert f"| `{name}` | `{suite.digest()[:12]}` |" in text, name


def test_the_stress_axes_table_is_the_registry():
    from nomj.eval.sweeps.stress import axes_table

    table = axes_table()
    assert table in (DOCS / "spec.md").read_text()
    assert all(line.count("|") == table.splitlines()[0].count("|") for line in table.splitlines())
