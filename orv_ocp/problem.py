"""Problem files (``../shared/FORMAT.md``): TOML in, validated SI dataclasses out.

``load(path)`` reads a file, ``from_dict(table)`` a parsed one. Every physical value may be a
number (SI) or a quantity string; defaults come from the parameter sets in ``models/``
(the Moog G761 valve, the seed's FAM, hydraulic oil), chosen per table by ``preset``.
Air (``[fluid] kind = "air"``, MODEL.md 8) keeps gauge pressures, as every file does: the model's
pressures are gauge and the fluid converts to absolute in its own formulas.
"""

from __future__ import annotations

import os

import copy
import math
import tomllib
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from .checks import Section, check_keys, unknown_key
from .errors import ProblemError
from .physics.bundle import BundleModel
from .physics.fluids import STANDARD_ATMOSPHERE, Air, Liquid
from .physics.fam import (FREE_STRAIN_MAX_PRESSURE, MAGIC_ANGLE, TonduLopezFAM, contraction_range,
                          free_strain_polynomial)
from .physics.loads import FreeLoad, IsometricLoad, MassSpringLoad
from .physics.orifice import PneumaticOrifice, flow_coefficient
from .physics.spool import DynamicSpool, IdealSpool
from .physics.valves import MVS, ORV, Ports, SeedFeed, SupplyChamber
from .quantities import describe

SYSTEMS = ("orv", "mvs")
LOADS = ("free", "isometric", "mass-spring")
MAX_UNITS = 16
TOP_LEVEL = ("name", "system", "units", "supply", "fluid", "valve", "fam", "load", "simulate",
             "ocp", "mpc")
SUPPLY_KEYS = ("pressure", "tank_pressure")
FLUID_KEYS = ("preset", "kind", "bulk_modulus", "compressibility", "temperature",
              "polytropic_exponent", "atmosphere")
FLUIDS = ("liquid", "air")
#: Air's defaults where neither the file nor its preset gives them (MODEL.md 8).
AIR_DEFAULTS = {"temperature": "20 degC", "polytropic_exponent": 1.0,
                "atmosphere": STANDARD_ATMOSPHERE}
LIQUID_ONLY_FLUID = ("bulk_modulus", "compressibility")
#: Air's critical temperature [K] (nitrogen's 126.2 K, oxygen's 154.6 K): the ideal gas of MODEL.md 8
#: holds well above it, and below it air condenses at the pressures a FAM works at.
AIR_CRITICAL_TEMPERATURE = 132.5
AIR_ONLY_FLUID = ("temperature", "polytropic_exponent", "atmosphere")
LIQUID_ONLY_VALVE = ("rated_flow", "rated_pressure_drop", "regularisation_pressure")
AIR_ONLY_VALVE = ("sonic_conductance", "critical_pressure_ratio")
SIMULATE_KEYS = ("duration", "spool_points", "spool_rate", "spool_start", "samples",
                 "initial_pressure")
DEFAULT_PRESETS = {"valve": "moog_g761", "fam": "seed_fam", "fluid": "hydraulic_oil"}
#: The valve preset of an air problem that names none: a pneumatic proportional valve.
AIR_VALVE_PRESET = "festo_mpye_5_m5"


def shipped(folder: str) -> Path:
    """A data folder shipped with orv-ocp (``models``, ``problems``): inside the installed
    package, or beside it in a source checkout."""
    here = Path(__file__).resolve().parent
    for candidate in (here / folder, here.parent / folder):
        if candidate.is_dir():
            return candidate
    raise FileNotFoundError(f"orv-ocp's {folder}/ folder is missing from the installation")


def preset(name: str, table: str) -> dict:
    """The ``[table]`` of the parameter set ``models/<name>.toml``."""
    models = shipped("models")
    known = sorted(p.stem for p in models.glob("*.toml"))
    if not isinstance(name, str) or name not in known:
        raise ProblemError(f"[{table}] preset must be one of {', '.join(known)} (got {name!r})")
    return tomllib.loads((models / f"{name}.toml").read_text()).get(table, {})


