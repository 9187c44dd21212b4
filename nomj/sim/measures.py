"""Measures of an executed episode computed from its records: the comfort of the path
(:func:`path_quality`) and how closely it followed its plans (:func:`plan_gaps`)."""

from __future__ import annotations

import numpy as np


def path_quality(records: list[dict], smooth_s: float = 0.25) -> dict:
    """Comfort of the executed path: ``turning_rad`` (the total absolute heading change: a straight
    drive turns 0, every weave adds) and ``jerk_rms_mps3`` (RMS of the forward jerk, the speed's second
    derivative at the control rate after a moving average of ``smooth_s``: the measured speed on
    contacts jitters step to step)."""
    if len(records) < 5:
        return {"turning_rad": None, "jerk_rms_mps3": None}
    t = np.array([r["t"] for r in records])
    yaw = np.unwrap([r["state"][2] for r in records])  # the recorded yaw (robot_state), in [-π, π]
    dt = float(np.median(np.diff(t)))
    xy = np.array([r["qpos"][:2] for r in records])  # SI
    speed = np.hypot(*np.diff(xy, axis=0).T) / np.maximum(np.diff(t), 1e-9)
    k = max(1, int(round(smooth_s / max(dt, 1e-9))))
    if len(speed) > k:
        speed = np.convolve(speed, np.ones(k) / k, mode="valid")
    jerk = np.diff(speed, 2) / dt**2 if len(speed) > 2 else np.zeros(1)
    return {"turning_rad": float(np.abs(np.diff(yaw)).sum()), "jerk_rms_mps3": float(np.sqrt(np.mean(jerk**2)))}


def plan_gaps(records: list[dict], plans: list[dict], units, states: list | None = None) -> dict:
    """The plan-vs-physics gap: for each plan, the distance (m) between its predicted positions and
    the executed ones over the part of it that was followed (from its start to the next plan or
    its horizon, whichever comes first), at the control steps; max and mean over all plans. For
    an episode with a single plan (open loop), also the final deviation: the distance between the
    plan's final predicted position and where the robot was at the plan's horizon (or when the
    episode ended, if earlier). Plans and records share the sim clock; plans live in paper units,
    converted with the scene's ``units``. ``states``: the plans' state arrays when the caller holds
    them (the step loop: the same numbers as ``plans[i]["states"]``, without reading the lists back).
    The records' clock is increasing: a plan's steps are one slice of them."""
    if not plans or not records:
        return {"gap_max_m": None, "gap_mean_m": None, "gap_final_m": None}
    length = units.length
    t_rec = np.array([r["t"] for r in records])
    x_rec = np.array([r["state"][0] for r in records])
    y_rec = np.array([r["state"][1] for r in records])
    gaps = []
    final = None
    for i, p in enumerate(plans):
        xs = np.asarray(p["states"] if states is None else states[i], dtype=float)
        t_grid = units.to_si_time(np.arange(len(xs)) * p["horizon"] / max(len(xs) - 1, 1))
        t0 = p["t"]
        t_end = t0 + t_grid[-1]
        if i + 1 < len(plans):
            t_end = min(t_end, plans[i + 1]["t"])
        # the records with t0 - 1e-9 <= t <= t_end + 1e-9
        lo = int(np.searchsorted(t_rec, t0 - 1e-9, side="left"))
        hi = int(np.searchsorted(t_rec, t_end + 1e-9, side="right"))
        if hi <= lo:
            continue
        tau = t_rec[lo:hi] - t0
        dx = np.interp(tau, t_grid, xs[:, 0]) - x_rec[lo:hi]
        dy = np.interp(tau, t_grid, xs[:, 1]) - y_rec[lo:hi]
        gaps.append(np.hypot(dx, dy) * length)
        if len(plans) == 1:
            final = float(np.hypot(xs[-1, 0] - x_rec[hi - 1], xs[-1, 1] - y_rec[hi - 1]) * length)
    if not gaps:
        return {"gap_max_m": None, "gap_mean_m": None, "gap_final_m": final}
    g = np.concatenate(gaps)
    return {"gap_max_m": float(g.max()), "gap_mean_m": float(g.mean()), "gap_final_m": final}
