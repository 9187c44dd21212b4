"""A run folder: ``episode.jsonl`` (a line per step and per plan) and ``metrics.json``, written
and read back with every record checked."""

from __future__ import annotations

import math
from pathlib import Path

from nomj.problems.tasks import task_from_dict

from .simulation import EpisodeResult


def write_run(run_dir, result: EpisodeResult, task, config: dict) -> Path:
    """``episode.jsonl`` (one record per control step, then plans), ``config.json``, then
    ``metrics.json`` (``result.metrics``)."""
    write_records(run_dir, result, task, config)
    return write_metrics(run_dir, result.metrics)


def write_records(run_dir, result: EpisodeResult, task, config: dict) -> Path:
    """A run's ``episode.jsonl`` and ``config.json``; a run is complete once :func:`write_metrics`
    has written its ``metrics.json``, the last file."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    from nomj.jsonio import dumps, write_json, write_text

    lines = [dumps({"type": "step", **r}) for r in result.records] + [
        dumps({"type": "plan", **p}) for p in result.plans
    ]
    write_text(run_dir / "episode.jsonl", "".join(line + "\n" for line in lines))
    write_json(run_dir / "config.json", {**config, "task": task.to_dict()})
    return run_dir


def write_metrics(run_dir, metrics: dict) -> Path:
    """A run's ``metrics.json``, written once and last: a run folder with it is complete."""
    from nomj.jsonio import write_json

    write_json(Path(run_dir) / "metrics.json", metrics)
    return Path(run_dir)


def _check_record(r, where: str, kind: str) -> None:
    t = r.get("t")
    if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t):
        raise ValueError(f"{where}: {kind} record has no finite time t (got {t!r})")
    states = r.get("state") if kind == "step" else r.get("states")
    rows = [states] if kind == "step" else states
    if not isinstance(rows, list) or not rows:
        raise ValueError(f"{where}: {kind} record has no {'state' if kind == 'step' else 'states'}")
    for row in rows:
        if (
            not isinstance(row, list)
            or len(row) < 2
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in row)
        ):
            raise ValueError(f"{where}: {kind} record has a state that is not a list of finite numbers")


def read_run(run_dir):
    """(task, config, step records, plans) of a complete run directory written by :func:`write_run`.

    Strict: ``metrics.json`` must be there (it is written last: a run without it did not finish),
    every record must be a ``step`` or a ``plan`` with a finite time and finite states, step times
    must not decrease, and the counts must be those ``metrics.json`` recorded."""
    from nomj.jsonio import read_json, read_jsonl

    run_dir = Path(run_dir)
    for name in ("episode.jsonl", "config.json", "metrics.json"):
        if not (run_dir / name).is_file():
            raise ValueError(
                f"run_dir: {str(run_dir)!r} has no {name} (not a complete nomj run directory"
                + ("; metrics.json is written last, so the run did not finish)" if name == "metrics.json" else ")")
            )
    config = read_json(run_dir / "config.json")
    if not isinstance(config, dict) or "task" not in config:
        raise ValueError(f"{run_dir / 'config.json'}: no task in it (not written by nomj)")
    metrics = read_json(run_dir / "metrics.json")
    steps, plans = [], []
    path = run_dir / "episode.jsonl"
    for i, r in enumerate(read_jsonl(path), 1):
        kind = r.pop("type", None) if isinstance(r, dict) else None
        if kind not in ("step", "plan"):
            raise ValueError(f"{path}:{i}: record type {kind!r}, expected 'step' or 'plan'")
        _check_record(r, f"{path}:{i}", kind)
        if kind == "step" and steps and r["t"] < steps[-1]["t"]:
            raise ValueError(f"{path}:{i}: time runs backwards ({steps[-1]['t']} -> {r['t']} s)")
        (steps if kind == "step" else plans).append(r)
    expected = metrics.get("control_steps") if isinstance(metrics, dict) else None
    if isinstance(expected, int) and len(steps) != expected + 1 and len(steps) != expected:
        raise ValueError(
            f"{path}: {len(steps)} step records, but metrics.json counts {expected} control steps: "
            "the file is truncated or not this run's"
        )
    n_plans = metrics.get("plans") if isinstance(metrics, dict) else None
    if isinstance(n_plans, int) and len(plans) != n_plans:
        raise ValueError(f"{path}: {len(plans)} plan records, but metrics.json counts {n_plans}: the file is truncated")
    if not steps:
        raise ValueError(f"{path}: no step records")
    return task_from_dict(config["task"]), config, steps, plans
