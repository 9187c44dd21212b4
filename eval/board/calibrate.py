"""``nomj compute calibrate`` / ``show``: fit and print the cost models of ``compute = "modelled"``.

Calibration runs each controller on a few seeds of frozen suites (selection split by default:
never the test seeds a board reports on), with the world waiting (``free``), and records every
``act`` call's wall time and counted work (:mod:`nomj.compute`). A non-negative least-squares fit
per controller gives the model; the file records the machine, the command, the suites and seeds,
and each fit's error. The route search, the same code in every controller that uses it, is priced
once by timing it directly (:func:`route_search_costs`, ``shared_units`` in the file) and that price
is fixed in every fit. Run it on an idle machine: a loaded one calibrates its load.
"""

from __future__ import annotations

import datetime as _dt
import json
from pathlib import Path

DEFAULT_CONTROLLERS = ("no-mpc", "no-mpc+nlp", "nlp-mpc", "open-loop", "route-pursuit", "dwa", "mppi")
DEFAULT_SUITES = ("walking-v1", "crowd-v1")


def route_search_costs(queries: int = 240, repeats: int = 3, seed: int = 0) -> dict:
    """The route search's price (:data:`nomj.compute.SHARED_KINDS`), measured on the search itself:
    :func:`nomj.problems.paths.shortest_path` from points of office layouts, crowd rooms and the
    delivery room to their targets (the controllers' clearance and bounds), each call timed
    ``repeats`` times (its median), and ``seconds = a x searches + b x checks`` fitted by non-negative
    least squares. Every controller's fit takes these two prices as given (:func:`nomj.compute.fit`)."""
    import time

    import numpy as np
    from scipy.optimize import nnls

    from nomj import compute
    from nomj.problems import make
    from nomj.problems.paths import shortest_path

    rng = np.random.default_rng(seed)
    families = ("delivery-robot-office-v2", "delivery-robot-crowd-v1", "delivery-robot-v4")
    rows, ys = [], []
    per = -(-queries // len(families))
    for family in families:
        for task in make(family).sample_tasks(per, seed=seed):
            walls = [w.as_tuple() for w in task.walls]
            p = rng.uniform(0.1, 0.9, 2)
            times = []
            for _ in range(repeats):
                compute.take()
                t0 = time.perf_counter()
                shortest_path(p, task.target[:2], walls, 0.035, bounds=(-0.5, 1.5))
                times.append(time.perf_counter() - t0)
                work = compute.take()
            rows.append([float(work.get("route_searches", 0)), float(work.get("route_checks", 0))])
            ys.append(float(np.median(times)))
    X, y = np.array(rows), np.array(ys)
    coef, _ = nnls(X, y)
    pred = X @ coef
    return {
        "route_searches": float(coef[0]),
        "route_checks": float(coef[1]),
        "calls": len(y),
        "checks_per_search_p50": float(np.median(X[:, 1] / np.maximum(X[:, 0], 1))),
        "measured_ms_p50": float(np.median(y) * 1e3),
        "median_abs_error_ms": float(np.median(np.abs(pred - y)) * 1e3),
        "families": list(families),
    }


def calibrate(
    controllers=DEFAULT_CONTROLLERS,
    suites=DEFAULT_SUITES,
    episodes: int = 2,
    split: str = "selection",
    max_time: float = 30.0,
    out: str | Path | None = None,
    argv: str = "",
    progress: bool = True,
) -> dict:
    """Fit every controller's model on ``episodes`` seeds of each suite; write and return the file."""
    from nomj.compute import FORMAT, SHIPPED_CALIBRATION, fit, machine
    from nomj.eval.board.suites import get
    from nomj.eval.episode.runner import run
    from nomj.eval.episode.spec import EpisodeSpec, resolve_controller

    if episodes < 1:
        raise ValueError(f"episodes: must be >= 1, got {episodes}")
    if not max_time > 0:
        raise ValueError(f"max_time: must be > 0, got {max_time}")
    if not list(controllers):
        raise ValueError("controllers: empty list; name at least one")
    if not list(suites):
        raise ValueError("suites: empty list; name at least one (nomj suite list)")
    suite_objs = [get(s) for s in suites]
    resolved = [resolve_controller(c) for c in controllers]
    for r in resolved:  # a user's controller is built once now, as a sweep does: its errors before any episode
        if r.builtin is None:
            r.build()
    path = Path(out) if out else SHIPPED_CALIBRATION
    path.parent.mkdir(parents=True, exist_ok=True)  # the episodes' work is not lost to a bad folder
    jobs = [(r, s, seed) for r in resolved for s in suite_objs for seed in s.seed_list(split, episodes)]
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(jobs), desc="calibrate", unit="episode", dynamic_ncols=True)
    calls: dict[str, list] = {r.canonical: [] for r in resolved}
    seeds: dict[str, list] = {r.canonical: [] for r in resolved}
    for r, suite, seed in jobs:
        base = EpisodeSpec(video=False, max_time=max_time)
        spec = suite.spec(base, controller=r.canonical, seed=seed)
        result = run(spec, write=False, progress=False).result
        for rec in result.records:
            if "act_s" in rec:
                calls[r.canonical].append(
                    {"act_s": rec["act_s"], "replanned": bool(rec.get("replanned")), "work": rec.get("work", {})}
                )
        seeds[r.canonical].append(f"{suite.name}:{seed}")
        if bar is not None:
            bar.update()
    if bar is not None:
        bar.close()
    from nomj.compute import SHARED_KINDS

    shared = route_search_costs()
    fixed = {k: shared[k] for k in SHARED_KINDS}
    entries = {}
    for r in resolved:
        if not calls[r.canonical]:
            raise RuntimeError(f"calibrate: {r.canonical} made no act call in {', '.join(seeds[r.canonical])}")
        entries[r.canonical] = {
            "identity": json.loads(json.dumps(r.identity())),
            "episodes": seeds[r.canonical],
            **fit(calls[r.canonical], fixed=fixed),
        }
    data = {
        "format": FORMAT,
        "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "command": argv,
        "machine": machine(),
        "suites": list(suites),
        "split": split,
        "max_time_s": max_time,
        "shared_units": shared,
        "controllers": entries,
    }
    path.write_text(json.dumps(data, indent=1, sort_keys=True) + "\n")
    data["path"] = str(path)
    return data


