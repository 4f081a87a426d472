"""Spool actuation: an ideal spool (velocity controlled) or the servo dynamics of seed eq. 5."""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .valves import smooth_ramp


#: The NLP's friction stand-in (:meth:`DynamicSpool.friction`) is exactly the pull within
#: 1 - STAND_IN_ROUNDING / 2 of the band and exactly +-f_hs beyond 1 + STAND_IN_ROUNDING / 2.
STAND_IN_ROUNDING = 0.1


@dataclass(frozen=True)
class IdealSpool:
    """The spool position follows its command directly: state ``s`` [m], control ``s'`` [m/s]
    bounded by ``max_rate`` [m/s]. The seed's Figure 2 uses it (a fixed travel rate)."""

    max_rate: float = 0.5

    states_per_spool = ("spool",)
    control_name = "spool_rate"
    control_unit = "m/s"
    #: the control is the spool's velocity: its position moves on a line over an interval
    velocity_controlled = True

    def state_scales(self, port_width: float) -> tuple[float, ...]:
        """Typical sizes of the spool states: the port width w [m]."""
        return (port_width,)

    def state_bounds(self, travel: tuple[float, float]) -> tuple[tuple[float, float], ...]:
        """Bounds of the position [m]: the ``travel``."""
        return (travel,)

    @property
    def control_bounds(self) -> tuple[float, float]:
        """The velocity bound [m/s]."""
        return (-self.max_rate, self.max_rate)

    @property
    def control_scale(self) -> float:
        return self.max_rate

    def rate_scale(self, port_width: float) -> float:
        """Typical size of a control step for the rate penalty: 10 port widths per second."""
        return 10.0 * port_width

    def prescribed(self, position, slope, t0):
        """Control (c0, c1) of u = c0 + c1 t that moves the spool along ``position + slope (t - t0)``."""
        return slope, 0.0 * slope

    def holding_control(self, spool_position):
        """The control that keeps a spool still at ``spool_position`` [m]: zero velocity."""
        return 0.0 * spool_position

    def rates(self, state, control):
        """d/dt of (s,) for one spool."""
        return [control]

    @property
    def bandwidth(self) -> float:
        """How fast the position follows its command [rad/s]: at once (inf)."""
        return math.inf


