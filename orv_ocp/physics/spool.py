"""Spool actuation: an ideal spool (velocity controlled) or the servo dynamics of seed eq. 5."""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca


@dataclass(frozen=True)
class IdealSpool:
    """The spool position follows its command directly: state ``s`` [m], control ``s'`` [m/s]
    bounded by ``max_rate`` [m/s]. The seed's Figure 2 uses it (a fixed travel rate)."""

    max_rate: float = 0.5

    states_per_spool = ("spool",)
    control_name = "spool_rate"
    control_unit = "m/s"

    def rates(self, state, control):
        """d/dt of (s,) for one spool."""
        return [control]


@dataclass(frozen=True)
class DynamicSpool:
    """Servo-valve spool, seed eq. 5:
    ``s''/w_v^2 + 2 D_v s'/w_v + s + f_hs sign(s') = K_v u``.

    ``natural_frequency`` f [Hz] (w_v = 2 pi f), ``damping`` D_v [-], ``gain`` K_v [m per unit
    command], ``hysteresis`` f_hs [m], and ``hysteresis_velocity`` [m/s]: the width of the
    smooth ``tanh(s' / v_h)`` that stands in for sign(s'). States ``s`` [m] and ``s'`` [m/s];
    control ``u`` [-], nominally in [-1, 1].
    """

    natural_frequency: float
    damping: float
    gain: float
    hysteresis: float = 0.0
    hysteresis_velocity: float = 1e-3

    states_per_spool = ("spool", "spool_velocity")
    control_name = "command"
    control_unit = "1"

    @property
    def omega(self) -> float:
        """Natural angular frequency w_v [rad/s]."""
        return 2.0 * math.pi * self.natural_frequency

    def rates(self, state, control):
        """d/dt of (s, s') for one spool."""
        s, v = state
        w = self.omega
        friction = self.hysteresis * ca.tanh(v / self.hysteresis_velocity)
        accel = w * w * (self.gain * control - s - friction) - 2.0 * self.damping * w * v
        return [v, accel]
