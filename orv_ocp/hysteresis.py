"""A dynamic spool's hysteresis as the problem states it: Coulomb friction ``f_hs sign(s')``,
by event location (MODEL.md 6), for simulations and replays.

Seed eq. 5, ``s''/w_v^2 + 2 D_v s'/w_v + s + f = K_v u``, has the friction ``f = f_hs sign(s')``
while the spool slides. Where its velocity vanishes the spool sticks, if the command's pull
``K_v u - s`` lies within +-f_hs (the friction then holds it: ``f = K_v u - s``), or slides back.
An NLP needs a smooth stand-in (:meth:`~orv_ocp.physics.spool.DynamicSpool.friction`); a
replay on the problem's own model needs the sign. The spool's equation holds no pressure or
load, so under a piecewise-affine command each spool's motion is known in closed form
(:meth:`~orv_ocp.physics.spool.DynamicSpool.motion`) between the instants its velocity
vanishes: they are located here, on that closed form (a bracket on samples π/(4 w_v) apart,
then bisection), and there the spool sticks or reverses. The friction is then piecewise
affine in time, ``+-f_hs`` while sliding and ``K_v u - s`` while stuck, and the spool with it
is the spool without hysteresis under the equivalent command ``u - f / K_v``: affine too (while
stuck, the constant ``s / K_v``). :func:`exact_commands` returns that command on the grid refined
by the events; integrating the model without hysteresis under it is the model with the sign,
to the integrator's tolerance.
"""

from __future__ import annotations

import dataclasses
import math
import weakref

import numpy as np

from .physics.bundle import BundleModel

#: The velocity's zeros are bracketed on samples this fraction of a period (2 pi / w_v) apart.
SAMPLE_FRACTION = 1.0 / 8.0
#: ... evaluated this many at a time from one state (the over-damped closed form's cosh).
CHUNK = 64
#: An event this close to a grid point [fraction of the span] is taken at the grid point.
SNAP = 1e-10
#: More events than this in one interval is refused (a Coulomb spool stops in finitely many).
MAX_EVENTS = 10000
#: A pull that exceeds f_hs by less than this fraction of it holds the spool (rounding: a
#: spool let slide on a pull f_hs (1 + 1e-16) turns at once, and again, without end).
HOLD_TOLERANCE = 1e-9

_VARIANTS: "weakref.WeakKeyDictionary[BundleModel, dict]" = weakref.WeakKeyDictionary()


def has_hysteresis(model: BundleModel) -> bool:
    """Whether the model's spool has Coulomb friction to replay exactly (a dynamic spool with
    f_hs > 0)."""
    return getattr(model.spool, "hysteresis", 0.0) > 0.0


def without_hysteresis(model: BundleModel) -> BundleModel:
    """The same model with f_hs = 0 (built once per model)."""
    return _variant(model, hysteresis=0.0)


def without_stiction(model: BundleModel) -> BundleModel:
    """The same model with its friction stand-in's stiction dropped (:meth:`~orv_ocp.physics.
    spool.DynamicSpool.friction`); the model itself where it has none."""
    return _variant(model, stiction=0.0) if has_hysteresis(model) else model


def _variant(model: BundleModel, **spool) -> BundleModel:
    """The model with ``spool``'s fields replaced in its spool (built once per model and change)."""
    key = tuple(sorted(spool.items()))
    built = _VARIANTS.setdefault(model, {})
    if key not in built:
        built[key] = BundleModel(valve=model.valve, spool=dataclasses.replace(model.spool, **spool),
                                 fams=model.fams, load=model.load,
                                 supply_pressure=model.supply_pressure,
                                 tank_pressure=model.tank_pressure, fluid=model.fluid)
    return built[key]