@dataclass(frozen=True)
class ValveSpec:
    """The valve, SI: flows [m^3/s], pressures [Pa], lengths [m], rates [m/s], f [Hz]; a liquid's
    is rated by ``rated_flow`` and ``rated_pressure_drop`` (0 for air), an air valve by
    ``sonic_conductance`` C_max [m^3/(s Pa)] of one metering path at full opening and its
    ``critical_pressure_ratio`` b (0 for a liquid; MODEL.md 8)."""

    rated_flow: float
    rated_pressure_drop: float
    port_width: float
    lap: float
    model: str
    radial_clearance: float
    supply_port_width: float
    crossflow: bool
    crossflow_gate: str
    crossflow_width: float
    regularisation_pressure: float
    opening_smoothing: float
    spool: str
    max_spool_rate: float
    natural_frequency: float
    damping: float
    gain: float
    hysteresis: float
    hysteresis_velocity: float
    sonic_conductance: float = 0.0
    critical_pressure_ratio: float = 0.0
    #: the NLP's friction stand-in's stiction (1: the problem's; 0: none, for the continuation's
    #: first NLP: :meth:`widened`, :meth:`~orv_ocp.physics.spool.DynamicSpool.friction`)
    stiction: float = 1.0

    @property
    def flow_coefficient(self) -> float:
        """Conductance per metre of opening: a liquid's c_v [m^3/s/(m sqrt(Pa))], seed eq. 2
        with x_max = port width; air's C_max / w [m^3/(s Pa m)] (MODEL.md 8)."""
        if self.sonic_conductance > 0:
            return self.sonic_conductance / self.port_width
        return flow_coefficient(self.rated_flow, self.rated_pressure_drop, self.port_width)

    @property
    def friction_stand_in(self) -> bool:
        """Whether an NLP of this valve has a friction stand-in (a dynamic spool with
        hysteresis: :meth:`~orv_ocp.physics.spool.DynamicSpool.friction`)."""
        return self.spool == "dynamic" and self.hysteresis > 0.0

    def widened(self, factor: float) -> dict[str, float]:
        """Overrides that make the valve's numerical stand-ins ``factor`` times wider: the
        smooth friction that stands in for the dynamic spool's hysteresis ``f_hs sign(s')``
        (:meth:`~orv_ocp.physics.spool.DynamicSpool.friction`) with its width v_h
        (``hysteresis_velocity`` [m/s]) ``factor`` times wider and without its stiction (a
        spool held by its friction answers no small change of its command: an NLP started
        where the spools stick would find every direction flat). Empty where the valve has
        none (no hysteresis, an ideal spool), or for ``factor`` 1. The solve strategy's first
        solve may use them (``[ocp] continuation``); the replay never does."""
        if factor == 1.0 or not self.friction_stand_in:
            return {}
        return {"hysteresis_velocity": factor * self.hysteresis_velocity, "stiction": 0.0}


@dataclass(frozen=True)
class LoadSpec:
    """The load: ``kind``; isometric ``contraction`` [m]; mass-spring ``mass`` [kg],
    ``stiffness`` [N/m], ``damping`` [N s/m], ``preload`` [N]."""

    kind: str
    contraction: float = 0.0
    mass: float = 0.0
    stiffness: float = 0.0
    damping: float = 0.0
    preload: float = 0.0


@dataclass(frozen=True)
class SimulateSpec:
    """A prescribed spool trajectory: ``points`` rows [t, s_1, ...] (s, m), piecewise linear;
    ``samples`` output points; ``initial_pressure`` [Pa] per unit."""

    duration: float
    points: tuple[tuple[float, ...], ...]
    samples: int
    initial_pressure: tuple[float, ...]


