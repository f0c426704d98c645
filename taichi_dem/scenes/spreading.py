"""The roller-spreading scene: its configuration, geometry, powder and supply sizing, and what it measures.

Geometry (x along the pass, y along the roller axis, z up; SI inside, config in the paper's units)::

    x = 0 (back wall) | supply heap [0, x_h1] | lead-in | formation zone [x_f0, x_f1] | tail | overflow
                                                                                   x_end ^  (pass ends)

* The build platform is the plane z = 0 (steel); walls at x = 0 and x = x_hi keep the powder in the box;
  periodic along y with width ``width_mm`` (default: at least 10 D50 and 3 density cells).
* **Layers.** ``layers`` passes, each ``layer_thickness_um`` thick. Pass k (k = 0, 1, ...) runs with the
  roller's lowest line at (k + 1) t above the platform: between passes the platform with everything on it
  goes down by t, which in the platform's frame is the roller rising by t at the same working height. The
  first layer is spread on the bare steel plate, the next ones on the powder below.
* **Supply.** Before each pass a fresh heap is laid on the bed at x in [0, x_h1], sized to what the pass
  lays (:func:`supply_plan`): layer thickness x the whole length the roller lays powder over x width x
  ``LAYER_PACKING`` x ``supply_margin``. The first is inserted at random and thrown down; later ones are
  the first settled heap, shifted along y by a random fraction of the period and lifted onto the bed.
  Each is settled to rest by a kinetic-energy criterion and the roller is placed just clear of it (the
  wedge under a 40 mm roller is long: its front surface is sqrt(2R(h - gap)) ahead of its lowest line at
  height h).
* **The pass** ends when the roller has left the formation zone: its surface is no longer above the zone
  within gap + d_max, i.e. its lowest line is sqrt(d_max (2R - d_max)) past the zone's end (x_end).
  What is then ahead of the roller is the surplus: ``supply_left_fraction`` is its mass over the supply's,
  and it goes to the overflow (it is removed) before the next pass.
* **Measurement** (:func:`measure_bed`): the top layer (z in [(N-1) t, N t]) by the paper's eq. 15-18 on
  the grid S1 = 2.5 d_max, S2 = 0.5 d_min; the built bed's bulk density (mass above the platform in the
  zone over N t x zone area, what the experiment's boxes weigh); the bed below the top layer.

The paper does not state its layer thickness: the default is 200 µm (at least 1.5 times the largest CCD
D50, 110 µm). Settled first supplies are cached (keyed by a hash of what determines them, seed included)
under ``cache_dir``.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
from dataclasses import dataclass

#: solid fraction assumed for the laid layer when sizing the supply (random loose packing of a cohesive powder)
LAYER_PACKING = 0.6
#: solid fraction of a settled heap (used to size its box; the heap is then settled for real)
HEAP_PACKING = 0.5
#: solid fraction of the jittered lattice the heap is laid as before it settles
LATTICE_PACKING = 0.3
#: supply_left_fraction below which a run warns that the layer was starved
STARVED_BELOW = 0.2

# key: (allowed range lo, hi, unit shown to users)
RANGES = {
    "vs_mm_s": (1.0, 1000.0, "mm/s"),
    "ratio": (0.0, 5.0, ""),
    "roller_diameter_mm": (1.0, 100.0, "mm"),
    "d50_um": (10.0, 200.0, "µm"),
    "psd_spread": (0.0, 1.0, "(std/D50 for normal, sigma of ln d for lognormal)"),
    "psd_fine_cut": (0.05, 1.0, "(x D50)"),
    "psd_coarse_cut": (1.0, 5.0, "(x D50)"),
    "layer_thickness_um": (20.0, 2000.0, "µm"),
    "gap_um": (20.0, 2000.0, "µm"),
    "layers": (1, 100, "layers"),
    "length_mm": (0.2, 50.0, "mm"),
    "width_mm": (0.05, 20.0, "mm"),
    "supply_length_mm": (0.2, 100.0, "mm"),
    "supply_margin": (1.0, 10.0, "(x the demand)"),
    "heap_height_um": (20.0, 20000.0, "µm"),
    "dt_fraction": (0.01, 1.0, "of the Rayleigh time"),
    "hamaker_scale": (1e-6, 1.0, ""),
    "sleep_speed_mm_s": (0.0, 100.0, "mm/s"),
    "sleep_steps": (1, 10**7, "steps"),
    "charge_factor": (0.0, 1.0, "(fraction of the air-breakdown charge)"),
    "settle_steps": (0, 10**8, "steps"),
    "settle_energy": (1e-9, 1.0, "(kinetic energy / (supply mass x g x D50))"),
    "frames": (0, 10000, ""),
    "checkpoint_interval": (0, 10**9, "steps"),
    "chaos_shift_nm": (0.0, 1e6, "nm"),
    "shear_modulus_scale": (1e-4, 10.0, "(x Table 1's 61 MPa)"),
    "skin_fraction": (0.01, 2.0, "(x the largest radius)"),
    "vdw_cutoff_um": (0.001, 100.0, "µm"),
}
INT_KEYS = ("layers", "sleep_steps", "settle_steps", "frames", "checkpoint_interval", "seed")

#: = taichi_dem.simulation.PAIR_LISTS (repeated so that configs validate without importing Taichi)
PAIR_LISTS = ("auto", "full", "half", "colored", "slabs")
CPU_PATHS = ("team", "serial", "auto")
PSD_KINDS = ("pa12", "normal", "lognormal")

#: PA12 laser-sintering powder, volume-basis quantiles over D50 (laser diffraction): D10/D50 and D90/D50.
#: The preset is a lognormal in volume fitted to both, rescaled to the config's D50 (see _size_distribution).
PA12_D10_OVER_D50 = 0.70
PA12_D90_OVER_D50 = 1.45

#: sleeping threshold (mm/s): Sleep.free_fall_fraction well below 1 (a particle falling from rest cannot
#: sleep); what it changes is measured by `python -m benchmarks sleep` (benchmarks/RESULTS.md)
SLEEP_SPEED_MM_S = 0.2

#: the default case's time step over the Rayleigh time of the PSD's smallest sphere: the faithful case
#: settles and spreads at it without a failure (0.5 is not stable for the thrown-down first supply);
#: `python -m benchmarks knobs` measured 0.35 against 0.15 at +1.0 % density (95 % interval -1.8..+3.8)
DEFAULT_DT_FRACTION = 0.3
#: powder G x this in the default case (stiffness scaling; `python -m benchmarks knobs` measures its error)
DEFAULT_SHEAR_MODULUS_SCALE = 0.01
#: the default case's cohesion scale (asperity factor on Table 1's Hamaker constants): a granular Bond
#: number of about 10 at 50 µm; `taichi-dem calibrate` fits it against the experiment's bulk density at
#: 100 mm/s, and its result replaces this value
DEFAULT_HAMAKER_SCALE = 0.007


@dataclass(frozen=True)
class SpreadConfig:
    """Every parameter of a spreading case (paper units where the paper uses them). None = derived."""

    vs_mm_s: float = 100.0            # roller translational velocity V_s
    ratio: float = 0.5                # V_r / V_s
    roller_diameter_mm: float = 40.0  # §4: a 40 mm drum (Table 4's "Rg = 20 mm" is its radius)
    d50_um: float = 50.0
    psd: str = "pa12"                 # "pa12" | "normal" | "lognormal" | path to a PSD CSV (volume basis)
    psd_spread: float | None = None   # std/D50 (normal, default 0.1) or sigma of ln d (lognormal, default 0.25)
    psd_fine_cut: float = 0.5         # fine tail cut at this x D50 (the time step goes with the smallest)
    psd_coarse_cut: float = 2.0       # coarse tail cut at this x D50
    layer_thickness_um: float | None = None  # layer thickness t; None = gap_um, else 200 µm
    gap_um: float | None = None       # the older name of layer_thickness_um (the roller gap of layer 1)
    layers: int = 3                   # passes; layer k is spread with the roller (k + 1) t above the platform
    length_mm: float | None = None    # formation (measurement) zone length; None = 8 density cells
    width_mm: float | None = None     # periodic width; None = max(10 D50, 3 density cells)
    supply_length_mm: float | None = None  # heap length; None = sized from the demand (supply_plan)
    supply_margin: float = 2.0        # supply = margin x what the pass lays
    heap_height_um: float | None = None  # settled heap height above the bed; None = 6 x layer thickness
    counter_rotating: bool = True
    cohesion: bool = True             # Table 1 Hamaker constants (eq. 11-12), scaled by hamaker_scale
    hamaker_scale: float = DEFAULT_HAMAKER_SCALE
    charge_factor: float = 0.0        # Table 1 "charge generation factor" (0.03); 0 = no charges
    sleep_speed_mm_s: float = SLEEP_SPEED_MM_S  # slower than this for sleep_steps: sleep; 0 = never
    sleep_steps: int = 2000
    seed: int = 0
    precision: str = "f64"
    arch: str = "cpu"
    pair_list: str = "auto"           # Simulation(pair_list=...)
    cpu_path: str = "team"            # "team" (all Taichi threads, many steps per launch), "serial", "auto"
    dt_fraction: float = DEFAULT_DT_FRACTION  # dt = this x the Rayleigh time of the PSD's smallest particle
    settle_steps: int = 400000        # most steps a heap may take to come to rest
    settle_energy: float = 1e-4       # at rest: kinetic energy below this x (supply mass x g x D50)
    frames: int = 20
    checkpoint_interval: int = 100000
    cache_dir: str = "runs/.supply_cache"
    chaos_shift_nm: float | None = None  # diagnostic: shift the highest particle by this at the first pass start
    shear_modulus_scale: float | None = DEFAULT_SHEAR_MODULUS_SCALE  # powder G x this; None = Table 1's 61 MPa
    skin_fraction: float | None = None  # Verlet skin / largest radius; None = Simulation's default (0.2)
    vdw_cutoff_um: float | None = None  # vdW zero beyond this gap; None = where it is 1 % of the weight

    def validate(self) -> SpreadConfig:
        for key, (lo, hi, unit) in RANGES.items():
            v = getattr(self, key)
            if v is None:
                continue
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v) or not lo <= v <= hi:
                shown = f"{v:g}" if isinstance(v, (int, float)) and not isinstance(v, bool) else repr(v)
                raise ValueError(f"{key} must be in [{lo:g}, {hi:g}] {unit}, got {shown}")
        for key in INT_KEYS:
            if not isinstance(getattr(self, key), int) or isinstance(getattr(self, key), bool):
                raise ValueError(f"{key} must be a whole number, got {getattr(self, key)!r}")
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
        if (self.layer_thickness_um is not None and self.gap_um is not None
                and self.layer_thickness_um != self.gap_um):
            raise ValueError(f"layer_thickness_um ({self.layer_thickness_um:g}) and gap_um ({self.gap_um:g}) "
                             "name the same thing; give one")
        t = self.thickness_um
        if t < 1.5 * self.d50_um:
            raise ValueError(f"layer_thickness_um must be >= 1.5 x d50_um = {1.5 * self.d50_um:g} µm, got {t:g}")
        if self.heap_height_um is not None and self.heap_height_um <= 2.0 * t:
            raise ValueError(f"heap_height_um must be > 2 x layer_thickness_um = {2 * t:g} µm, "
                             f"got {self.heap_height_um:g}")
        if self.psd not in PSD_KINDS and not os.path.exists(self.psd):
            raise ValueError(f"psd must be one of {', '.join(PSD_KINDS)} or an existing CSV file, got {self.psd!r}")
        if self.psd_fine_cut >= self.psd_coarse_cut:
            raise ValueError(f"psd_fine_cut ({self.psd_fine_cut:g}) must be below psd_coarse_cut "
                             f"({self.psd_coarse_cut:g})")
        return self

    @property
    def thickness_um(self) -> float:
        """The layer thickness t in µm (layer_thickness_um, or its older name gap_um, or 200)."""
        for v in (self.layer_thickness_um, self.gap_um):
            if v is not None:
                return float(v)
        return 200.0

    @property
    def width(self) -> float:
        """Periodic width (m)."""
        return Layout.of(self).width

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        lay = Layout.of(self)
        d.update(width_mm=lay.width * 1e3, length_mm=(lay.x_f1 - lay.x_f0) * 1e3,
                 layer_thickness_um=self.thickness_um, gap_um=None)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> SpreadConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"unknown config key(s) {unknown}; valid keys: {sorted(names)}")
        d = dict(d)
        for k in INT_KEYS:  # TOML and JSON give 3.0 for 3 at times
            if isinstance(d.get(k), float) and float(d[k]).is_integer():
                d[k] = int(d[k])
        return cls(**d).validate()


def table1_materials(cohesion=True, hamaker_scale=1.0, model_kw=None, shear_modulus_scale=1.0):
    """Table 1 powder (PA3200) and steel with their pair parameters (:func:`taichi_dem.materials.table1_model`),
    the powder's shear modulus times ``shear_modulus_scale`` (stiffness scaling: the Rayleigh time, and so
    the default dt, grow as its -1/2 power).

    Cohesion: Table 1's Hamaker constants (7.21e-20 J powder-powder, 9.72e-20 J powder-wall) with
    Z0 = 0.4 nm give smooth-sphere pull-off forces F0 = A R*/(6 Z0²) of ~1500 particle weights at
    D50 = 50 µm, far stickier than PA12 spreads. The spreading case therefore scales the Hamaker force by
    ``hamaker_scale`` (an asperity-reduction factor, as MFiX-DEM offers; 0.007 gives a granular Bond number
    ~10 at 50 µm), the one parameter `taichi-dem calibrate` fits. The Bond number scales as 1/D², so finer
    powders are more cohesive, as the paper observes."""
    from ..materials import table1_model

    return table1_model(cohesion=cohesion, hamaker_scale=hamaker_scale, shear_modulus_scale=shear_modulus_scale,
                        **dict(model_kw or {}))


# ------------------------------------------------------------------------------------------ powder
def size_distribution(c: SpreadConfig):
    """The powder's number-basis size distribution, cut at psd_fine_cut and psd_coarse_cut x D50.

    ``"pa12"``: a lognormal *volume* distribution through D10 = 0.70 D50 and D90 = 1.45 D50 (laser
    diffraction, volume basis, as PA12 sintering-powder data sheets give them; an assumed span of 0.75,
    not a cited measurement: README says so, and ``--psd FILE.csv`` takes a measured one),
    turned into the number distribution exactly (Hatch-Choate: the number median is D50 exp(-3 sigma²)).
    D50 is the volume median, as a data sheet's. ``"normal"``/``"lognormal"``: number basis, D50 the number
    median. A CSV: a measured cumulative volume table in µm (rescaled so its volume median is D50)."""
    from ..insertion import SizeDistribution

    d50 = c.d50_um * 1e-6
    lo, hi = c.psd_fine_cut * d50, c.psd_coarse_cut * d50
    if c.psd == "normal":
        s = 0.1 if c.psd_spread is None else c.psd_spread
        lo, hi = max(lo, d50 * (1 - 2 * s)), min(hi, d50 * (1 + 2 * s))  # and at +-2 sigma
        return SizeDistribution.normal(d50, s * d50, d_min=lo, d_max=hi)
    if c.psd == "lognormal":
        s = 0.25 if c.psd_spread is None else c.psd_spread
        return SizeDistribution.lognormal(d50, s, d_min=lo, d_max=hi)
    if c.psd == "pa12":
        z90 = 1.2815515655446004
        sigma = 0.5 * (math.log(PA12_D90_OVER_D50) - math.log(PA12_D10_OVER_D50)) / z90
        if c.psd_spread is not None:
            sigma = c.psd_spread
        median_number = d50 * math.exp(-3.0 * sigma * sigma)
        return SizeDistribution.lognormal(median_number, sigma, d_min=lo, d_max=hi)
    table = SizeDistribution.from_csv(c.psd, basis="volume", diameter_unit="um")
    d_v50 = float(table.volume_quantile(0.5))
    return SizeDistribution.tabulated(table.table_d * d50 / d_v50, table.table_cdf, basis="number")


# ------------------------------------------------------------------------------------------ geometry
@dataclass(frozen=True)
class Layout:
    """Resolved lengths (m) of the scene; ``gap`` is the layer thickness t."""

    R: float
    gap: float
    layers: int
    width: float
    x_h1: float
    x_f0: float
    x_f1: float
    x_end: float
    x_hi: float
    z_hi: float
    heap_h: float
    d_min: float
    d_max: float
    d50: float
    cell: float

    @classmethod
    def of(cls, c: SpreadConfig) -> Layout:
        psd = size_distribution(c)
        R = 0.5 * c.roller_diameter_mm * 1e-3
        t = c.thickness_um * 1e-6
        d_max, d_min, d50 = psd.d_max, psd.d_min, c.d50_um * 1e-6
        s1 = 2.5 * d_max  # the paper's S1 >= 2.5 d_max
        room = 1.0 + 1e-6  # whole cells, safe from round-off
        width = c.width_mm * 1e-3 if c.width_mm is not None else max(10.0 * d50, 3.0 * s1 * room)
        length = c.length_mm * 1e-3 if c.length_mm is not None else 8.0 * s1 * room
        H = c.heap_height_um * 1e-6 if c.heap_height_um is not None else 6.0 * t
        lead = 2.0 * d_max
        tail = math.sqrt(d_max * (2.0 * R - d_max)) + 0.5 * d_max  # roller surface gap + d_max above the zone
        plan = supply_plan(t, H, lead + length + tail, c.supply_margin, c.supply_length_mm)
        x_h1 = plan["supply_length"]
        x_f0 = x_h1 + lead
        x_f1 = x_f0 + length
        x_end = x_f1 + tail
        x_hi = x_end + reach(R, t, H) + x_h1 + 0.5e-3  # room for the surplus pushed ahead of the roller
        z_hi = c.layers * t + 4.0 * H + 1e-3
        return cls(R, t, c.layers, width, x_h1, x_f0, x_f1, x_end, x_hi, z_hi, H, d_min, d_max, d50, s1)

    def roller_height(self, layer: int) -> float:
        """The roller's lowest line above the platform in pass ``layer`` (0-based)."""
        return (layer + 1) * self.gap