def show(path: str | Path | None = None) -> str:
    """A calibration as a table: per controller its coefficients (every term the model charges) and
    its fit error. The fit's figures are the file's record; one it lacks shows as ``?``."""
    from nomj.compute import SHIPPED_CALIBRATION, load

    data = load(path)

    def fmt(v, spec: str) -> str:
        return format(v, spec) if isinstance(v, (int, float)) and not isinstance(v, bool) else "?"

    m = data.get("machine") if isinstance(data.get("machine"), dict) else {}
    suites = data.get("suites") if isinstance(data.get("suites"), list) else []
    lines = [
        f"{path or SHIPPED_CALIBRATION}: {data.get('created', '?')}, {m.get('cpu')} ({m.get('cores')} cores), "
        f"python {m.get('python')}, torch {m.get('torch')}, casadi {m.get('casadi')}",
        f"suites {', '.join(map(str, suites)) or '?'} ({data.get('split', '?')} seeds), episodes of at most "
        f"{data.get('max_time_s', '?')} s",
        "",
        "| controller | calls | measured p50 ms | modelled p50 ms | median abs error ms | total error | model |",
        "|---|---:|---:|---:|---:|---:|---|",
    ]
    for name, e in data["controllers"].items():
        terms = [f"{e['intercept_s'] * 1e3:.3g} ms", f"+ {e['replan_s'] * 1e3:.3g} ms/replan"]
        terms += [f"+ {v * 1e6:.3g} µs/{k}" for k, v in e["per_unit_s"].items()]
        lines.append(
            f"| {name} | {e.get('calls', '?')} | {fmt(e.get('measured_ms_p50'), '.3f')} | "
            f"{fmt(e.get('modelled_ms_p50'), '.3f')} | {fmt(e.get('median_abs_error_ms'), '.3f')} | "
            f"{fmt(e.get('total_error'), '+.1%')} | {' '.join(terms)} |"
        )
    return "\n".join(lines)
