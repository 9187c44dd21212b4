"""Recorded views: the local problems a navigation MPC posed in episodes, as a file.

``nomj record-views`` (:func:`nomj.eval.bench.nav.record_views`) writes them; ``nomj train
--views-file`` (:mod:`nomj.training`) trains on them. The format sits here, below both: a first JSON
line of how the views were recorded, then one :class:`~nomj.problems.tasks.NavTask` a line
(:meth:`~nomj.problems.tasks.Task.to_dict`), gzipped.
"""

from __future__ import annotations


def write_views(path, views, meta: dict) -> None:
    """``views`` (NavTasks) as gzipped JSON lines: a first line of ``meta`` (how they were recorded),
    then one task a line (:meth:`~nomj.problems.tasks.Task.to_dict`)."""
    import gzip
    import json
    import os
    from pathlib import Path

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with gzip.open(tmp, "wt", encoding="utf-8") as f:
        f.write(json.dumps({"nomj_views": 1, **meta}) + "\n")
        for v in views:
            f.write(json.dumps(v.to_dict()) + "\n")
    os.replace(tmp, path)


def read_views(path, field: str = "views") -> tuple[dict, list]:
    """``(meta, tasks)`` of a :func:`write_views` file; a ``ValueError`` naming ``field``, the file and the line
    of a bad one."""
    import gzip
    import json

    from nomj.problems.tasks import NavTask, task_from_dict

    try:
        with gzip.open(path, "rt", encoding="utf-8") as f:
            lines = f.read().splitlines()
    except (OSError, EOFError) as exc:
        raise ValueError(f"{field}: cannot read {path}: {exc}") from None
    try:
        meta = json.loads(lines[0]) if lines else {}
    except json.JSONDecodeError:
        meta = {}
    if not isinstance(meta, dict) or meta.get("nomj_views") != 1:
        raise ValueError(f"{field}: {path} is not a file of recorded views (`nomj record-views`)")
    tasks = []
    for i, line in enumerate(lines[1:], start=2):
        try:
            t = task_from_dict(json.loads(line))
        except (ValueError, TypeError, json.JSONDecodeError) as exc:
            raise ValueError(f"{field}: {path} line {i}: {exc}") from None
        if not isinstance(t, NavTask):
            raise ValueError(f"{field}: {path} line {i}: a {type(t).__name__}, not a navigation view")
        tasks.append(t)
    return meta, tasks