def exact_commands(model: BundleModel, x0: np.ndarray, grid: np.ndarray, coeffs: np.ndarray,
                   samples: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The equivalent commands of the model's spools with the exact sign (module docstring).
    ``x0``: the initial state [SI]; ``coeffs`` (2 nu, N): column k holds (c0, c1) of
    u = c0 + c1 t on (grid[k-1], grid[k]] (:func:`~orv_ocp.simulate.integrate`'s form);
    ``samples``: more times [s] to have on the refined grid (a replay's, within ``grid``).
    Returns the refined grid (every point of ``grid`` and of ``samples``, and every event), the
    equivalent commands' coefficients on it (same form), and where ``samples``' points (default
    ``grid``'s) are in the refined one."""
    grid = np.asarray(grid, float)
    samples = grid if samples is None else np.asarray(samples, float)
    nu = len(model.controls)
    per = len(model.spool.states_per_spool)
    span = max(grid[-1] - grid[0], 1e-300)
    schedules = [_schedule(model.spool, float(x0[j * per]), float(x0[j * per + 1]), grid,
                           coeffs[j], coeffs[nu + j], SNAP * span) for j in range(nu)]
    fine = np.unique(np.concatenate([grid, samples] + [t for t, _, _ in schedules]))
    # (an event within SNAP of a point before it is dropped: the integrator needs distinct times)
    fine = fine[np.r_[True, np.diff(fine) > SNAP * span] | np.isin(fine, grid)
                | np.isin(fine, samples)]
    mids = 0.5 * (fine[:-1] + fine[1:])
    out = np.zeros((2 * nu, len(fine)))
    for j, (t, c0, c1) in enumerate(schedules):
        k = np.clip(np.searchsorted(t, mids), 1, len(t) - 1)
        out[j, 1:], out[nu + j, 1:] = c0[k], c1[k]
    out[:, 0] = out[:, 1] if len(fine) > 1 else 0.0
    return fine, out, np.searchsorted(fine, samples)


def _schedule(spool, s: float, v: float, grid: np.ndarray, c0: np.ndarray, c1: np.ndarray,
              snap: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One spool's events and equivalent command from (s [m], v [m/s]) at grid[0]: the times
    (grid[0], then each segment's end) and each segment's (c0, c1), index i on (t[i-1], t[i]]."""
    K, f = spool.gain, spool.hysteresis
    held = f * (1.0 + HOLD_TOLERANCE)
    times, e0, e1 = [grid[0]], [0.0], [0.0]
    mode = None                         # +1 / -1 sliding, 0 stuck; decided at the first point
    for k in range(1, len(grid)):
        a, b = grid[k - 1], grid[k]
        u0, u1 = c0[k], c1[k]

        def pull(t):                    # the command's pull on the spool, K u - s [m]
            return K * (u0 + u1 * t) - s

        t = a
        if mode is None or v == 0.0:      # at rest (or at the start): it sticks or breaks free
            mode = int(np.sign(v))
        for _ in range(MAX_EVENTS):
            if mode == 0:
                if abs(pull(t)) > held:                # the pull beats the friction: it slides
                    mode, v = int(np.sign(pull(t))), 0.0
                    continue
                end = _unsticks(K, held, s, u0, u1, t, b)
                if end < b - snap:
                    times.append(end), e0.append(s / K), e1.append(0.0)
                    mode, t, v = int(np.sign(K * u1)), end, 0.0
                    continue
                times.append(b), e0.append(s / K), e1.append(0.0)
                break
            end, s_end, v_end = _slides(spool, s, v, mode, u0, u1, t, b, snap)
            times.append(end), e0.append(u0 - f * mode / K), e1.append(u1)
            s, v, t = s_end, v_end, end
            if end >= b:
                break
            # the velocity vanished: the spool sticks, or the pull turns it back
            v = 0.0
            mode = 0 if abs(pull(t)) <= held else int(np.sign(pull(t)))
        else:
            raise RuntimeError(f"the spool's hysteresis: more than {MAX_EVENTS} events on "
                               f"t = {a:.6g} to {b:.6g} s")
    return np.array(times), np.array(e0), np.array(e1)


def _unsticks(K: float, f: float, s: float, u0: float, u1: float, t: float, b: float) -> float:
    """When a spool stuck at ``s`` [m] at time ``t`` breaks free under u = u0 + u1 t: the pull
    K u - s reaches +-f (``b`` if not before it)."""
    if u1 == 0.0:
        return b
    edges = [((s + f) / K - u0) / u1, ((s - f) / K - u0) / u1]
    later = [e for e in edges if e > t]
    return min(min(later), b) if later else b


def _slides(spool, s: float, v: float, mode: int, u0: float, u1: float, t: float, b: float,
            snap: float) -> tuple[float, float, float]:
    """Slide with the friction ``mode`` f_hs from (s, v) at ``t`` until the velocity vanishes
    or ``b``: that time, and (s, v) there."""
    K, f = spool.gain, spool.hysteresis
    step = SAMPLE_FRACTION * 2.0 * math.pi / spool.omega
    while t < b:
        length = min(b - t, CHUNK * step)
        n = max(int(math.ceil(length / step)), 2)
        local = np.linspace(0.0, length, n + 1)
        alpha, beta = K * (u0 + u1 * t) - f * mode, K * u1
        S, V = spool.motion(s, v, local, alpha, beta)
        turned = np.nonzero(mode * V[1:] <= 0.0)[0]
        if turned.size:
            i = turned[0] + 1
            lo, hi = local[i - 1], local[i]
            for _ in range(200):            # bisection on the closed form
                mid = 0.5 * (lo + hi)
                if mode * spool.motion(s, v, np.array([mid]), alpha, beta)[1][0] > 0.0:
                    lo = mid
                else:
                    hi = mid
                if hi - lo <= 1e-15 * max(abs(t), 1e-300) + 1e-18:
                    break
            end = t + hi
            if end >= b - snap:
                end = b
            S1, _ = spool.motion(s, v, np.array([end - t]), alpha, beta)
            return end, float(S1[0]), 0.0
        s, v, t = float(S[-1]), float(V[-1]), t + length
    return b, s, v
