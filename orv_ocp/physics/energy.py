"""Energy rates (MODEL.md section 4) [W]: what the ORV vs MVS comparison is about.

``supply - tank_return = meter_in + exhaust + crossflow + work + compression`` holds exactly,
term by term, because each rate is built from the same flows as the pressure equation.
Throttling loss = meter_in + exhaust + crossflow.
"""

from __future__ import annotations

#: Names of the energy books, in the order of :func:`power_terms` and of every result file.
ENERGY_KEYS = ("supply", "meter_in", "exhaust", "crossflow", "work", "compression", "tank_return")


def power_terms(supply_pressure, tank_pressure, pressure, supply_flow, tank_flow,
                crossflows, volume_rate, compression_rate) -> dict:
    """Energy rates [W] from flows [m^3/s] and pressures [Pa].

    ``supply_flow[k]`` into unit k from supply, ``tank_flow[k]`` out of unit k to tank,
    ``crossflows`` as (i, j, Q_ij) from i to j, ``volume_rate[k]`` dV_k/dt [m^3/s],
    ``compression_rate[k]`` = beta (V_k + V_dead) dP_k/dt [m^3/s].
    """
    n = len(pressure)
    return {
        "supply": sum(supply_pressure * supply_flow[k] for k in range(n)),
        "meter_in": sum((supply_pressure - pressure[k]) * supply_flow[k] for k in range(n)),
        "exhaust": sum((pressure[k] - tank_pressure) * tank_flow[k] for k in range(n)),
        "crossflow": sum(((pressure[i] - pressure[j]) * q for i, j, q in crossflows), 0.0),
        "work": sum(pressure[k] * volume_rate[k] for k in range(n)),
        "compression": sum(pressure[k] * compression_rate[k] for k in range(n)),
        "tank_return": sum(tank_pressure * tank_flow[k] for k in range(n)),
    }


def balance_residual(books: dict) -> float:
    """``supply - tank_return - (losses + work + compression)`` [J]: zero when the books close."""
    return (books["supply"] - books["tank_return"] - books["meter_in"] - books["exhaust"]
            - books["crossflow"] - books["work"] - books["compression"])


def throttling_loss(books: dict) -> float:
    """Meter-in + exhaust + crossflow [J]."""
    return books["meter_in"] + books["exhaust"] + books["crossflow"]


def efficiency(books: dict) -> float | None:
    """Mechanical work / supply energy [-]; None when no supply energy was drawn."""
    return books["work"] / books["supply"] if books["supply"] > 0 else None