def reach(R: float, gap: float, h: float) -> float:
    """How far ahead of its lowest line a roller of radius R, lowest line at ``gap``, meets height h."""
    dz = min(max(h - gap, 0.0), R)
    return math.sqrt(max(2.0 * R * dz - dz * dz, 0.0))


def supply_plan(t: float, heap_h: float, rest_length: float, margin: float, supply_length=None) -> dict:
    """Heap length so that the settled heap holds ``margin`` x what one pass lays.

    The pass lays a layer of thickness t at solid fraction LAYER_PACKING over the heap's own length plus
    ``rest_length`` (lead-in, zone, tail); a heap of height h holds HEAP_PACKING h per unit length. So
    L_s (HEAP_PACKING h) = margin LAYER_PACKING t (L_s + rest), solved for L_s. Returns the lengths (m)
    and the solid volumes per unit width (m²): ``demand`` (what the pass lays) and ``supply``."""
    lay = margin * LAYER_PACKING * t
    if supply_length is None:
        if HEAP_PACKING * heap_h <= 1.05 * lay:
            raise ValueError(f"heap_height_um = {heap_h * 1e6:g} µm cannot hold the supply: it must exceed "
                             f"{1.05 * lay / HEAP_PACKING * 1e6:.0f} µm (margin x {LAYER_PACKING} x layer "
                             f"thickness / {HEAP_PACKING})")
        length = lay * rest_length / (HEAP_PACKING * heap_h - lay)
    else:
        length = float(supply_length) * 1e-3
    return dict(supply_length=length, demand=LAYER_PACKING * t * (length + rest_length),
                supply=HEAP_PACKING * heap_h * length)


