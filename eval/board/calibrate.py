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


#: work of nomj's shared code, priced once by its own benchmark (:func:`route_search_costs` times the
#: route search directly) and fixed in every controller's fit (:func:`fit_fixed`): fitted per
#: controller on walking and crowd rooms, where a route search is small and rare, the per-check price
#: absorbed other work (nav-no-mpc 4.2 µs a check, nav-nlp-mpc 23 µs, mppi 3 ms, against 0.06 µs
#: measured on the search itself), and an office's route search was charged up to a second at x10
#: (docs/results.md, The board re-run: Compute charged, with the route search priced once)
SHARED_KINDS = ("route_searches", "route_checks")


def fit_fixed(calls: list[dict], fixed: dict) -> dict:
    """:func:`nomj.compute.fit` with the kinds of ``fixed`` (seconds per unit) priced as given: their
    cost is taken off each call before the fit and their coefficients are ``fixed``'s; the fit's
    error figures are of the whole model on the calls as measured."""
    import numpy as np

    from nomj.compute import ComputeModel, fit

    fixed = dict(fixed)
    for k, v in fixed.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or v < 0:
            raise ValueError(f"fixed[{k!r}] must be a finite number >= 0 (seconds), got {v!r}")
    stripped, seen = [], set()
    for c in calls:
        work = dict(c.get("work", {}))
        known = 0.0
        for k in [k for k in work if k in fixed]:
            known += fixed[k] * float(work.pop(k))
            seen.add(k)
        # a call never costs less than nothing: its fixed-price work, priced on other calls, can exceed
        # its own wall time (a short call of one route check), and a negative idle call would drive the
        # intercept below 0, which the file's reader refuses
        stripped.append({"act_s": max(float(c["act_s"]) - known, 0.0), "replanned": bool(c["replanned"]), "work": work})
    f = fit(stripped)
    per_unit = {**f["per_unit_s"], **{k: float(fixed[k]) for k in sorted(seen)}}
    model = ComputeModel("fit", f["intercept_s"], f["replan_s"], per_unit)
    y = np.array([float(c["act_s"]) for c in calls])
    pred = np.array([model.cost(c.get("work", {}), bool(c["replanned"])) for c in calls])
    return {
        **f,
        "per_unit_s": dict(sorted(per_unit.items())),
        "measured_ms_p50": float(np.median(y) * 1e3),
        "modelled_ms_p50": float(np.median(pred) * 1e3),
        "median_abs_error_ms": float(np.median(np.abs(pred - y)) * 1e3),
        "total_error": float((pred.sum() - y.sum()) / max(y.sum(), 1e-12)),
    }


def route_search_costs(queries: int = 240, repeats: int = 3, seed: int = 0) -> dict:
    """The route search's price (:data:`SHARED_KINDS`), measured on the search itself:
    :func:`nomj.problems.paths.shortest_path` from points of office layouts, crowd rooms and the
    delivery room to their targets (the controllers' clearance and bounds), each call timed
    ``repeats`` times (its median), and ``seconds = a x searches + b x checks`` fitted by non-negative
    least squares. Every controller's fit takes these two prices as given (:func:`fit_fixed`)."""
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
    from nomj.compute import FORMAT, SHIPPED_CALIBRATION, machine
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
    shared = route_search_costs()
    fixed = {k: shared[k] for k in SHARED_KINDS}
    entries = {}
    for r in resolved:
        if not calls[r.canonical]:
            raise RuntimeError(f"calibrate: {r.canonical} made no act call in {', '.join(seeds[r.canonical])}")
        entries[r.canonical] = {
            "identity": json.loads(json.dumps(r.identity())),
            "episodes": seeds[r.canonical],
            **fit_fixed(calls[r.canonical], fixed),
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


def _priced_with(data: dict) -> list:
    """The controllers whose fit took the file's route-search price as given (fitted in this file,
    or added to it with that price)."""
    shared = data.get("shared_units")
    own = isinstance(data.get("suites"), list) and data.get("shared_units") is not None and "added" not in data
    return [
        name
        for name, e in data["controllers"].items()
        if (own and "fitted" not in e)
        or (isinstance(e.get("fitted"), dict) and e["fitted"].get("shared_units") == shared)
    ]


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
        *(
            [
                f"the route search, priced on itself and fixed in the fits of "
                f"{', '.join(_priced_with(data)) or 'none'}: "
                f"{data['shared_units']['route_searches'] * 1e3:.3g} ms/route_searches + "
                f"{data['shared_units']['route_checks'] * 1e6:.3g} µs/route_checks "
                f"({data['shared_units'].get('calls', '?')} searches)",
                "",
            ]
            if isinstance(data.get("shared_units"), dict)
            else []
        ),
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
