"""The one mapping between the paper's units and MuJoCo's meters and seconds.

The paper plans in the unit square with dimensionless time. nomj's arena is ``length`` meters
across (default 10 m) and one unit of paper time lasts ``time`` seconds (default 20 s), so a paper
speed of 1 is ``length/time`` = 0.5 m/s. The paper's unicycle plans (T = 1) peak near speed 2.6,
i.e. 1.3 m/s, and turn at up to ~1 rad/s in SI: brisk but within what the 0.18 m wheeled base
does without tipping or slipping (with a 10 s time scale, 2.6 m/s, it tipped over in sharp turns). The scene
builder, the tracking controller, the sensors and the renderer all convert through this object.

===============  ====================  =============================
quantity          paper unit            SI
===============  ====================  =============================
position          1                     ``length`` m
time              1                     ``time`` s
speed v           1                     ``length/time`` m/s
heading φ         rad                   rad
steering rate u   1/time                ``1/time`` rad/s
acceleration a    1/time²               ``length/time²`` m/s²
===============  ====================  =============================
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Units:
    """Length and time scales of the paper-to-SI mapping."""

    length: float = 10.0
    time: float = 20.0

    def __post_init__(self):
        if not (self.length > 0 and self.time > 0):
            raise ValueError(f"units: length and time must be > 0, got {self.length}, {self.time}")

    @property
    def speed(self) -> float:
        return self.length / self.time

    def to_si_length(self, x):
        return np.asarray(x, dtype=float) * self.length

    def to_paper_length(self, x):
        return np.asarray(x, dtype=float) / self.length

    def to_si_time(self, t):
        return np.asarray(t, dtype=float) * self.time

    def to_paper_time(self, t):
        return np.asarray(t, dtype=float) / self.time

    # the conversions scale by constant vectors (one array operation each; the same products and
    # quotients, so the same floats, as converting component by component)
    @property
    def _state_scale(self) -> np.ndarray:
        return np.array([self.length, self.length, 1.0, self.speed])

    def state_to_si(self, s):
        """Unicycle state ``(x, y, φ, v)``: paper -> SI (m, m, rad, m/s)."""
        return np.asarray(s, dtype=float) * self._state_scale

    def state_to_paper(self, s):
        return np.asarray(s, dtype=float) / self._state_scale

    def controls_to_si(self, u):
        """Unicycle controls ``(u, a)``: paper -> SI (rad/s, m/s²)."""
        return np.asarray(u, dtype=float) * np.array([1.0, self.length]) / np.array([self.time, self.time**2])


#: The mapping every nomj component uses unless told otherwise.
DEFAULT_UNITS = Units()
