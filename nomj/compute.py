"""What a controller's thinking costs: the work meter, and the calibrated model of ``compute = "modelled"``.

The closed loop can charge a controller for its compute three ways (``EpisodeSpec.compute``):
``free`` (the world waits: the paper's setting), ``measured`` (the controller's own wall time x
``compute_scale`` passes in simulated time before its command takes effect: real, and so
machine- and load-dependent) and ``modelled`` (deterministic: the same spec gives the same row).

``modelled`` charges each ``act`` call from the work it did, counted by the work meter, and a
linear model of this machine fitted by ``nomj compute calibrate``::

    cost = intercept + replan x [the call replanned] + sum_k per_unit[k] x count[k]

The counts come from nomj's own parts as they run, so a user's controller built on them is
metered with no change (and one may count its own work, :func:`count`):

* ``nlp_solves``, ``ipopt_iterations``, ``ipopt_iteration_obstacles`` — every
  :meth:`nomj.solvers.NLPSolver.solve`: IPOPT's ``iter_count``, and iterations x the NLP's walls and
  pedestrian slots (an iteration's barrier terms);
* ``forward_passes``, ``forward_rows``, ``forward_tokens`` — every operator forward pass, its batch
  size and its rows x tokens (:class:`nomj.planners.OperatorPlanner`); ``cost_rows``, ``cost_terms``
  — plans whose cost J it evaluated, and plans x obstacles;
* ``rollout_steps`` — MPPI's sampled rollouts x their steps; ``arcs`` — DWA's scored arcs;
* ``route_searches``, ``route_checks`` — visibility-graph route searches
  (:func:`nomj.problems.paths.shortest_path`: route pursuit, DWA's global route) and the
  segment-box tests each made.

A controller's coefficients are fitted on its own calls (non-negative least squares), so an IPOPT
iteration of NLP-MPC's crowd NLP and one of the safety layer's are not forced to cost the same.
The file records the machine it was measured on; a controller the file does not calibrate is an
error that names the command to run. The model is a model: its fit error per controller is in the
file (``median_abs_error_ms``) and in ``nomj compute show``.
"""

from __future__ import annotations

import copy
import functools
import hashlib
import json
import math
import platform
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: how a controller's compute time relates to simulated time (``EpisodeSpec.compute``): ``free`` the
#: world waits for it, ``measured`` its wall time, ``modelled`` its calibrated cost (this module)
COMPUTE_MODES = ("free", "measured", "modelled")

#: the work units nomj's parts count (module docstring)
WORK_KINDS = (
    "nlp_solves",
    "ipopt_iterations",
    "ipopt_iteration_obstacles",
    "forward_passes",
    "forward_rows",
    "forward_tokens",
    "cost_rows",
    "cost_terms",
    "rollout_steps",
    "arcs",
    "route_searches",
    "route_checks",
    "orca_steps",
    "social_force_steps",
)
#: the calibration nomj ships (``nomj compute calibrate``; its machine is recorded in it)
SHIPPED_CALIBRATION = Path(__file__).parent / "data" / "compute_calibration.json"
FORMAT = "nomj-compute-calibration/1"

_WORK: Counter = Counter()


def count(kind: str, n: float = 1) -> None:
    """Count ``n`` units of work of ``kind`` (one of :data:`WORK_KINDS`) for the current ``act`` call."""
    _WORK[kind] += n


def take() -> dict:
    """The work counted since the last call, and a fresh meter."""
    out = {k: v for k, v in _WORK.items() if v}
    _WORK.clear()
    return out


@dataclass(frozen=True)
class ComputeModel:
    """One controller's calibrated cost of an ``act`` call (seconds on the calibrated machine)."""

    controller: str
    intercept_s: float
    replan_s: float
    per_unit_s: dict

    def cost(self, work: dict, replanned: bool) -> float:
        return float(
            self.intercept_s
            + (self.replan_s if replanned else 0.0)
            + sum(self.per_unit_s.get(k, 0.0) * v for k, v in work.items())
        )


def machine() -> dict:
    """The facts of the machine a calibration was measured on."""
    import os

    cpu = platform.processor() or ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    versions = {}
    for mod in ("numpy", "torch", "casadi", "mujoco"):
        try:
            versions[mod] = __import__(mod).__version__
        except Exception:  # noqa: BLE001 - a missing package is a fact too
            versions[mod] = None
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        **versions,
    }


