"""What crosses the door between the harness and a controller it does not trust.

Out: every :class:`Observation` is a fresh copy (:func:`handout`), so a controller can spoil only
its own view. In: the :class:`Action` it answers is read once into the harness's own plain data
(:func:`accept`): the wheel command as numbers, the plan as a checked :class:`Plan`, and the
``info`` extras that are plain JSON and name no field of the step record (:data:`RECORD_FIELDS`).
"""

from __future__ import annotations

import copy
import math

import numpy as np

from nomj.api.types import Action, Observation
from nomj.plan import Plan

from .guard import InvalidAction


def handout(obs: Observation) -> Observation:
    """The controller's copy of an observation: arrays and the detections' values copied, so that
    nothing it writes reaches the simulation, its records or a later observation (the walls and
    pedestrians are frozen values; the static ones are the controller's own copies, made at reset)."""
    det = obs.detections
    return Observation(
        obs.t,
        obs.state.copy(),
        obs.state_si.copy(),
        obs.target.copy(),
        obs.walls,
        obs.bumps,
        {k: copy.deepcopy(v) for k, v in det.items()} if det else {},
    )


#: the fields of a step record that the harness writes (and ``type``, the line's kind in
#: ``episode.jsonl``): a controller's ``Action.info`` extras never set them
RECORD_FIELDS = frozenset(
    {
        "type", "t", "qpos", "state", "dist_goal", "contacts", "min_clearance", "pedestrians",
        "pedestrians_in_walls", "detections", "dropped", "stuck", "observed_t", "act_s", "work", "replanned",
        "compute_s", "busy", "cmd", "applied", "clipped", "late_substeps", "push", "on_patch",
    }
)  # fmt: skip


#: the JSON scalars (exact types: a subclass could run code when the run is written)
_ATOMS = frozenset({bool, int, float, str, type(None)})


def _plain(v, depth: int = 0):
    """``v`` as plain JSON data, or raise TypeError: what a record may hold of a controller's
    extras (no objects whose code would run when the run is written). Lists of scalars (the usual
    extra) take one pass."""
    t = type(v)
    if t in _ATOMS:
        return v
    if t is list or t is tuple:
        if all(type(x) in _ATOMS for x in v):
            return list(v)
        if depth < 8:
            return [_plain(x, depth + 1) for x in v]
    if isinstance(v, (np.floating, np.integer, np.bool_)):
        return v.item()
    if t is np.ndarray and v.dtype.kind in "biuf":
        return v.tolist()
    if t is dict and depth < 8 and all(type(k) is str for k in v):
        return {k: _plain(x, depth + 1) for k, x in v.items()}
    raise TypeError(f"a {t.__name__} (the extras are plain JSON: numbers, strings, booleans, lists, dicts)")


#: the scalar fields of a :class:`Plan` as recorded (states and controls are arrays, extra a dict)
_PLAN_SCALARS = ("horizon", "cost", "source", "status", "success", "iterations", "wall_s")


def accept(action):
    """The harness's own reading of a controller's answer: ``(wheel command, plan record, plan
    states, replanned, info, clip)``, every value read out of the controller's objects into plain
    data; :class:`~nomj.sim.guard.InvalidAction` naming the field for anything that is not a valid
    :class:`Action`."""
    if type(action) is not Action and not isinstance(action, Action):
        raise InvalidAction(f"a {type(action).__name__}, not an Action")
    raw = action.wheel_speeds
    if type(raw) is np.ndarray and raw.dtype.kind == "f":  # step() reads it into plain floats at once
        wheels = raw
    else:  # numbers only: strings, booleans and objects are a malformed command, reported by step()
        try:
            arr = np.array(raw)
        except (TypeError, ValueError):
            arr = None
        wheels = arr.astype(float) if arr is not None and arr.dtype.kind in "iuf" else repr(raw)
    replanned, clip, plan, info = action.replanned, action.clip, action.plan, action.info
    if type(replanned) is not bool or type(clip) is not bool:
        for name, v in (("replanned", replanned), ("clip", clip)):
            if not isinstance(v, (bool, np.bool_)):
                raise InvalidAction(f"Action.{name}: must be True or False, got a {type(v).__name__}")
    if type(info) is not dict:
        raise InvalidAction(f"Action.info: must be a dict, got a {type(info).__name__}")
    extras = {}
    for k, v in info.items():
        if type(k) is not str:
            raise InvalidAction(f"Action.info: keys must be strings, got {k!r}")
        try:
            extras[k] = _plain(v)
        except TypeError as exc:
            raise InvalidAction(f"Action.info[{k!r}]: {exc}") from None
    record = states = None
    if plan is not None:
        if not isinstance(plan, Plan):
            raise InvalidAction(f"Action.plan: must be a nomj.plan.Plan or None, got a {type(plan).__name__}")
        try:
            states = np.array(plan.states, dtype=float)
            controls = np.array(plan.controls, dtype=float)
        except (TypeError, ValueError):
            raise InvalidAction("Action.plan: states and controls must be arrays of numbers") from None
        if states.ndim != 2 or states.shape[0] < 1 or states.shape[1] < 2:  # non-finite values are recorded (as null)
            raise InvalidAction(f"Action.plan.states: must be rows of (x, y, ...) states, got shape {states.shape}")
        h = plan.horizon
        if type(h) is bool or not isinstance(h, (int, float, np.floating)) or not (math.isfinite(h) and h > 0):
            raise InvalidAction(f"Action.plan.horizon: must be a finite number > 0, got {h!r}")
        try:
            record = {k: _plain(getattr(plan, k)) for k in _PLAN_SCALARS}
            record["extra"] = _plain(plan.extra)
        except TypeError as exc:
            raise InvalidAction(f"Action.plan: {exc}") from None
        record["controls"], record["states"] = controls.tolist(), states.tolist()
    return wheels, record, states, bool(replanned), extras, bool(clip)