def supply_key(c: SpreadConfig) -> str:
    """Hash of everything that determines the first settled supply (seed included)."""
    keys = ("roller_diameter_mm", "d50_um", "psd", "psd_spread", "psd_fine_cut", "psd_coarse_cut", "seed",
            "precision", "dt_fraction", "settle_steps", "settle_energy", "cohesion", "hamaker_scale",
            "charge_factor", "pair_list", "supply_margin", "shear_modulus_scale", "skin_fraction",
            "vdw_cutoff_um", "sleep_speed_mm_s", "sleep_steps")
    lay = Layout.of(c)
    geo = dict(t=lay.gap, width=lay.width, x_h1=lay.x_h1, x_hi=lay.x_hi, z_hi=lay.z_hi, H=lay.heap_h, v=2)
    blob = json.dumps({k: getattr(c, k) for k in keys} | geo, sort_keys=True)
    if c.psd not in PSD_KINDS:
        with open(c.psd, "rb") as f:
            blob += hashlib.sha256(f.read()).hexdigest()
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


# ------------------------------------------------------------------------------------------ measurement
def measure_bed(position, radius, density, lay: Layout, layers: int) -> dict:
    """What the pass leaves in the formation zone after ``layers`` layers (plain numpy).

    * the top layer, z in [(N-1) t, N t]: eq. 15 ``apparent_density_kg_m3``, eq. 16-17 ``density_std_kg_m3``,
      eq. 18 ``roughness_um`` (top surface of the spheres meeting that slab), ``coverage``;
    * ``layer_height_um``: the mean top-surface height above (N-1) t;
    * ``bulk_density_kg_m3``: all the mass above the platform in the zone up to N t over N t x zone area;
    * ``bed_density_kg_m3``: the same between z = t and (N-1) t (N >= 3: away from the steel plate and the
      top layer; what a deep box of many layers weighs), else None."""
    from .. import metrics

    t, n = lay.gap, int(layers)
    grid = dict(d_min=lay.d_min, d_max=lay.d_max, period_y=lay.width)
    top = ((lay.x_f0, 0.0, (n - 1) * t), (lay.x_f1, lay.width, n * t))
    q = metrics.bed_quality(position, radius, density, top, **grid)

    def slab_density(z0, z1):
        m = metrics.density_map(position, radius, density, ((lay.x_f0, 0.0, z0), (lay.x_f1, lay.width, z1)),
                                **grid)
        return float(m["mass"].sum() / (m["cell_volume"] * m["mass"].size))

    return dict(apparent_density_kg_m3=float(q["apparent_density"]), density_std_kg_m3=float(q["density_std"]),
                roughness_um=float(q["roughness_ra"]) * 1e6, coverage=float(q["coverage"]),
                layer_height_um=float(q["mean_height"]) * 1e6,
                bulk_density_kg_m3=slab_density(0.0, n * t),
                bed_density_kg_m3=slab_density(t, (n - 1) * t) if n >= 3 else None,
                density_cells=list(q["cell_shape"][:2]))