def fit(calls: list[dict]) -> dict:
    """Non-negative least squares of the calls' wall time on ``[1, replanned, counts...]``.

    ``calls``: ``{"act_s", "replanned", "work"}`` per ``act`` call of one controller. Kinds that never
    occur get no coefficient. Returns the model's fields and its fit error."""
    from scipy.optimize import nnls

    kinds = sorted({k for c in calls for k in c.get("work", {})})
    X = np.array(
        [[1.0, float(bool(c["replanned"])), *(float(c.get("work", {}).get(k, 0.0)) for k in kinds)] for c in calls]
    )
    y = np.array([float(c["act_s"]) for c in calls])
    # two stages: the intercept is the mean call that did no counted work (a tracker step), so the
    # many cheap calls cost in total what they cost (their median sits below their skewed mean:
    # docs/results.md, The calibration's intercept); the rest is fitted to the calls that did work
    idle = X[:, 1:].sum(1) == 0
    intercept = float(np.mean(y[idle])) if idle.any() else 0.0
    busy = ~idle
    if busy.any():
        rest, _ = nnls(X[busy, 1:], np.maximum(y[busy] - intercept, 0.0))  # absolute seconds: totals hold
    else:
        rest = np.zeros(X.shape[1] - 1)
    coef = np.concatenate([[intercept], rest])
    pred = X @ coef
    return {
        "intercept_s": float(coef[0]),
        "replan_s": float(coef[1]),
        "per_unit_s": {k: float(v) for k, v in zip(kinds, coef[2:])},
        "calls": len(calls),
        "replans": int(X[:, 1].sum()),
        "measured_ms_p50": float(np.median(y) * 1e3),
        "modelled_ms_p50": float(np.median(pred) * 1e3),
        "median_abs_error_ms": float(np.median(np.abs(pred - y)) * 1e3),
        "total_error": float((pred.sum() - y.sum()) / max(y.sum(), 1e-12)),
    }


def load(path: str | Path | None = None) -> dict:
    """A calibration file (the shipped one by default), checked: :func:`check`."""
    p = Path(path) if path else SHIPPED_CALIBRATION
    if not p.is_file():
        raise ValueError(
            f"compute_calibration: no such file {str(p)!r}; write one with `nomj compute calibrate --out {p}`"
        )
    return copy.deepcopy(_load_cached(str(p.resolve()), p.stat().st_mtime_ns, str(p)))


@functools.lru_cache(maxsize=8)
def _load_cached(path: str, mtime_ns: int, shown: str) -> dict:
    try:
        data = json.loads(Path(path).read_text())
    except ValueError as exc:  # empty, binary or truncated: the parser's message names no file
        raise ValueError(f"compute_calibration: {shown}: not a JSON calibration ({exc})") from None
    check(data, f"compute_calibration: {shown}")
    return data


def _cost(v, where: str) -> None:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
        raise ValueError(f"{where} must be a finite number >= 0 (seconds), got {v!r}")


def check(data, where: str) -> None:
    """Refuse a calibration whose models could price a call at less than nothing or not at all: every
    controller's ``intercept_s``, ``replan_s`` and each ``per_unit_s`` a finite number >= 0 (a
    negative cost would hand a controller simulated time back), naming the file and the field."""
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise ValueError(f"{where}: not a nomj compute calibration (a JSON object of format {FORMAT!r})")
    models = data.get("controllers")
    if not isinstance(models, dict):
        raise ValueError(f"{where}: controllers must be an object of controller -> model, got {type(models).__name__}")
    for name, e in models.items():
        if not isinstance(e, dict):
            raise ValueError(f"{where}: controllers.{name} must be an object (a model), got {type(e).__name__}")
        for k in ("intercept_s", "replan_s"):
            _cost(e.get(k), f"{where}: controllers.{name}.{k}")
        per_unit = e.get("per_unit_s")
        if not isinstance(per_unit, dict):
            raise ValueError(
                f"{where}: controllers.{name}.per_unit_s must be an object of work kind -> s, got {per_unit!r}"
            )
        for kind, v in per_unit.items():
            _cost(v, f"{where}: controllers.{name}.per_unit_s.{kind}")


def digest(path: str | Path | None = None) -> str:
    """The SHA-256 of a calibration file (it enters the key of every ``modelled`` row)."""
    p = Path(path) if path else SHIPPED_CALIBRATION
    return hashlib.sha256(p.read_bytes()).hexdigest()[:16]


def model_for(controller: str, path: str | Path | None = None) -> ComputeModel:
    """The calibrated model of ``controller`` (its canonical name, parameters included)."""
    data = load(path)
    entry = data["controllers"].get(controller)
    if entry is None:
        known = ", ".join(sorted(data["controllers"])) or "none"
        raise ValueError(
            f"compute_calibration: {str(path or SHIPPED_CALIBRATION)!r} has no model of controller {controller!r} "
            f"(calibrated: {known}); run `nomj compute calibrate --controllers '{controller}' --out FILE` and give "
            "--compute-calibration FILE"
        )
    return ComputeModel(controller, entry["intercept_s"], entry["replan_s"], dict(entry["per_unit_s"]))
