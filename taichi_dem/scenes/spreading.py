"""The roller-spreading scene: one pass of a counter-rotating roller over a powder supply.

Geometry (x along the pass, y along the roller axis, z up; SI inside, config in the paper's units):

    x = 0 ....... roller axis at start (x_c0) ... supply heap [x_h0, x_h0 + L_s] ... formation
    zone [x_f0, x_f0 + L_f] ... free space for the surplus ... end wall

* platform: a steel plane z = 0; end walls x = 0 and x = x_hi keep the powder in the box;
* periodic along y with width ``width_mm`` (default 4 × D50);
* the supply heap is random loose packing thrown down and settled (``settle_steps``) well ahead
  of the roller; when the pass starts, the roller is placed where its front surface just
  clears the settled heap (the wedge between a large roller and the platform is long: at
  height H its front is sqrt(2R(H - gap)) ahead of its lowest line);
* the pass ends when the roller's lowest line has crossed the formation zone plus a margin;
* the layer is measured in the formation zone up to the gap height with
  :func:`taichi_dem.metrics.bed_quality`.

The paper does not state its layer thickness: the default gap is 200 µm (at least twice the
largest CCD D50), and every report says so. Settled supplies are cached (keyed by a hash of
the inputs that determine them, seed included) under ``cache_dir``.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
from dataclasses import dataclass

import numpy as np

LOOSE = 0.22  # solid fraction of the loose supply insertion (random insertion jams near 0.3)

# key: (allowed range lo, hi, unit shown to users)
RANGES = {
    "vs_mm_s": (1.0, 1000.0, "mm/s"),
    "ratio": (0.0, 5.0, ""),
    "roller_diameter_mm": (1.0, 100.0, "mm"),
    "d50_um": (10.0, 200.0, "µm"),
    "psd_spread": (0.0, 0.3, "(std/D50)"),
    "gap_um": (20.0, 2000.0, "µm"),
    "length_mm": (0.2, 50.0, "mm"),
    "width_mm": (0.05, 10.0, "mm"),
    "supply_length_mm": (0.2, 50.0, "mm"),
    "heap_height_um": (20.0, 5000.0, "µm"),
    "dt_fraction": (0.01, 1.0, "of the Rayleigh time"),
    "hamaker_scale": (1e-6, 1.0, ""),
    "sleep_speed_mm_s": (0.0, 100.0, "mm/s"),
    "sleep_steps": (1, 10**7, "steps"),
    "charge_factor": (0.0, 1.0, "(fraction of the air-breakdown charge)"),
    "settle_steps": (0, 10**8, "steps"),
    "frames": (0, 10000, ""),
    "checkpoint_interval": (0, 10**9, "steps"),
    "chaos_shift_nm": (0.0, 1e6, "nm"),
    "shear_modulus_scale": (1e-4, 10.0, "(x Table 1's 61 MPa)"),
    "skin_fraction": (0.01, 2.0, "(x the largest radius)"),
    "vdw_cutoff_um": (0.001, 100.0, "µm"),
}


#: = taichi_dem.simulation.PAIR_LISTS (repeated so that configs validate without importing Taichi)
PAIR_LISTS = ("auto", "full", "half", "colored")
CPU_PATHS = ("team", "serial", "auto")

#: sleeping threshold (mm/s): Sleep.free_fall_fraction 0.25 (a particle falling from rest cannot
#: sleep). `python -m benchmarks sleep` (benchmarks/RESULTS.md, sleep-pooled, sleep-dose): pass 1.13x
#: faster; over 156 seeds coverage -0.07 % (95 %: -0.34..+0.20), density +0.6 % (-0.6..+1.7); at
#: 20 mm/s the density moves +26 %, so scaled linearly every index moves <= 0.3 % at 0.2 mm/s
SLEEP_SPEED_MM_S = 0.2


@dataclass(frozen=True)
class SpreadConfig:
    """Every parameter of a spreading case (paper units where the paper uses them)."""

    vs_mm_s: float = 100.0            # roller translational velocity V_s
    ratio: float = 0.5                # V_r / V_s
    roller_diameter_mm: float = 40.0
    d50_um: float = 50.0
    psd: str = "normal"               # "normal" | "lognormal" | path to a PSD CSV
    psd_spread: float = 0.1           # std/D50 (normal) or ln-sigma (lognormal)
    gap_um: float = 200.0             # layer thickness: not stated in the paper, our default
    length_mm: float = 1.2            # formation (measurement) zone length
    width_mm: float | None = None     # periodic width; None = 4 × D50
    supply_length_mm: float = 1.2
    heap_height_um: float = 420.0
    counter_rotating: bool = True
    cohesion: bool = True             # Table 1 Hamaker constants (eq. 11-12), scaled by hamaker_scale
    hamaker_scale: float = 0.007      # asperity reduction: granular Bond number ~10 at D50 = 50 µm
    charge_factor: float = 0.0        # Table 1 "charge generation factor" (0.03); 0 = no charges
    sleep_speed_mm_s: float = SLEEP_SPEED_MM_S  # slower than this for sleep_steps: sleep; 0 = never
    sleep_steps: int = 2000
    seed: int = 0
    precision: str = "f64"
    arch: str = "cpu"
    pair_list: str = "auto"           # Simulation(pair_list=...): "auto" | "full" | "half" | "colored"
    cpu_path: str = "team"            # "team": all Taichi threads, many steps per launch (from
    #   paths.SERIAL_BELOW_TEAM particles, with >= 2 threads); "serial"; "auto": PathChooser times both.
    #   Same bits on every path. Default pass: team 54.3 / 55.5 s, auto 61.9 s, serial 82.4 s
    dt_fraction: float = 0.15
    settle_steps: int = 30000
    frames: int = 20
    checkpoint_interval: int = 100000
    cache_dir: str = "runs/.supply_cache"
    chaos_shift_nm: float | None = None  # diagnostic: shift the highest particle by this at the pass start
    shear_modulus_scale: float | None = None  # powder G x this (stiffness scaling); None = Table 1's 61 MPa
    skin_fraction: float | None = None  # Verlet skin / largest radius; None = Simulation's default (0.2)
    vdw_cutoff_um: float | None = None  # vdW zero beyond this gap; None = where it is 1 % of the weight

    def validate(self) -> "SpreadConfig":
        for key, (lo, hi, unit) in RANGES.items():
            v = getattr(self, key)
            if v is None:
                continue
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v) or not lo <= v <= hi:
                raise ValueError(f"{key} must be in [{lo:g}, {hi:g}] {unit}, got {v!r}")
        for key in ("counter_rotating", "cohesion"):
            if not isinstance(getattr(self, key), bool):
                raise ValueError(f"{key} must be true or false, got {getattr(self, key)!r}")
        if self.precision not in ("f32", "f64"):
            raise ValueError(f"precision must be 'f32' or 'f64', got {self.precision!r}")
        if self.cpu_path not in CPU_PATHS:
            raise ValueError(f"cpu_path must be one of {', '.join(CPU_PATHS)}, got {self.cpu_path!r}")
        if self.pair_list not in PAIR_LISTS:
            raise ValueError(f"pair_list must be one of {', '.join(PAIR_LISTS)}, got {self.pair_list!r}")
        if self.arch not in ("cpu", "gpu"):
            raise ValueError(f"arch must be 'cpu' or 'gpu', got {self.arch!r}")
        if self.gap_um < 1.5 * self.d50_um:
            raise ValueError(f"gap_um must be >= 1.5 x d50_um = {1.5 * self.d50_um:g} µm, got {self.gap_um:g}")
        if self.heap_height_um <= self.gap_um:
            raise ValueError(f"heap_height_um must be > gap_um ({self.gap_um:g} µm), got {self.heap_height_um:g}")
        if self.psd not in ("normal", "lognormal") and not os.path.exists(self.psd):
            raise ValueError(f"psd must be 'normal', 'lognormal' or an existing CSV file, got {self.psd!r}")
        return self

    @property
    def width(self) -> float:
        return (self.width_mm * 1e-3) if self.width_mm is not None else 4.0 * self.d50_um * 1e-6

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["width_mm"] = self.width * 1e3
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "SpreadConfig":
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"unknown config key(s) {unknown}; valid keys: {sorted(names)}")
        return cls(**d).validate()


def table1_materials(cohesion=True, hamaker_scale=1.0, model_kw=None, shear_modulus_scale=1.0):
    """Table 1 powder (PA3200) and steel with their pair parameters; the powder's shear modulus
    times ``shear_modulus_scale`` (stiffness scaling: the Rayleigh time, and so the default dt, grow as
    its -1/2 power).

    Cohesion: Table 1's Hamaker constants (7.21e-20 J powder-powder, 9.72e-20 J powder-wall)
    with Z0 = 0.4 nm give smooth-sphere pull-off forces F0 = A R*/(6 Z0²) of ~1500 particle
    weights at D50 = 50 µm, far stickier than PA12 spreads. The spreading case therefore scales
    the Hamaker force by ``hamaker_scale`` = 0.007 (an asperity-reduction factor, as MFiX-DEM
    offers), which gives a granular Bond number ~10 at 50 µm, in line with the pull-off force
    3/2 π γ R* of a PA12 surface energy γ ~ 0.1 mJ/m² reported for laser-sintering powders;
    the Bond number scales as 1/D², so finer powders are more cohesive, as the paper observes."""
    import taichi_dem as td

    powder = td.Material("PA3200", density=1000.0, shear_modulus=61e6 * shear_modulus_scale, poisson=0.35)
    steel = td.Material("steel", density=7800.0, shear_modulus=80e9, poisson=0.30)
    kw = dict(rolling="constant_torque", vdw_scale=hamaker_scale) | dict(model_kw or {})
    model = td.ContactModel(**kw)
    a_pp, a_pw = (7.21e-20, 9.72e-20) if cohesion else (0.0, 0.0)
    model.set_pair(powder, powder, restitution=0.11, friction=0.48, rolling_friction=0.24, hamaker=a_pp)
    model.set_pair(powder, steel, restitution=0.52, friction=0.51, rolling_friction=0.15, hamaker=a_pw)
    return powder, steel, model


@dataclass
class Layout:
    """Resolved lengths (m) of the scene."""

    R: float
    gap: float
    width: float
    x_c0: float
    x_h0: float
    x_f0: float
    x_f1: float
    x_end: float
    x_hi: float
    z_hi: float
    heap_h: float

    @classmethod
    def of(cls, c: SpreadConfig) -> "Layout":
        R = 0.5 * c.roller_diameter_mm * 1e-3
        gap, H = c.gap_um * 1e-6, c.heap_height_um * 1e-6
        h_ins = H * 0.58 / LOOSE                   # loose insertion height (see build)
        reach = math.sqrt(max(R * R - (R + gap - min(h_ins, R + gap)) ** 2, 0.0))
        x_h0 = 0.3e-3
        x_c0 = x_h0 - reach - 0.05e-3               # parked clear of the heap while it settles
        x_f0 = x_h0 + c.supply_length_mm * 1e-3
        x_f1 = x_f0 + c.length_mm * 1e-3
        x_end = x_f1 + 0.1e-3                         # roller lowest line when the pass stops
        x_hi = x_end + reach + 0.5e-3
        z_hi = max(4.0 * H, H + 1e-3)
        return cls(R, gap, c.width, x_c0, x_h0, x_f0, x_f1, x_end, x_hi, z_hi, H)


def _size_distribution(c: SpreadConfig):
    from ..insertion import SizeDistribution

    d50 = c.d50_um * 1e-6
    if c.psd == "normal":
        return SizeDistribution.normal(d50, c.psd_spread * d50, d_min=d50 * (1 - 2 * c.psd_spread),
                                       d_max=d50 * (1 + 2 * c.psd_spread))  # truncated at ±2σ
    if c.psd == "lognormal":
        return SizeDistribution.lognormal(d50, c.psd_spread)
    return SizeDistribution.from_csv(c.psd)


def build(c: SpreadConfig, failure_dir="."):
    """Create the Simulation with walls and the (unsettled) supply heap. Returns (sim, roller, layout)."""
    import taichi_dem as td
    from ..insertion import random_packing

    lay = Layout.of(c)
    cut = dict(vdw_cutoff=c.vdw_cutoff_um * 1e-6) if c.vdw_cutoff_um is not None else {}
    powder, steel, model = table1_materials(c.cohesion, c.hamaker_scale, model_kw=cut,
                                            shear_modulus_scale=c.shear_modulus_scale or 1.0)
    rng = np.random.default_rng(c.seed)
    psd = _size_distribution(c)
    loose = LOOSE
    h_ins = lay.heap_h * 0.58 / loose
    box_vol = c.supply_length_mm * 1e-3 * lay.width * h_ins
    mean_vol = math.pi / 6.0 * psd.moment(3)
    n = max(10, int(loose * box_vol / mean_vol))
    diam = psd.sample(n, rng)
    pos, rad = random_packing((lay.x_h0, 0.0, 0.0), (lay.x_f0, lay.width, h_ins), 0.5 * diam, rng,
                              periodic=(False, True, False), allow_fewer=True)
    # drop spheres that would start inside, touching or above the parked roller: clearance from
    # the cylinder surface (distance to its axis in x-z minus R) at least 10 % of the radius,
    # and below the axis (a sphere above the roller would land on it)
    axis_z = lay.gap + lay.R
    clear = np.hypot(pos[:, 0] - lay.x_c0, pos[:, 2] - axis_z) - lay.R - rad
    keep = (clear > 0.1 * rad) & ((pos[:, 2] < axis_z) | (np.abs(pos[:, 0] - lay.x_c0) > lay.R + rad))
    pos, rad = pos[keep], rad[keep]
    vel = np.zeros_like(pos)
    vel[:, 2] = -0.3  # thrown down: the loose heap collapses in ~1 ms
    dom = td.Box(lo=(0.0, 0.0, 0.0), hi=(lay.x_hi, lay.width, lay.z_hi), periodic=(False, True, False))
    from ..simulation import Sleep

    sleep = (Sleep(speed=c.sleep_speed_mm_s * 1e-3, steps=c.sleep_steps, wake_distance=c.d50_um * 1e-6)
             if c.sleep_speed_mm_s > 0 else None)
    from ..paths import SERIAL_BELOW_TEAM, team_threads

    team = len(pos) >= SERIAL_BELOW_TEAM and team_threads() >= 2
    cpu_serial = {"auto": None, "serial": True, "team": False if team else None}[c.cpu_path]
    skin = c.skin_fraction * float(rad.max()) if c.skin_fraction is not None else None
    sim = td.Simulation(domain=dom, model=model, gravity=(0.0, 0.0, -9.81), precision=c.precision,
                        failure_dir=failure_dir, sleep=sleep, pair_list=c.pair_list, cpu_serial=cpu_serial,
                        skin=skin)
    sim.add_wall(td.Plane(point=(0, 0, 0), normal=(0, 0, 1), material=steel))
    sim.add_wall(td.Plane(point=(0, 0, 0), normal=(1, 0, 0), material=steel))
    sim.add_wall(td.Plane(point=(lay.x_hi, 0, 0), normal=(-1, 0, 0), material=steel))
    roller = td.Roller(radius=lay.R, gap=lay.gap, start_x=lay.x_c0, translational_velocity=0.0,
                       surface_velocity_ratio=0.0, material=steel, counter_rotating=c.counter_rotating,
                       start_time=0.0)
    sim.add_wall(roller)
    charge = None
    if c.charge_factor > 0:
        from ..insertion import charge_from_generation_factor

        charge = charge_from_generation_factor(rad, factor=c.charge_factor)
    sim.add_particles(position=pos, radius=rad, material=powder, velocity=vel, charge=charge)
    if c.dt_fraction != 0.15:
        sim._dt_user = c.dt_fraction * sim.critical_dt()
    return sim, roller, lay


def supply_key(c: SpreadConfig) -> str:
    keys = ("roller_diameter_mm", "d50_um", "psd", "psd_spread", "gap_um", "supply_length_mm",
            "heap_height_um", "seed", "precision", "dt_fraction", "settle_steps", "length_mm",
            "cohesion", "hamaker_scale", "charge_factor", "pair_list")
    extra = {k: getattr(c, k) for k in ("shear_modulus_scale", "skin_fraction", "vdw_cutoff_um")
             if getattr(c, k) is not None}  # absent when None: the default's key stays
    blob = json.dumps({k: getattr(c, k) for k in keys} | {"width": c.width} | extra, sort_keys=True)
    if c.psd not in ("normal", "lognormal"):
        blob += hashlib.sha256(open(c.psd, "rb").read()).hexdigest()
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def start_pass(sim, roller, c: SpreadConfig, lay: Layout):
    """Set the roller moving from its start position at the current time."""
    roller.translational_velocity = c.vs_mm_s * 1e-3
    roller.surface_velocity_ratio = c.ratio
    # start where the roller's surface just clears the settled heap
    s = sim.state()
    top = s["position"][:, 2] + s["radius"]
    h = np.clip(lay.R + lay.gap - top, 0.0, lay.R)
    x_touch = s["position"][:, 0] - np.sqrt(lay.R**2 - h**2)
    roller.start_x = float(min(x_touch.min(), lay.x_h0)) - 0.02e-3
    roller.start_time = sim.time
    sim.update_wall(roller)


def pass_steps(sim, roller, c: SpreadConfig, lay: Layout) -> int:
    return int(math.ceil((lay.x_end - roller.start_x) / (c.vs_mm_s * 1e-3) / sim.dt))


def measure(sim, lay: Layout) -> dict:
    s = sim.state()
    rho = np.array([m.density for m in sim.model.materials])[s["material"]]
    return measure_bed(s["position"], s["radius"], rho, lay)


def measure_bed(position, radius, density, lay: Layout) -> dict:
    """The formation zone's indices (eq. 15-18, coverage) and the layer's height and own density."""
    from .. import metrics

    region = ((lay.x_f0, 0.0, 0.0), (lay.x_f1, lay.width, lay.gap))
    q = metrics.bed_quality(position, radius, density, region, period_y=lay.width)
    # the layer's own density: eq. 15 up to its mean surface height instead of the gap (the spread
    # layer is thinner than the gap; an experiment's box of many layers measures the bed, not the gap)
    h = max(float(q["mean_height"]), 1e-9)
    dm = metrics.density_map(position, radius, density, ((lay.x_f0, 0.0, 0.0), (lay.x_f1, lay.width, h)),
                             d_min=q["d_min"], d_max=q["d_max"], period_y=lay.width)  # the zone's grid
    return dict(apparent_density_kg_m3=float(q["apparent_density"]),
                density_std_kg_m3=float(q["density_std"]),
                roughness_um=float(q["roughness_ra"]) * 1e6, coverage=float(q["coverage"]),
                layer_height_um=h * 1e6,
                layer_density_kg_m3=float(dm["mass"].sum() / (dm["cell_volume"] * dm["mass"].size)))


def run_spread_case(params: dict, out_dir: str) -> dict:
    """The study layer's simulate function (see :func:`taichi_dem.scenes.spread_run.run_spread_case`)."""
    from .spread_run import run_spread_case as run

    return run(params, out_dir)
