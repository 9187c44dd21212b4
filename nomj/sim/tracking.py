"""Track an analytic unicycle plan with the differential-drive robot.

The plan lives in paper units on its Euler grid. At time ``t`` the tracker reads the reference
state ``x_r(t)`` (linear interpolation of the plan's states, which are the Euler rollout of the
unicycle model — the one definition in :mod:`nomj.problems.dynamics`) and the feed-forward
steering rate ``u_r(t)`` (the piecewise-constant control), and applies the Kanayama tracking law
in the robot frame:

``v = v_r cos e_φ + k_x e_x``, ``ω = ω_r + v_r (k_y e_y + k_φ sin e_φ)``,

where ``(e_x, e_y)`` is the reference position in the robot frame and ``e_φ`` the heading error.
Inverse kinematics of the differential drive gives the wheel speeds
``ω_{l,r} = (v ∓ ω b) / r`` with half track ``b`` and wheel radius ``r``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from nomj.plan import Plan
from nomj.units import DEFAULT_UNITS, Units

from .scene import HALF_TRACK, WHEEL_RADIUS


def diff_drive_ik(v: float, omega: float, wheel_radius: float = WHEEL_RADIUS, half_track: float = HALF_TRACK):
    """Wheel angular speeds (left, right) in rad/s for body speed ``v`` (m/s) and yaw rate ``ω`` (rad/s)."""
    return np.array([(v - omega * half_track) / wheel_radius, (v + omega * half_track) / wheel_radius])


@dataclass(frozen=True)
class TrackingGains:
    """Kanayama gains in SI (1/s, 1/m², 1/m)."""

    k_x: float = 2.0
    k_y: float = 4.0
    k_phi: float = 3.0


class PlanTracker:
    """Wheel commands that make the robot follow a :class:`~nomj.plan.Plan`.

    Args:
        plan: unicycle plan in paper units (states ``(N+1, 4)``, controls ``(N, 2)``).
        units: paper-to-SI mapping.
        gains: feedback gains.
        t0: simulation time (s) at which the plan starts.
        hold_final: after the plan's horizon, keep regulating to its last state with zero feed-forward.
    """

    def __init__(
        self,
        plan: Plan,
        units: Units = DEFAULT_UNITS,
        gains: TrackingGains = TrackingGains(),
        t0: float = 0.0,
        hold_final: bool = True,
    ):
        from nomj.fastcost import tracker_arrays

        self.plan, self.units, self.gains, self.t0, self.hold_final = plan, units, gains, t0, hold_final
        # units.state_to_si, controls_to_si and to_si_time of the plan in one compiled loop (the same
        # floats; tested), and whether its headings are continuous
        self._states_si, self._controls_si, self._times_si, smooth = tracker_arrays(plan, units)
        # unwrap so that interpolation never averages across ±π (planners' headings are continuous
        # already, so the check is usually all there is to it)
        if not smooth:
            self._states_si[:, 2] = np.unwrap(self._states_si[:, 2])

    @property
    def end_time(self) -> float:
        return self.t0 + float(self._times_si[-1])

    def reference(self, t: float):
        """Reference state (SI) and feed-forward steering rate at simulation time ``t``."""
        tau = t - self.t0
        times = self._times_si
        if tau >= times[-1]:
            s = self._states_si[-1].copy()
            if self.hold_final:
                s[3] = 0.0
            return s, 0.0
        tau = max(tau, 0.0)
        dt = times[1] - times[0]  # the plan's uniform Euler grid
        k = min(int(tau / dt), len(self._controls_si) - 1)
        w = (tau - times[k]) / dt
        s = (1 - w) * self._states_si[k] + w * self._states_si[k + 1]
        return s, float(self._controls_si[k, 0])

    def command(self, t: float, state_si) -> tuple[np.ndarray, dict]:
        """Wheel speed commands (rad/s) for the measured state ``(x, y, φ, v)`` in SI."""
        ref, omega_r = self.reference(t)
        x, y, phi = state_si[:3].tolist() if isinstance(state_si, np.ndarray) else map(float, state_si[:3])
        r_x, r_y, r_phi, v_r = ref.tolist()
        dx, dy = r_x - x, r_y - y
        c, s = math.cos(phi), math.sin(phi)
        e_x, e_y = c * dx + s * dy, -s * dx + c * dy
        e_phi = (r_phi - phi + math.pi) % (2 * math.pi) - math.pi
        g = self.gains
        v = v_r * math.cos(e_phi) + g.k_x * e_x
        omega = omega_r + v_r * (g.k_y * e_y + g.k_phi * math.sin(e_phi))
        if abs(v_r) < 1e-3:  # at rest (e.g. the plan's end): turn toward the heading directly
            omega = omega_r + g.k_phi * e_phi
        return diff_drive_ik(v, omega), {"ref": ref, "e_x": e_x, "e_y": e_y, "e_phi": e_phi}