@dataclass(frozen=True)
class Problem:
    """A validated problem, every value in SI units. ``raw`` is the table it came from;
    ``ocp`` and ``mpc`` its validated ``[ocp]`` and ``[mpc]`` tables
    (:class:`~orv_ocp.tasks.OCPSettings`, :class:`~orv_ocp.mpc.controller.MPCSettings`), or
    None where the file has none."""

    name: str
    system: str
    units: int
    supply_pressure: float
    tank_pressure: float
    compressibility: float | None
    valve: ValveSpec
    fams: tuple[TonduLopezFAM, ...]
    load: LoadSpec
    simulate: SimulateSpec | None = None
    air: Air | None = None
    ocp: Any = field(default=None, compare=False, repr=False)
    mpc: Any = field(default=None, compare=False, repr=False)
    raw: dict = field(default_factory=dict, compare=False, repr=False)
    source: Path | None = field(default=None, compare=False)

    @property
    def smoothing_free(self) -> bool:
        """Whether the valve is smooth as stated, so an NLP needs no smoothing of its own: a
        radial clearance and no seed crossflow gate (MODEL.md 7.1)."""
        v = self.valve
        return v.radial_clearance > 0 and not (v.model == "seed" and v.crossflow)

    @property
    def fluid(self) -> Liquid | Air:
        """The working fluid: air (MODEL.md 8) or a liquid of the problem's compressibility."""
        return self.air if self.air is not None else Liquid(self.compressibility)

    @property
    def model_has_force(self) -> bool:
        """Whether the load takes a force (isometric, mass-spring), so force can be tracked."""
        return self.load.kind != "free"

    def model(self, **valve_overrides: Any) -> BundleModel:
        """The physical model (CasADi). ``valve_overrides`` replace :class:`ValveSpec` fields,
        e.g. ``crossflow_gate="smooth"`` for an NLP."""
        v = replace(self.valve, **valve_overrides) if valve_overrides else self.valve
        law = (PneumaticOrifice(self.air, v.critical_pressure_ratio) if self.air is not None
               else None)
        ports = Ports(v.flow_coefficient, v.port_width, v.lap, v.regularisation_pressure,
                      v.opening_smoothing, v.radial_clearance, law)
        feed = (SupplyChamber(v.supply_port_width) if v.model == "chamber" else
                SeedFeed(v.crossflow, v.crossflow_gate, v.crossflow_width))
        valve = {"orv": ORV, "mvs": MVS}[self.system](ports, self.units, feed)
        spool = (IdealSpool(v.max_spool_rate) if v.spool == "ideal" else
                 DynamicSpool(v.natural_frequency, v.damping, v.gain, v.hysteresis,
                              v.hysteresis_velocity, v.max_spool_rate, v.stiction))
        load = {"free": lambda: FreeLoad(),
                "isometric": lambda: IsometricLoad(self.load.contraction),
                "mass-spring": lambda: MassSpringLoad(self.load.mass, self.load.stiffness,
                                                      self.load.damping, self.load.preload),
                }[self.load.kind]()
        return BundleModel(valve=valve, spool=spool, fams=self.fams, load=load,
                           supply_pressure=self.supply_pressure, tank_pressure=self.tank_pressure,
                           fluid=self.fluid)

    def parameters(self) -> dict:
        """Every resolved parameter, SI units (the ``parameters`` block of a result file)."""
        return {
            "system": self.system, "units": self.units,
            "supply": {"pressure": self.supply_pressure, "tank_pressure": self.tank_pressure},
            "fluid": ({"kind": "air", **{k: v for k, (v, _) in self.air.parameters.items()}}
                      if self.air is not None else
                      {"compressibility": self.compressibility,
                       "bulk_modulus": 1.0 / self.compressibility}),
            "valve": {**asdict(self.valve), "flow_coefficient": self.valve.flow_coefficient},
            "fam": [asdict(f) for f in self.fams],
            "load": asdict(self.load),
            "simulate": asdict(self.simulate) if self.simulate else None,
        }


