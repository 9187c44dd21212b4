"""A scenario resolved once: a spec validated where it enters, its task sampled once."""

import json


def test_a_sweep_samples_each_task_once_and_its_worker_runs_that_task(tmp_path, monkeypatch):
    """The T* phase samples a free-time task for its cache key; the episode runs that very task
    (handed over with the job), so a seed's task is drawn once in the whole sweep."""
    import nomj.eval.episode.spec as spec_module
    from nomj.cli import main

    drawn = []
    real = spec_module.sample_task
    monkeypatch.setattr(spec_module, "sample_task", lambda spec: drawn.append(spec.seed) or real(spec))
    monkeypatch.setenv("NOMJ_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "board"
    argv = ["suite", "run", "static-v1", "--controllers", "route-pursuit", "--episodes", "2", "--split", "selection"]
    assert main([*argv, "--workers", "0", "--quiet", "--max-time", "0", "--out", str(out)]) == 0
    rows = [json.loads(line) for line in (out / "rows.jsonl").read_text().splitlines()]
    assert len(rows) == 2 and all(r["reference_time_s"] for r in rows)  # T* solved for both tasks
    assert sorted(drawn) == sorted(r["seed"] for r in rows)  # each task drawn once, not once a phase


def test_a_spec_resolves_its_family_and_controller_once():
    from nomj.eval.episode.spec import EpisodeSpec, scenario_of

    spec = EpisodeSpec(controller="route-pursuit", seed=3)
    sc = scenario_of(spec)
    assert scenario_of(spec) is sc  # resolved at birth, read after
    assert sc.family_id == "delivery-onpath-v2" and sc.controller.canonical == "route-pursuit"
    task = sc.task
    assert sc.with_task(task).task is task and scenario_of(spec).task is task  # the one task, kept