@dataclass(frozen=True)
class DynamicSpool:
    """Servo-valve spool, seed eq. 5:
    ``s''/w_v^2 + 2 D_v s'/w_v + s + f_hs sign(s') = K_v u``.

    ``natural_frequency`` f [Hz] (w_v = 2 pi f), ``damping`` D_v [-], ``gain`` K_v [m per unit
    command], ``hysteresis`` f_hs [m], and ``hysteresis_velocity`` v_h [m/s] and ``stiction``
    [-] (1; 0 drops it): the width and the stiction of the smooth friction an NLP has for
    f_hs sign(s') (:meth:`friction`). States ``s`` [m] and ``s'`` [m/s]; control ``u`` [-],
    nominally in [-1, 1]. ``max_rate`` [m/s] (None: unbounded): the fastest the spool can move
    (a real valve's pilot stage saturates there; this linear model does not, so an OCP bounds
    the velocity state instead).
    """

    natural_frequency: float
    damping: float
    gain: float
    hysteresis: float = 0.0
    hysteresis_velocity: float = 1e-3
    max_rate: float | None = None
    stiction: float = 1.0

    states_per_spool = ("spool", "spool_velocity")
    control_name = "command"
    control_unit = "1"
    velocity_controlled = False
    control_scale = 1.0

    def state_scales(self, port_width: float) -> tuple[float, ...]:
        """Typical sizes of the spool states: w [m] and w w_v [m/s]."""
        return (port_width, port_width * self.omega)

    def state_bounds(self, travel: tuple[float, float]) -> tuple[tuple[float, float], ...]:
        """Bounds of (s [m], s' [m/s]): the ``travel``, and +-``max_rate``."""
        rate = np.inf if self.max_rate is None else self.max_rate
        return (travel, (-rate, rate))

    @property
    def control_bounds(self) -> tuple[float, float]:
        """|u| <= 1 [-], nominally (an OCP may set another command bound)."""
        return (-1.0, 1.0)

    def rate_scale(self, port_width: float) -> float:
        """Typical size of a command step for the rate penalty: 1."""
        return 1.0

    def prescribed(self, position, slope, t0):
        """Command (c0, c1) of u = c0 + c1 t for the target ``position + slope (t - t0)``:
        u = s_ref(t) / K_v."""
        return (position - slope * t0) / self.gain, slope / self.gain

    def holding_control(self, spool_position):
        """The command whose static spool position is ``spool_position`` [m]: s / K_v."""
        return spool_position / self.gain

    @property
    def omega(self) -> float:
        """Natural angular frequency w_v [rad/s]."""
        return 2.0 * math.pi * self.natural_frequency

    @property
    def bandwidth(self) -> float:
        """How fast the position follows its command [rad/s]: w_v."""
        return self.omega

    def rates(self, state, control):
        """d/dt of (s, s') for one spool."""
        s, v = state
        w = self.omega
        accel = w * w * (self.gain * control - s - self.friction(s, v, control)) \
            - 2.0 * self.damping * w * v
        return [v, accel]

    def friction(self, s, v, control):
        """The smooth stand-in of the friction f_hs sign(s') [m] an NLP needs (the replay has
        the sign itself, :mod:`~orv_ocp.hysteresis`): ``f_hs sat((K_v u - s) / f_hs + s' / v_h)``,
        ``v_h`` = ``hysteresis_velocity``, ``sat`` the clamp to [-1, 1] with its corners rounded
        over ``STAND_IN_ROUNDING``. Sliding faster than about v_h it is +-f_hs, Coulomb's; at
        rest it cancels the command's pull K_v u - s while that lies within the band, so the
        spool sticks and stays put, as with the sign (a Karnopp-type stick-slip law). A stand-in
        without memory, ``f_hs tanh(s' / v_h)``, has no friction at rest: its spool creeps on to
        K_v u where the sign holds it up to f_hs short (0.01 to 0.1 f_hs off under random
        commands at v_h = 1 mm/s, against below 1e-3 for this one: tests/test_hysteresis.py).
        With ``stiction`` 0, ``f_hs sat(s' / v_h)``: no stiction, as the tanh."""
        if self.hysteresis == 0.0:
            return 0.0 * v
        x = (self.stiction * (self.gain * control - s) / self.hysteresis
             + v / self.hysteresis_velocity)
        r = STAND_IN_ROUNDING
        return self.hysteresis * (x - smooth_ramp(x - 1.0 + r / 2, r)
                                  + smooth_ramp(-x - 1.0 + r / 2, r))

    def motion(self, s0: float, v0: float, t, alpha: float, beta: float):
        """The exact solution of :meth:`rates`' equation with the friction a given constant
        (folded into the forcing): ``s''/w_v^2 + 2 D_v s'/w_v + s = alpha + beta t`` [m], from
        ``s0`` [m], ``v0`` [m/s] at t = 0; (s, s') at the times ``t`` [s] (an array). Under-,
        critically and over-damped in one form (w_d = w_v sqrt(1 - D_v^2), complex beyond
        D_v = 1); ``t`` should stay within a few hundred 1/w_v (the over-damped branch's cosh)."""
        w, zeta = self.omega, self.damping
        t = np.asarray(t, float)
        e0 = s0 - (alpha - 2.0 * zeta * beta / w)       # off the particular solution
        ed0 = v0 - beta
        wd = np.sqrt(complex(w * w * (1.0 - zeta * zeta)))
        x = wd * t
        small = np.abs(x) < 1e-4
        safe = np.where(small, 1.0, x)
        cos = np.where(small, 1.0 - x * x / 2.0, np.cos(safe)).real
        sinc = np.where(small, t * (1.0 - x * x / 6.0), np.sin(safe) / (wd if wd != 0 else 1.0)).real
        decay = np.exp(-zeta * w * t)
        s = alpha - 2.0 * zeta * beta / w + beta * t + decay * (e0 * cos + (ed0 + zeta * w * e0) * sinc)
        v = beta + decay * (ed0 * cos - (w * w * e0 + zeta * w * ed0) * sinc)
        return s, v