def read_toml(path: str | Path, what: str) -> dict:
    """A TOML file's table; ``what`` names it in the one-line error ("problem file 'x.toml'")."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise ProblemError(f"{what} cannot be read ({exc.strerror})") from None
    except UnicodeDecodeError as exc:
        raise ProblemError(f"{what} must be UTF-8 text (byte {exc.object[exc.start]:#04x} at "
                           f"offset {exc.start} is not)") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ProblemError(f"{what} is not valid TOML ({exc})") from None


def load(path: str | Path) -> Problem:
    """Read and validate a problem file. Raises :class:`ProblemError` (one line)."""
    if isinstance(path, dict):
        raise TypeError("load takes a problem file's path (got a dict: orv_ocp.from_dict(table) "
                        "validates a table)")
    if not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"load takes a problem file's path (got {type(path).__name__})")
    path = Path(path)
    return from_dict(read_toml(path, f"problem file {str(path)!r}"), source=path)


def as_problem(problem, who: str) -> "Problem":
    """``problem`` as a :class:`Problem`: itself, or the problem file at that path (loaded);
    TypeError naming ``who`` for anything else."""
    if isinstance(problem, Problem):
        return problem
    if isinstance(problem, (str, os.PathLike)):
        return load(problem)
    raise TypeError(f"{who} takes a Problem (orv_ocp.load(path), orv_ocp.from_dict(table)) or a "
                    f"problem file's path (got {type(problem).__name__})")


def from_dict(table: dict, *, source: Path | None = None) -> Problem:
    """Validate a parsed problem table (as :func:`load` after TOML parsing): every table,
    ``[ocp]`` and ``[mpc]`` included, whatever the problem is later used for."""
    if not isinstance(table, dict):
        raise ProblemError(f"a problem must be a table (got {table!r})")
    if source is not None and not isinstance(source, Path):
        if not isinstance(source, (str, os.PathLike)):
            raise TypeError(f"from_dict's source must be the path its relative paths resolve "
                            f"from (got {type(source).__name__})")
        source = Path(source)
    for key, value in table.items():
        if key not in TOP_LEVEL:
            raise unknown_key("", key, TOP_LEVEL, "table" if isinstance(value, dict) else "key")
    top = Section("", table)
    name = top.text("name", source.stem if source else "problem")
    system = top.choice("system", SYSTEMS)
    units = top.integer("units", minimum=1, maximum=MAX_UNITS)

    beta, air = _fluid(_section("fluid", top, FLUID_KEYS))
    supply = Section("supply", top.raw("supply"), keys=SUPPLY_KEYS)
    if air is not None:
        tank = supply.quantity("tank_pressure", "pressure", 0.0, rule=lambda p: p == 0,
                               rule_text="0 with air, which exhausts to the atmosphere (pressures "
                                         "are gauge)")
        ps = supply.quantity("pressure", "pressure", rule=lambda p: p > 0,
                             rule_text="above 0 gauge with air")
    else:
        tank = supply.nonnegative("tank_pressure", "pressure", 0.0)
        ps = supply.quantity("pressure", "pressure", rule=lambda p: p > tank,
                             rule_text=f"above tank_pressure ({describe(tank, 'pressure')})")
    supply.done()

    valve = _valve(_section("valve", top, VALVE_KEYS, AIR_VALVE_PRESET if air else None),
                   system, units, "liquid" if air is None else "air")
    fams = _fams(top, units)
    load_spec = _load(Section("load", top.raw("load", {"kind": "free"}), keys=LOAD_KEYS), fams, ps)
    sim = None
    if top.has("simulate"):
        sim = _simulate(Section("simulate", top.raw("simulate"), keys=SIMULATE_KEYS),
                        system, units, tank, ps)
    for key in ("ocp", "mpc"):
        if top.has(key) and not isinstance(top.raw(key), dict):
            raise ProblemError(f"[{key}] must be a table (got {top.raw(key)!r})")
    top.done()
    problem = Problem(name=name, system=system, units=units, supply_pressure=ps,
                      tank_pressure=tank, compressibility=beta, valve=valve, fams=fams,
                      load=load_spec, simulate=sim, air=air, raw=copy.deepcopy(table),
                      source=source)
    return _with_tasks(problem)


def _with_tasks(problem: Problem) -> Problem:
    """``problem`` holding its validated ``[ocp]`` and ``[mpc]`` tables: a bad key there is
    refused on loading, not when a solve or a controller first reads it. (Imported here: those
    layers build on :class:`Problem`.)"""
    ocp = mpc = None
    if "ocp" in problem.raw:
        from .tasks import OCP_KEYS, parse_settings

        if "mpc" in problem.raw and "objective" not in problem.raw["ocp"]:
            # an MPC file's [ocp] holds only overrides of its IPOPT path's task (the controller
            # fills the rest): its keys are checked now, its values when the controller builds
            check_keys("ocp", problem.raw["ocp"], OCP_KEYS)
        else:
            ocp = parse_settings(problem)
    if "mpc" in problem.raw:
        from .mpc.controller import parse_mpc

        mpc = parse_mpc(problem)
        if mpc.plant:          # the plant is a problem too: refuse its bad keys now
            from .sweep import apply

            plant = {k: v for k, v in problem.raw.items() if k != "mpc"}
            try:
                from_dict(apply(plant, mpc.plant, "mpc.plant", "the problem"), source=problem.source)
            except ProblemError as exc:
                said = str(exc)
                raise ProblemError(said if said.startswith("[mpc.plant]") else
                                   f"[mpc.plant] {said}") from None
    return replace(problem, ocp=ocp, mpc=mpc) if ocp or mpc else problem


def _section(name: str, top: Section, keys, default_preset: str | None = None) -> Section:
    """A table whose defaults come from its preset (``preset = "..."``, or ``default_preset``,
    or the table's default one)."""
    table = top.raw(name, {})
    if not isinstance(table, dict):
        raise ProblemError(f"[{name}] must be a table (got {table!r})")
    chosen = table.get("preset", default_preset or DEFAULT_PRESETS[name])
    sec = Section(name, table, preset(chosen, name), keys=keys)
    sec.read.add("preset")
    return sec


def _fluid(fluid: Section) -> tuple[float | None, Air | None]:
    """(compressibility [1/Pa], None) for a liquid, (None, :class:`Air`) for air."""
    kind = fluid.choice("kind", FLUIDS, "liquid")
    if kind == "air":
        for key in LIQUID_ONLY_FLUID:
            if fluid.has(key):
                raise ProblemError(f"[fluid] {key} is a liquid's key: air's stiffness follows from "
                                   f"its pressure (got {key} = {fluid.table[key]!r} with kind = \"air\")")
        fluid.read.update(LIQUID_ONLY_FLUID)      # a liquid preset's defaults do not apply
        air = Air(
            temperature=fluid.quantity("temperature", "temperature", AIR_DEFAULTS["temperature"],
                                       rule=lambda t: t > AIR_CRITICAL_TEMPERATURE,
                                       rule_text=f"above air's critical temperature, "
                                                 f"{AIR_CRITICAL_TEMPERATURE:g} K (below it the "
                                                 f"gas condenses under pressure; a bare number "
                                                 f"is kelvin)"),
            polytropic_exponent=fluid.quantity(
                "polytropic_exponent", "dimensionless", AIR_DEFAULTS["polytropic_exponent"],
                rule=lambda n: 1.0 <= n <= 1.4,
                rule_text="between 1 (isothermal) and 1.4 (adiabatic)"),
            atmosphere=fluid.quantity("atmosphere", "pressure", AIR_DEFAULTS["atmosphere"],
                                      rule=lambda p: 1e4 <= p <= 2e5,
                                      rule_text="between 10 kPa and 200 kPa (absolute)"))
        fluid.done()
        return None, air
    for key in AIR_ONLY_FLUID:
        if fluid.has(key):
            raise ProblemError(f"[fluid] {key} is a key of kind = \"air\" (got {key} = "
                               f"{fluid.table[key]!r} with a liquid)")
    fluid.read.update(AIR_ONLY_FLUID)
    if fluid.has("bulk_modulus") and fluid.has("compressibility"):
        raise ProblemError("[fluid] give bulk_modulus or compressibility, not both")
    if fluid.has("compressibility"):
        beta = fluid.quantity("compressibility", "compressibility",
                              rule=lambda c: 1e-11 <= c <= 1e-4,
                              rule_text="between 1e-11 and 1e-4 1/Pa (a bulk modulus of 10 kPa to 100 GPa)")
    else:
        beta = 1.0 / fluid.quantity("bulk_modulus", "pressure",
                                    rule=lambda k: 1e4 <= k <= 1e11,
                                    rule_text="between 10 kPa and 100 GPa")
    fluid.done()
    return beta, None


SEED_ONLY = ("crossflow", "crossflow_gate", "crossflow_width")
#: (``stiction`` is the solve strategy's, no file key: :meth:`ValveSpec.widened`)
VALVE_KEYS = ("preset", *(f.name for f in fields(ValveSpec) if f.name != "stiction"))
LOAD_KEYS = tuple(f.name for f in fields(LoadSpec))
FAM_KEYS = ("preset", *(f.name for f in fields(TonduLopezFAM)))


def _valve(v: Section, system: str, units: int, fluid: str = "liquid") -> ValveSpec:
    width = v.positive("port_width", "length")
    lap = v.nonnegative("lap", "length")
    model = v.choice("model", ("chamber", "seed"))
    wrong = LIQUID_ONLY_VALVE if fluid == "air" else AIR_ONLY_VALVE
    for key in wrong:
        if v.has(key):
            raise ProblemError(
                f"[valve] {key} is not a key of a valve for {fluid} (got {key} = {v.table[key]!r}); "
                + ("air's valve is rated by sonic_conductance and critical_pressure_ratio"
                   if fluid == "air" else "sonic_conductance and critical_pressure_ratio need "
                   "[fluid] kind = \"air\""))
    v.read.update(wrong)                          # the other fluid's preset defaults
    if fluid == "air" and model == "seed":
        raise ProblemError("[valve] model must be \"chamber\" with air (got \"seed\": the seed's "
                           "eq. 4 crossflow was written for a liquid)")
    clearance = v.quantity("radial_clearance", "length",
                           rule=lambda c: 0 <= c <= 0.5 * width,
                           rule_text=f"between 0 and half the port width ({describe(0.5 * width, 'length')})")
    spool = v.choice("spool", ("ideal", "dynamic"))
    if model == "chamber":
        for key in SEED_ONLY:
            if v.has(key):
                raise ProblemError(
                    f"[valve] {key} is not a key of model = \"chamber\", whose crossflow follows "
                    f"from the supply chamber (got {key} = {v.table[key]!r}); a file written before "
                    f"the chamber model states model = \"seed\" to keep its meaning")
        port_p = v.quantity("supply_port_width", "length", width, rule=lambda p: p > 0,
                            rule_text="positive")
        crossflow, gate = False, "exact"
    else:
        if v.has("supply_port_width"):
            raise ProblemError(f"[valve] supply_port_width needs model = \"chamber\" (got model = "
                               f"\"seed\", supply_port_width = {v.table['supply_port_width']!r})")
        port_p = width
        if system == "mvs" and v.has("crossflow") and v.table["crossflow"] is not False:
            raise ProblemError(f"[valve] crossflow must be false for the mvs (got {v.table['crossflow']!r})")
        crossflow = v.boolean("crossflow") if system == "orv" else False
        gate = v.choice("crossflow_gate", ("exact", "smooth"))
        if crossflow and clearance > 0:
            raise ProblemError(
                f"[valve] radial_clearance must be 0 with the seed's crossflow, whose gate (both "
                f"ports open) means nothing once every port leaks (got "
                f"{describe(clearance, 'length')}); set radial_clearance = \"0 mm\", "
                f"crossflow = false, or model = \"chamber\"")
    v.read.update(SEED_ONLY)
    smoothing = v.quantity("opening_smoothing", "length", 0.0,
                           rule=lambda e: 0 <= e <= 0.25 * width,
                           rule_text="between 0 and a quarter of port_width")
    if smoothing > 0 and clearance > 0:
        raise ProblemError(f"[valve] opening_smoothing must be 0 with a radial clearance, which "
                           f"rounds the openings itself (got {describe(smoothing, 'length')})")
    default_gain = (units - 1) * (width + lap) + width + 0.5 * lap if system == "orv" \
        else width + 0.5 * lap
    air = fluid == "air"
    spec = ValveSpec(
        rated_flow=0.0 if air else v.positive("rated_flow", "flow"),
        rated_pressure_drop=0.0 if air else v.positive("rated_pressure_drop", "pressure"),
        port_width=width, lap=lap, model=model, radial_clearance=clearance,
        supply_port_width=port_p,
        crossflow=crossflow,
        crossflow_gate=gate,
        crossflow_width=v.positive("crossflow_width", "length", 1e-5),
        regularisation_pressure=0.0 if air else v.positive("regularisation_pressure", "pressure"),
        opening_smoothing=smoothing,
        spool=spool,
        max_spool_rate=v.positive("max_spool_rate", "velocity"),
        natural_frequency=v.positive("natural_frequency", "frequency"),
        damping=v.positive("damping", "dimensionless"),
        gain=v.positive("gain", "length", default_gain),
        hysteresis=v.nonnegative("hysteresis", "length"),
        hysteresis_velocity=v.positive("hysteresis_velocity", "velocity"),
        sonic_conductance=v.positive("sonic_conductance", "conductance") if air else 0.0,
        critical_pressure_ratio=v.quantity(
            "critical_pressure_ratio", "dimensionless", rule=lambda b: 0 < b < 0.99,
            rule_text="between 0 and 0.99, exclusive (ISO 6358 b; its laminar branch starts at "
                      "a ratio of 0.999)") if air else 0.0,
    )
    v.done()
    return spec


def _fams(top: Section, units: int) -> tuple[TonduLopezFAM, ...]:
    raw = top.raw("fam", {})
    tables = raw if isinstance(raw, list) else [raw] * units
    if isinstance(raw, list) and len(raw) != units:
        raise ProblemError(f"[[fam]] must have one table per unit ({units}) (got {len(raw)})")
    fams = []
    for k, table in enumerate(tables):
        if not isinstance(table, dict):
            raise ProblemError(f"[fam] must be a table (got {table!r})")
        name = f"fam.{k + 1}" if isinstance(raw, list) else "fam"
        f = Section(name, table, preset(table.get("preset", DEFAULT_PRESETS["fam"]), "fam"),
                    keys=FAM_KEYS)
        f.read.add("preset")
        fams.append(TonduLopezFAM(
            braid_angle=f.quantity("braid_angle", "angle", rule=lambda a: math.radians(1.0) <= a < MAGIC_ANGLE,
                                   rule_text="from 1 deg to below 54.74 deg (arctan sqrt 2, the magic angle)"),
            radius=f.positive("radius", "length"),
            length=f.positive("length", "length"),
            dead_volume=f.nonnegative("dead_volume", "volume"),
        ))
        f.done()
    return tuple(fams)


def _load(sec: Section, fams, supply_pressure: float) -> LoadSpec:
    kind = sec.choice("kind", LOADS)
    if kind == "free":
        sec.done()
        if supply_pressure > FREE_STRAIN_MAX_PRESSURE:
            raise ProblemError(
                f"[supply] pressure must be at most 0.7 MPa with the free load, the free-strain "
                f"fit's range (got {describe(supply_pressure, 'pressure')})")
        strain = float(free_strain_polynomial(supply_pressure))
        for f in fams:
            if strain >= f.max_strain:
                raise ProblemError(
                    f"[fam] braid_angle must give a zero-force strain above the free strain "
                    f"{strain:.3f} at supply pressure with the free load (got "
                    f"{math.degrees(f.braid_angle):.4g} deg: zero force at {f.max_strain:.3f})")
        return LoadSpec(kind)
    if kind == "isometric":
        stretch, shortest = contraction_range(fams)
        x0 = sec.quantity("contraction", "length", rule=lambda x: stretch < x < shortest,
                          rule_text=f"between the stretch limit l0 (1 - 1/cos(braid_angle)) "
                                    f"({stretch:.4g} m: the braid's fibres straight, no volume) "
                                    f"and the zero-force contraction ({shortest:.4g} m)")
        sec.done()
        return LoadSpec(kind, contraction=x0)
    spec = LoadSpec(kind, mass=sec.positive("mass", "mass"),
                    stiffness=sec.nonnegative("stiffness", "stiffness", 0.0),
                    damping=sec.nonnegative("damping", "damping", 0.0),
                    preload=sec.quantity("preload", "force", 0.0))
    sec.done()
    return spec


def _simulate(sec: Section, system: str, units: int, tank: float, ps: float) -> SimulateSpec:
    spools = 1 if system == "orv" else units
    if sec.has("spool_points"):
        if sec.has("spool_rate") or sec.has("spool_start"):
            raise ProblemError("[simulate] give spool_points or spool_rate/spool_start, not both")
        rows = sec.number_rows("spool_points", 1 + spools)
        times = [r[0] for r in rows]
        if times[0] != 0.0 or any(b <= a for a, b in zip(times, times[1:])):
            raise ProblemError(f"[simulate] spool_points times must start at 0 and increase "
                               f"(got {times})")
        duration = sec.quantity("duration", "time", times[-1], rule=lambda d: d > 0,
                                rule_text="positive")
        if duration > times[-1]:   # hold the last position
            rows.append([duration] + rows[-1][1:])
        points = tuple(tuple(r) for r in rows if r[0] <= duration)
        if points[-1][0] < duration:
            points += (_interpolate(rows, duration),)
    else:
        duration = sec.positive("duration", "time")
        rate = sec.quantity("spool_rate", "velocity")
        start = sec.quantity("spool_start", "length", 0.0)
        points = ((0.0,) + (start,) * spools, (duration,) + (start + rate * duration,) * spools)
    samples = sec.integer("samples", 1001, minimum=2, maximum=1_000_000)
    initial = sec.raw("initial_pressure", tank)
    values = initial if isinstance(initial, list) else [initial] * units
    if len(values) != units:
        raise ProblemError(f"[simulate] initial_pressure must have one value per unit ({units}) "
                           f"(got {len(values)})")
    pressures = tuple(Section("simulate", {"initial_pressure": p}).quantity(
        "initial_pressure", "pressure", rule=lambda p: tank <= p <= ps,
        rule_text="between tank and supply pressure") for p in values)
    sec.done()
    return SimulateSpec(duration, points, samples, pressures)


def _interpolate(rows: list[list[float]], t: float) -> tuple[float, ...]:
    for a, b in zip(rows, rows[1:]):
        if a[0] <= t <= b[0]:
            f = (t - a[0]) / (b[0] - a[0])
            return (t,) + tuple(x + f * (y - x) for x, y in zip(a[1:], b[1:]))
    return (t,) + tuple(rows[-1][1:])
