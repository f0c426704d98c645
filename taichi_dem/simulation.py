"""Simulation: the host-side API (add walls and particles, run, read state, checkpoint).

Taichi is initialised by the user (``ti.init(arch=..., default_fp=ti.f64)``); a Simulation
uses whatever arch is active. Device fields are allocated lazily at the first ``run()`` and
re-allocated (state and contact history carried over) when particles beyond the capacity or
new walls are added, so several Simulations can live one after another in one process.

Time step: ``critical_dt()`` is the Rayleigh time of the smallest particle,
π r sqrt(ρ/G) / (0.1631 ν + 0.8766), the usual DEM stability bound. ``dt=None`` uses
``DEFAULT_DT_FRACTION`` (0.15) of it; an explicit dt above it is refused.

Failure: after every step the integrator reports NaN/inf positions and particles leaving a
closed side of the box; a neighbour rebuild reports list overflow. The run then stops with a
:class:`~taichi_dem.errors.SimulationError` that names the step, the particle and what to change,
and the last good state (a copy taken every ``backup_interval`` steps) is written to
``failure_dir`` as an ``.npz`` file.
"""
from __future__ import annotations

import math
import os
import time as _time
import warnings
import weakref
from dataclasses import dataclass

import numpy as np
import taichi as ti

from .contact import ContactModel
from .domain import Box
from .drivers import MAX_FUSED, TeamTimeout
from .engine import Engine
from .errors import SimulationError, plain
from .longrange import far_forces
from .materials import Material, rayleigh_time
from .neighbor import on_cpu
from .runtime import current_program as _program
from .runtime import memoize_source_info
from .state import DeviceState, ListGeometry, Params, Switches
from .status import Status, unpack
from .transfer import numpy_dtype
from .walls import PLANE

memoize_source_info()  # the same compile messages, built once (taichi_dem.runtime)

DEFAULT_DT_FRACTION = 0.15
#: the pair lists (see :mod:`taichi_dem.contact_pass`): "full": gather over a full list (each pair
#: evaluated twice, no atomics, pair forces cancel bit for bit); "half": half list, both particles
#: updated with float atomics (order-dependent sums on a GPU); "slabs": each pair once without
#: atomics, particles in slabs whose contributions to a neighbour slab go to separate partial sums
#: (deterministic on any thread count); "auto" (the default): "slabs" on a CPU (faster than the
#: gather on every benchmark here: benchmarks/RESULTS.md), "full" on a GPU
PAIR_LIST_KINDS = ("auto", "full", "half", "slabs")
#: other names accepted for a pair list: "colored" is the slab list's first name
PAIR_LIST_ALIASES = {"colored": "slabs"}
#: every name Simulation(pair_list=...) takes (taichi_dem.scenes.spreading keeps the same tuple, so
#: that configs validate without importing Taichi)
PAIR_LISTS = ("auto", "full", "half", "colored", "slabs")
DEFAULT_SKIN_FRACTION = 0.2   # skin = 0.2 r_max (0.1 d_max)
COULOMB_CUTOFF_DIAMETERS = 3.0  # default Coulomb cutoff, in largest diameters (centre distance)
PARTICLE_KEYS = ("position", "velocity", "angular_velocity", "force", "torque", "radius",
                 "material", "mass", "charge")


def _as_array(name, value, n, width=None, allow_scalar=False):
    a = np.asarray(value, dtype=float)
    if allow_scalar and a.ndim == 0:
        a = np.full(n, float(a))
    expected = (n,) if width is None else (n, width)
    if width is not None and a.shape == (width,) and n == 1:
        a = a.reshape(1, width)
    if a.shape != expected:
        raise ValueError(f"add_particles: {name} must have shape {expected}, got {a.shape}")
    bad = ~np.isfinite(a)
    if bad.any():
        idx = int(np.argwhere(bad)[0][0])
        raise ValueError(f"add_particles: {name} must be finite (no NaN or inf); particle {idx} has {plain(a[idx])}")
    return a


@dataclass(frozen=True)
class Sleep:
    """Sleeping of particles at rest (``Simulation(sleep=Sleep(...))``; None = never).

    A particle whose speed and surface spin speed |ω| r stay below ``speed`` (m/s) for
    ``steps`` consecutive steps, with no moving wall (a roller, a moving plane) within
    ``wake_distance`` (m) of its surface, sleeps: it is not integrated and does not gather
    forces (it keeps its last force). It wakes when a moving wall comes within
    ``wake_distance`` or an awake partner touches it with a relative contact speed above
    2 × ``speed``. Contact springs (tangential, rolling) are kept: a pair's spring advances
    while either particle is awake and freezes while both sleep, wall springs are kept with
    the sleeper, so a woken particle carries the static friction it slept with (every pair
    list: the full list's woken row takes its partner's newer copy,
    :meth:`~taichi_dem.integrate.Integrator.handoff_springs`).
    Keep ``speed`` below |g| × ``steps`` × dt (:meth:`free_fall_fraction` < 1): a particle that
    starts from rest then passes ``speed`` before it has been calm for ``steps`` steps, so only one
    held up by its contacts (net acceleration under that fraction of g) can fall asleep, never one
    in free fall; above it, a particle let go in mid-air can sleep there (``Simulation.run`` warns).
    The spreading case's values and their effect on the indices are in benchmarks/RESULTS.md."""

    speed: float = 2e-4
    steps: int = 2000
    wake_distance: float = 50e-6

    def free_fall_fraction(self, dt: float, gravity: float = 9.81) -> float:
        """speed / (|g| steps dt): the net acceleration, in units of |g|, below which a particle
        starting from rest stays slower than ``speed`` for ``steps`` steps and falls asleep (0
        without gravity: nothing falls)."""
        return self.speed / (abs(gravity) * self.steps * dt) if gravity else 0.0


class _EnginePool:
    """Compiled engines of Simulations that ended, by compile-time signature: a Simulation with the
    same switches, list geometry and constants takes one (capacity at least its own, at most twice)
    instead of compiling its kernels again. An engine of an earlier Taichi program (before the last
    ``ti.init``) is never handed out."""

    def __init__(self):
        self.free: dict = {}

    def give(self, key, engine, program):
        if program is _program():
            self.free.setdefault(key, []).append((engine, program))

    def take(self, key, capacity: int):
        now = _program()
        fits = [(e, p) for e, p in self.free.get(key, ()) if p is now and capacity <= e.st.capacity <= 2 * capacity]
        self.free[key] = [(e, p) for e, p in self.free.get(key, ()) if p is now]
        if not fits:
            return None
        pick = min(fits, key=lambda ep: ep[0].st.capacity)
        self.free[key].remove(pick)
        return pick[0]


_ENGINES = _EnginePool()


class Simulation:
    """A DEM simulation of spheres in a :class:`Box` with analytic walls.

    Parameters: ``domain`` (Box), ``model`` (ContactModel), ``gravity`` (m/s²), ``dt`` (s or
    None), ``precision`` ("f32" or "f64": velocities, forces and history; positions are always
    f64), ``capacity`` (particles to preallocate; grown on demand), ``skin`` (Verlet skin, m;
    None = 0.2 r_max), ``max_neighbors`` (list slots per particle; None = from the size
    ratio), ``backup_interval`` (steps between last-good-state copies), ``failure_dir``,
    ``pair_list`` (see :mod:`taichi_dem.contact_pass`: "full" gather, "half" with atomics,
    "slabs" each pair once without atomics, also accepted as "colored", its first name; "auto" =
    slabs on a CPU and full on a GPU), ``cpu_serial``
    (None: time the one-thread and the parallel path and keep the faster,
    :class:`~taichi_dem.paths.PathChooser`; True/False: fix it; both give the same bits;
    ignored on a GPU), ``cpu_team`` (True: the parallel CPU path keeps all Taichi threads in one
    launch for many steps, :class:`~taichi_dem.drivers.Team`; False: one launch per
    parallel loop; the same bits either way), ``reorder`` (True: renumber the particles on the
    device in cell order at every list build, for memory locality; the user's order is kept
    for everything this class returns and takes; not with charges), ``radius_range`` ((r_min,
    r_max) in m: size the lists, skin and van der Waals cutoff for these radii instead of the
    particles', for a scene that draws its spheres from a known distribution; every
    Simulation of it then runs the same compiled engine, see :meth:`close`).

    Compiled engines are shared: a Simulation whose switches, list geometry and constants equal
    those of one that has ended (:meth:`close`, or garbage collected) runs on its engine instead
    of compiling again; so does one that only gains particles within its capacity.
    """

    def __init__(self, domain: Box, model: ContactModel, gravity=(0.0, 0.0, -9.81), dt=None,
                 precision: str = "f64", capacity: int | None = None, skin: float | None = None,
                 max_neighbors: int | None = None, backup_interval: int = 2000,
                 failure_dir: str = ".", max_far_neighbors: int | None = None, sleep: Sleep | None = None,
                 pair_list: str = "auto", cpu_serial: bool | None = None, cpu_team: bool = True,
                 reorder: bool = True, radius_range: tuple | None = None):
        if not isinstance(domain, Box):
            raise ValueError("Simulation: domain must be a taichi_dem.Box")
        if not isinstance(model, ContactModel):
            raise ValueError("Simulation: model must be a taichi_dem.ContactModel")
        if precision not in ("f32", "f64"):
            raise ValueError(f"Simulation: precision must be 'f32' or 'f64', got {plain(precision)!r}")
        g = np.asarray(gravity, float)
        if g.shape != (3,) or not np.all(np.isfinite(g)):
            raise ValueError(f"Simulation: gravity must be 3 finite numbers (m/s²), got {plain(gravity)!r}")
        if dt is not None and not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise ValueError(f"Simulation: dt must be None or a finite number > 0 (s), got {plain(dt)!r}")
        if skin is not None and not (math.isfinite(skin) and skin > 0):
            raise ValueError(f"Simulation: skin must be None or > 0 (m), got {plain(skin)!r}")
        if max_neighbors is not None and not (int(max_neighbors) >= 1):
            raise ValueError(f"Simulation: max_neighbors must be >= 1, got {plain(max_neighbors)!r}")
        self.domain = domain
        self.model = model
        self.gravity = tuple(g)
        self.precision = precision
        self.real = ti.f32 if precision == "f32" else ti.f64
        self._np_real = np.float32 if precision == "f32" else np.float64
        self._dt_user = dt
        self._skin_user = skin
        self._max_neighbors_user = max_neighbors
        self._max_far_user = max_far_neighbors
        if radius_range is not None:
            lo_r, hi_r = (float(v) for v in radius_range)
            if not (math.isfinite(lo_r) and math.isfinite(hi_r) and 0.0 < lo_r <= hi_r):
                raise ValueError(f"Simulation: radius_range must be (r_min, r_max) with 0 < r_min <= r_max (m), "
                                 f"got {plain(radius_range)!r}")
            radius_range = (lo_r, hi_r)
        self.radius_range = radius_range
        if sleep is not None and not isinstance(sleep, Sleep):
            raise ValueError("Simulation: sleep must be None or a taichi_dem.simulation.Sleep")
        self.sleep = sleep
        self._sleep_checked = False  # Sleep.free_fall_fraction checked at the first run
        if pair_list not in PAIR_LISTS:
            raise ValueError(f"Simulation: pair_list must be one of {', '.join(map(repr, PAIR_LIST_KINDS))} "
                             f"(or {', '.join(map(repr, PAIR_LIST_ALIASES))}), got {plain(pair_list)!r}")
        self.pair_list = pair_list
        if cpu_serial not in (None, True, False):
            raise ValueError(f"Simulation: cpu_serial must be None, True or False, got {plain(cpu_serial)!r}")
        self.cpu_serial = cpu_serial
        if cpu_team not in (True, False):
            raise ValueError(f"Simulation: cpu_team must be True or False, got {plain(cpu_team)!r}")
        self.cpu_team = cpu_team
        if reorder not in (True, False):
            raise ValueError(f"Simulation: reorder must be True or False, got {plain(reorder)!r}")
        self.reorder = reorder
        self._capacity_user = capacity
        self.backup_interval = int(backup_interval)
        self.failure_dir = failure_dir
        self.walls: list = []
        self._wall_t0: list[float] = []
        self._host = {k: np.zeros((0, 3)) for k in ("position", "velocity", "angular_velocity")}
        self._host.update(radius=np.zeros(0), material=np.zeros(0, np.int32), charge=np.zeros(0))
        self._engine: Engine | None = None
        self._engine_key = None  # what the engine was compiled for (see _build_engine)
        self._engine_program = None  # the Taichi program it lives in
        self._engine_done = None  # hands the engine on (weakref.finalize)
        self._closed = False
        self._engine_stale = True
        self.n_particles = 0
        self.time = 0.0
        self.step = 0
        self._kicked = False  # device velocities are half-step values once the first half kick ran
        self._forces_valid = False
        self._backup = None
        self._far_force = None  # the last long-range Coulomb forces handed to the device (N, 3)
        self.n_rebuilds = 0
        self.wall_time = 0.0

    # ------------------------------------------------------------------ set-up
    def add_wall(self, wall):
        """Add a Plane or Roller; a Roller with ``start_time=None`` starts at the current time."""
        if not hasattr(wall, "kind") or not hasattr(wall, "packed"):
            raise ValueError("add_wall: expected a taichi_dem.Plane or taichi_dem.Roller")
        self.model.material_id(wall.material)  # unknown material -> ValueError
        for mid in np.unique(self._host["material"]) if self.n_particles else []:
            self.model.pair(self.model.materials[mid], wall.material)
        if getattr(wall, "start_time", 0.0) is None:
            wall.start_time = self.time
        self.walls.append(wall)
        self._wall_t0.append(self.time)
        self._engine_stale = True
        return wall

    def update_wall(self, wall):
        """Push changed motion parameters of an added wall to the device (no recompilation)."""
        k = next(k for k, w in enumerate(self.walls) if w is wall)
        if self._engine is not None and not self._engine_stale:
            self._engine.set_wall(k, wall.packed(self._wall_t0[k]), self.model.material_id(wall.material))

    def add_particles(self, position, radius, material: Material, velocity=None,
                      angular_velocity=None, charge=None):
        """Add spheres (SI units: m, m/s, rad/s; ``charge`` in coulombs, scalar or per particle).
        Returns the indices of the new particles."""
        pos = np.asarray(position, dtype=float)
        if pos.ndim == 1 and pos.shape == (3,):
            pos = pos.reshape(1, 3)
        if pos.ndim != 2 or pos.shape[1] != 3:
            raise ValueError(f"add_particles: position must have shape (N, 3), got {pos.shape}")
        n = pos.shape[0]
        pos = _as_array("position", pos, n, 3)
        rad = _as_array("radius", radius, n, allow_scalar=True)
        if (rad <= 0).any():
            i = int(np.argmax(rad <= 0))
            raise ValueError(f"add_particles: radius must be > 0 (m); particle {i} has {float(rad[i])}")
        if self.radius_range is not None:
            lo_r, hi_r = self.radius_range
            bad = (rad < lo_r * (1 - 1e-12)) | (rad > hi_r * (1 + 1e-12))
            if bad.any():
                i = int(np.argmax(bad))
                raise ValueError(f"add_particles: radius must be in radius_range [{lo_r:.6g}, {hi_r:.6g}] m; "
                                 f"particle {i} has {float(rad[i]):.6g}")
        vel = _as_array("velocity", np.zeros((n, 3)) if velocity is None else velocity, n, 3)
        omg = _as_array("angular_velocity", np.zeros((n, 3)) if angular_velocity is None
                        else angular_velocity, n, 3)
        q = _as_array("charge", 0.0 if charge is None else charge, n, allow_scalar=True)
        mid = self.model.material_id(material)
        known = set(int(m) for m in np.unique(self._host["material"])) | {mid}
        for other in known:
            self.model.pair(material, self.model.materials[other])
        for wall in self.walls:
            self.model.pair(material, wall.material)
        lo, hi = np.array(self.domain.lo), np.array(self.domain.hi)
        outside = np.any((pos < lo) | (pos > hi), axis=1)
        if outside.any():
            i = int(np.argmax(outside))
            raise ValueError(f"add_particles: position of particle {i} {pos[i].tolist()} is outside "
                             f"the domain lo={lo.tolist()}, hi={hi.tolist()}")
        if self._dt_user is not None:
            limit = min(self._critical_dt_of(rad, material), self.critical_dt() if self.n_particles else math.inf)
            if self._dt_user > limit:
                raise ValueError(f"Simulation: dt = {self._dt_user:.4g} s exceeds the stability limit "
                                 f"{limit:.4g} s (Rayleigh time of the smallest particle); use dt <= {limit:.4g}")
        if self._engine is not None:
            self._pull_state()
        h = self._host
        h["position"] = np.vstack([h["position"], pos])
        h["velocity"] = np.vstack([h["velocity"], vel])
        h["angular_velocity"] = np.vstack([h["angular_velocity"], omg])
        h["radius"] = np.concatenate([h["radius"], rad])
        h["material"] = np.concatenate([h["material"], np.full(n, mid, np.int32)])
        h["charge"] = np.concatenate([h["charge"], q])
        first = self.n_particles
        self.n_particles += n
        self._engine_stale = True
        self._forces_valid = False
        return np.arange(first, first + n)

    # ------------------------------------------------------------------ time step
    def _critical_dt_of(self, radius, material):
        return rayleigh_time(material, float(np.min(radius)))

    def critical_dt(self) -> float:
        """Rayleigh time (s) of the smallest particle of each material, the minimum over materials."""
        if self.n_particles == 0:
            raise ValueError("critical_dt: no particles yet")
        h = self._host
        return min(self._critical_dt_of(h["radius"][h["material"] == m], self.model.materials[m])
                   for m in np.unique(h["material"]))

    @property
    def dt(self) -> float | None:
        if self._dt_user is not None:
            return float(self._dt_user)
        return DEFAULT_DT_FRACTION * self.critical_dt() if self.n_particles else None

    # ------------------------------------------------------------------ device state
    def vdw_cutoff(self) -> float:
        """Gap (m) beyond which van der Waals is zero; 0 when no pair has a Hamaker constant.

        Default (``ContactModel(vdw_cutoff=None)``): the gap at which the largest Hamaker force on
        the smallest particle, A·scale·R/(6 Z²) with R = r_min, falls to 1 % of its weight
        (|g|, at least 9.81 m/s²), kept within [2 Z0, 0.25 r_min]."""
        m = self.model
        if not m.cohesive:
            return 0.0
        if m.vdw_cutoff is not None:
            return float(m.vdw_cutoff)
        h = self._host
        a_max = max(p["hamaker"] for p in m._pairs.values())
        i = int(np.argmin(h["radius"]))
        r = self._radii()[0]
        weight = m.materials[h["material"][i]].density * 4 / 3 * math.pi * r**3 * max(
            float(np.linalg.norm(self.gravity)), 9.81)
        zc = math.sqrt(a_max * m.vdw_scale * r / (6.0 * 0.01 * weight))
        return min(max(zc, 2.0 * m.vdw_min_separation), 0.25 * r)

    def coulomb_cutoff(self) -> float:
        """Centre distance (m) beyond which charges do not interact; 0 when no particle is charged.
        Default (``ContactModel(coulomb_cutoff=None)``): ``COULOMB_CUTOFF_DIAMETERS`` × d_max. With
        ``ContactModel(long_range=...)`` every pair interacts; this is then the reach of eq. 14 on the
        conducting walls other than the platform (the long-range sum's near cutoff)."""
        if self.n_particles == 0 or not np.any(self._host["charge"] != 0):
            return 0.0
        if self._long_range() is not None:
            return self._far_parameters()["cutoff"]
        if self.model.coulomb_cutoff is not None:
            return float(self.model.coulomb_cutoff)
        return COULOMB_CUTOFF_DIAMETERS * 2.0 * float(self._host["radius"].max())

    def _long_range(self):
        """The model's :class:`~taichi_dem.longrange.SlabEwald` if some particle is charged, else None."""
        if self.model.long_range is None or self.n_particles == 0 or not np.any(self._host["charge"] != 0):
            return None
        return self.model.long_range

    def _far_parameters(self) -> dict:
        return self.model.long_range.parameters(2.0 * float(self._host["radius"].max()))

    def platform(self) -> int | None:
        """Index (in add order) of the grounded platform of the long-range charges: the lowest
        conducting plane whose normal is +z; None if there is none."""
        best = None
        for k, w in enumerate(self.walls):
            if (getattr(w, "kind", None) == PLANE and w.conducting and np.allclose(w.normal, (0.0, 0.0, 1.0))
                    and not np.any(w.velocity != 0.0)):
                if best is None or w.point[2] < self.walls[best].point[2]:
                    best = k
        return best

    def _check_long_range(self):
        per = self.domain.periodic
        if not (per[0] and per[1]) or per[2]:
            raise ValueError("ContactModel(long_range=SlabEwald(...)): the box must be periodic in x and y and "
                             f"closed in z (a layer over a platform), got periodic={per}")
        half = 0.5 * min(self.domain.size[0], self.domain.size[1])
        cut = self._far_parameters()["cutoff"]
        if cut >= half:
            raise ValueError(f"SlabEwald.cutoff_diameters: the near cutoff {cut:.4g} m must be < half the smaller "
                             f"lateral box length, {half:.4g} m (a wider box or fewer diameters)")

    def _refresh_far(self):
        """Evaluate the long-range Coulomb forces at the device's positions: the far part on the host
        (:func:`~taichi_dem.longrange.far_forces`), the near part on the device
        (:class:`~taichi_dem.coulomb_near.NearCoulomb`), their sum held in ``f_q`` (slots are the
        particles' indices: no renumbering with charges)."""
        e, n = self._engine, self.n_particles
        k = self.platform()
        floor = None if k is None else float(self.walls[k].point[2])
        par = self._far_parameters()
        x = e.st.copies.pull((e.st.x,), n)[0]
        f = far_forces(x, self._host["charge"], self.domain.lo, self.domain.hi, floor=floor,
                       alpha=par["alpha"], spacing=par["spacing"], gap=par["gap"])
        e.st.copies.push((e.st.f_far,), (self._padded(f),))
        e.near.evaluate(n, par["alpha"], par["cutoff"], 0.0 if floor is None else floor, int(floor is not None))
        self._far_force = e.st.copies.pull((e.st.f_q,), n)[0].astype(float)

    def _put_far(self, f):
        self._engine.st.copies.push((self._engine.st.f_q,), (self._padded(f),))
        self._far_force = np.asarray(f, dtype=float)

    def _padded(self, a):
        out = np.zeros((self._engine.st.capacity,) + a.shape[1:], dtype=self._np_real)
        out[:len(a)] = a
        return out

    def _radii(self):
        """(r_min, r_max) the lists are sized for: ``radius_range`` if given, else the particles'."""
        if self.radius_range is not None:
            return self.radius_range
        return float(self._host["radius"].min()), float(self._host["radius"].max())

    def _sizes(self):
        r_min, r_max = self._radii()
        skin = self._skin_user if self._skin_user is not None else DEFAULT_SKIN_FRACTION * r_max
        cell = max(2.0 * r_max + skin + self.vdw_cutoff(), self.coulomb_cutoff() + skin)
        if self._max_neighbors_user is not None:
            k = int(self._max_neighbors_user)
        else:  # partner centres within r_i + r_j + skin (+ vdW cutoff), at close packing: the
            # worse of a small sphere among large ones and a large sphere among small ones
            extra = skin + self.vdw_cutoff()
            small = 0.74 * ((r_min + 2.0 * r_max + extra) ** 3 - r_min**3) / r_max**3
            large = 0.74 * ((r_max + 2.0 * r_min + extra) ** 3 - r_max**3) / r_min**3
            k = min(max(int(math.ceil(max(small, large))) + 8, 16), 1024)
        return skin, cell, k

    def _build_engine(self):
        skin, cell, k = self._sizes()
        for a in range(3):
            if self.domain.periodic[a] and self.domain.size[a] < 2.0 * cell:
                raise ValueError(f"Box: periodic length along axis {a} ({self.domain.size[a]:.4g} m) must be "
                                 f">= 2 x the search range {cell:.4g} m (2 r_max + skin)")
        old = None
        if self._engine is not None and self._forces_valid:
            old = self.checkpoint()
        cap = max(self.n_particles, self._capacity_user or 0)
        packed = [w.packed(t0) for w, t0 in zip(self.walls, self._wall_t0)]
        qc = self.coulomb_cutoff()
        far = self._long_range() is not None
        platform = self.platform() if far else None
        if far:
            self._check_long_range()
        k_far = 0
        if qc > 0:
            r_min = self._radii()[0]
            k_far = self._max_far_user or min(2048, int(0.74 * ((qc + skin) / r_min) ** 3) + 16)
        vdw = self.vdw_cutoff()
        sw = Switches.of(self.model, self.domain, self.walls, self.real, self.pair_list_used(),
                         sleep=self.sleep is not None, vdw=vdw > 0.0, coulomb=qc > 0.0 and not far,
                         reorder=self.reorder, one_material=_only(self._host["material"][:self.n_particles]),
                         far_field=far, platform=-1 if platform is None else platform)
        geom = ListGeometry(cell_size=cell, max_neighbors=k, contact_extra=vdw,
                            far_range=qc + skin if qc > 0.0 else 0.0, max_far=k_far)
        consts = Params.constants(self.domain, self.gravity, skin, vdw, qc, self.model, self.sleep)
        key = (sw, geom, len(self.model.materials), tuple(sorted(consts.items())))  # any CPU driver (Engine.drive)
        e = self._engine
        fresh = False
        if (e is None or self._engine_key != key or cap > e.st.capacity
                or self._engine_program is not _program()):
            if e is not None and cap > e.st.capacity:
                cap = max(cap, int(1.5 * e.st.capacity))
            self._release_engine()
            e = _ENGINES.take(key, cap)
            if e is None:
                fresh = True
                st = DeviceState(cap, sw, self.domain, geom)
                pr = Params(sw, self.domain, self.model.pair_table(), len(self.model.materials), self.gravity,
                            skin, vdw, qc, self.model, self.sleep)
                e = Engine(st, pr, sw, cpu_serial=self.cpu_serial, cpu_team=self.cpu_team)
            self._engine, self._engine_key, self._engine_program = e, key, _program()
            self._engine_done = weakref.finalize(self, _ENGINES.give, key, e, self._engine_program)
        e.drive(self.cpu_serial, self.cpu_team)
        if not fresh:  # nothing of the last run may leak into this one (a new engine's fields are zero)
            e.st.reset()
            e.pr.set_pairs(self.model.pair_table())
        for kw, (wall, pk) in enumerate(zip(self.walls, packed)):
            e.pr.set_wall(kw, pk, self.model.material_id(wall.material))
        self._engine_stale = False
        self._push_state()
        if old is not None:
            self._restore_history(old)
        self._forces_valid = False

    def _release_engine(self):
        """Hand the engine to the next Simulation with the same compile-time signature."""
        if self._engine is not None:
            self._engine_done()
            self._engine = None

    def close(self):
        """End this Simulation: positions and velocities stay readable (:meth:`state`), and its
        compiled engine goes to the next Simulation built with the same switches, list geometry and
        constants, which then does not compile again (a Simulation that is garbage collected does
        the same). A closed Simulation does not run again."""
        self._pull_state()
        self._release_engine()
        self._engine_stale = True
        self._forces_valid = False
        self._closed = True

    def _push_state(self):
        e, h, n = self._engine, self._host, self.n_particles
        cap = e.st.capacity
        rdt = self._np_real

        def pad(a, width=None):
            out = np.zeros((cap,) if width is None else (cap, width), dtype=a.dtype)
            out[:n] = a
            return out

        rho = np.array([m.density for m in self.model.materials])[h["material"]]
        r = h["radius"]
        mass = rho * 4.0 / 3.0 * np.pi * r**3
        inv_inertia = 1.0 / (0.4 * mass * r**2)
        st = e.st
        put = [(st.x, pad(h["position"], 3)), (st.x_ref, pad(h["position"], 3)),
               (st.v, pad(h["velocity"], 3).astype(rdt)), (st.vp, pad(h["velocity"], 3).astype(rdt)),
               (st.w, pad(h["angular_velocity"], 3).astype(rdt)), (st.radius, pad(r).astype(rdt)),
               (st.mass, pad(mass).astype(rdt) + (np.arange(cap) >= n)),  # padding: mass 1
               (st.inv_inertia, pad(inv_inertia).astype(rdt)), (st.mat, pad(h["material"])),
               (st.order, np.arange(cap, dtype=np.int32))]  # slot = index until a list build reorders
        if e.sw.coulomb or e.sw.far_field:
            put.append((st.charge, pad(h["charge"]).astype(rdt)))
        st.copies.push(*zip(*put))
        self._host_forces = None

    def _pull_state(self):
        n = self.n_particles
        if n == 0 or self._engine_stale:
            return
        d = self._device(*self._STATE_FIELDS, optional=("asleep",))  # state()'s copy: one compile for both
        self._host["position"] = d["x"]
        self._host["velocity"] = d["v"].astype(float)
        self._host["angular_velocity"] = d["w"].astype(float)

    def _order(self) -> np.ndarray:
        """order[p] = the index (as added) of the particle in device slot p."""
        st = self._engine.st
        return st.copies.pull((st.order,), self.n_particles)[0]

    #: the device fields state() reads (and the sleeping flags where they exist)
    _STATE_FIELDS = ("f", "t", "mass", "v", "w", "inv_inertia", "x", "radius", "mat")

    def _device(self, *names, optional=()) -> dict:
        """The named device fields (and those of ``optional`` the engine has), first n rows, in the order the
        particles were added: one copy kernel per set of names (taichi_dem.transfer)."""
        st, n = self._engine.st, self.n_particles
        names = names + tuple(k for k in optional if hasattr(st, k) or hasattr(st.nl, k))
        fields = [st.order] + [getattr(st, k) if hasattr(st, k) else getattr(st.nl, k) for k in names]
        got = st.copies.pull(fields, n)
        order = got[0]
        return {k: self._to_user(a, order) for k, a in zip(names, got[1:])}

    def _to_user(self, a, order=None):
        """Rows of a device array (slot order) put in the order the particles were added."""
        order = self._order() if order is None else order
        out = np.empty_like(a)
        out[order] = a
        return out

    def pair_list_used(self) -> str:
        """The pair list the engine runs: ``pair_list`` with "auto" resolved for the active arch
        and an alias by its name ("colored" -> "slabs"): "full", "half" or "slabs"."""
        if self.pair_list != "auto":
            return PAIR_LIST_ALIASES.get(self.pair_list, self.pair_list)
        return "slabs" if on_cpu() else "full"

    # ------------------------------------------------------------------ run
    def _ensure_ready(self):
        if self._closed:
            raise ValueError("run: this Simulation was closed (Simulation.close); build a new one")
        if self.n_particles == 0:
            raise ValueError("run: no particles; call add_particles first")
        if self._engine is None or self._engine_stale:
            self._build_engine()
        if not self._forces_valid:
            self._rebuild(self.step)
            if self._engine.sw.far_field:
                self._refresh_far()
            self._engine.zero_forces(self.n_particles)
            if self._backup is None:  # something to fall back on if even the first forces fail
                self._take_backup()
            self._engine.forces(self.n_particles, self.time, self.dt, 0.0)
            self._forces_valid = True
            self._take_backup()

    def _rebuild(self, step):
        code = Status(self._engine.rebuild(self.n_particles))
        self.n_rebuilds += 1
        if code & Status.OVERFLOW:
            self._fail(step, code)

    def run(self, steps: int | None = None, time: float | None = None, callback=None,
            callback_interval: int = 0):
        """Advance ``steps`` steps, or until ``time`` more seconds have been simulated.

        ``callback(sim)`` is called every ``callback_interval`` steps (with synchronised
        velocities) and may return True to stop early."""
        if (steps is None) == (time is None):
            raise ValueError("run: give exactly one of steps= or time=")
        dt = self.dt
        if time is not None:
            if not (math.isfinite(time) and time >= 0):
                raise ValueError(f"run: time must be a finite number >= 0 (s), got {plain(time)!r}")
            steps = int(round(time / dt))
        steps = int(steps)
        if steps < 0:
            raise ValueError(f"run: steps must be >= 0, got {steps}")
        if self.sleep is not None and not self._sleep_checked and steps > 0:
            self._sleep_checked = True
            ff = self.sleep.free_fall_fraction(dt, float(np.linalg.norm(self.gravity)))
            if ff >= 1.0:
                warnings.warn(f"Sleep(speed={self.sleep.speed:.3g} m/s, steps={self.sleep.steps}): a particle in "
                              f"free fall stays under that speed for {self.sleep.steps} steps of {dt:.3g} s and can "
                              f"fall asleep in mid-air (speed / (|g| steps dt) = {ff:.3g}, keep it < 1: lower speed "
                              f"or raise steps)", RuntimeWarning, stacklevel=2)
        t_wall = _time.perf_counter()
        try:
            self._ensure_ready()
            e, n = self._engine, self.n_particles
            every = self.model.long_range.refresh_steps if e.sw.far_field else 0
            s = 0
            while s < steps:
                t0 = _time.perf_counter()
                if self._kicked and e.fused():  # many steps per launch: one thread, or a CPU team
                    chunk = min(steps - s, MAX_FUSED, e.path.budget())
                    if self.backup_interval:
                        chunk = min(chunk, self.backup_interval - self.step % self.backup_interval)
                    if callback is not None and callback_interval:
                        chunk = min(chunk, callback_interval - s % callback_interval)
                    if every:
                        chunk = min(chunk, every - self.step % every)
                    done, code = unpack(e.run_fused(n, chunk, dt, self.time, 0.0, 0))
                    for _ in range(done):
                        self.time += dt  # the same additions the kernel made
                    self.step += done
                    s += done
                    fused = True
                else:
                    kick = dt if self._kicked else 0.5 * dt
                    timed = self._kicked
                    self._kicked = True
                    code = Status(e.integrate(n, kick, dt, self.time))
                    self.step += 1
                    self.time += dt
                    s += 1
                    done, fused = int(timed), False
                if code:
                    if code & (Status.NAN | Status.LEFT_DOMAIN):
                        self._fail(self.step, code)
                    if code & Status.REBUILD:
                        self._rebuild(self.step)
                        if every:  # the particles moved up to half the skin: fresh long-range forces
                            self._refresh_far()
                if code or not fused:  # the forces of the last drifted step
                    e.forces(n, self.time, dt, dt)
                e.path.record(done, _time.perf_counter() - t0)
                if every and self.step % every == 0 and not code & Status.REBUILD:  # (fresh at a rebuild)
                    self._refresh_far()
                if self.backup_interval and self.step % self.backup_interval == 0:
                    self._take_backup()
                if callback is not None and callback_interval and s % callback_interval == 0:
                    if callback(self):
                        break
        except TeamTimeout as exc:
            self._fail(self.step, Status.TEAM_TIMEOUT, str(exc))
        finally:
            self.wall_time += _time.perf_counter() - t_wall
        return self

    # ------------------------------------------------------------------ failure
    def _take_backup(self):
        s = self.state()
        self._backup = dict(step=self.step, time=self.time, **{k: s[k] for k in (
            "position", "velocity", "angular_velocity", "radius", "material", "charge")})

    def _fail(self, step, code: Status, detail=""):
        """Stop the run for the failure bits ``code`` (:class:`~taichi_dem.status.Status`)."""
        e = self._engine
        if code & Status.TEAM_TIMEOUT:
            i = -1
            what = (f"{detail}; the particles of this chunk of steps are in an unknown state. Give "
                    "Taichi one thread per worker (ti.init(cpu_max_num_threads=...)) or use cpu_team=False")
        elif code & Status.OVERFLOW:
            slot = int(e.st.nl.overflow_particle[None])
            i = int(self._order()[slot]) if 0 <= slot < self.n_particles else slot
            count = int(e.st.nl.overflow_count[None])
            what = (f"neighbour-list overflow: particle {i} (and {count - 1} others) has more than "
                    f"{e.st.K} neighbours within r_i + r_j + skin"
                    + (f" or more than {e.st.nl.K_far} within the Coulomb cutoff {e.pr.coulomb_cutoff:.3g} m"
                       " (raise max_far_neighbors=...)" if e.sw.coulomb or e.sw.far_field else "")
                    + f"; raise Simulation(max_neighbors=...) above {e.st.K} or reduce the skin "
                    f"(now {e.pr.skin:.3g} m)")
        else:
            slot = int(e.st.bad_particle[None])
            x = e.st.x[slot].to_numpy().tolist() if 0 <= slot < self.n_particles else None
            i = int(self._order()[slot]) if 0 <= slot < self.n_particles else slot
            if code & Status.NAN:
                what = (f"particle {i} has a non-finite position {x}; the time step "
                        f"({self.dt:.3g} s) is likely too large for the contact stiffness, or "
                        "particles were inserted with large overlaps: reduce dt")
            else:
                what = (f"particle {i} left the domain through a closed side at {x} "
                        f"(box lo={list(self.domain.lo)}, hi={list(self.domain.hi)}); enlarge the box, "
                        "add a wall, or reduce dt if it was ejected by an overlap")
        dump = None
        if self._backup is not None:
            os.makedirs(self.failure_dir, exist_ok=True)
            dump = os.path.join(self.failure_dir, f"last_good_step{self._backup['step']}.npz")
            np.savez(dump, **{k: np.asarray(v) for k, v in self._backup.items()})
        where = f" Last good state (step {self._backup['step']}) written to {dump}." if dump else ""
        self._forces_valid = False
        raise SimulationError(f"step {step}: {what}.{where}", step=step, particle=i, dump=dump)

    # ------------------------------------------------------------------ output
    def state(self) -> dict:
        """Numpy copies (SI): position, velocity, angular_velocity, force (interaction force of
        the last step, gravity excluded), torque, radius, material, mass."""
        n = self.n_particles
        if self._engine is None or self._engine_stale:
            h = self._host
            z = np.zeros((n, 3))
            rho = np.array([m.density for m in self.model.materials])[h["material"]] if n else np.zeros(0)
            return dict(position=h["position"].copy(), velocity=h["velocity"].copy(),
                        angular_velocity=h["angular_velocity"].copy(), force=z, torque=z.copy(),
                        radius=h["radius"].copy(), material=h["material"].copy(),
                        mass=rho * 4 / 3 * np.pi * h["radius"] ** 3, charge=h["charge"].copy())
        e = self._engine
        d = self._device(*self._STATE_FIELDS, optional=("asleep",))
        f, t, mass, v, w = (d[k].astype(float) for k in ("f", "t", "mass", "v", "w"))
        if self._kicked:  # device holds half-step velocities: add the closing half kick here, so
            # that the device state never depends on where a run was split
            h = 0.5 * self.dt
            v = v + h * (f / mass[:, None] + np.asarray(self.gravity))
            w = w + h * t * d["inv_inertia"][:, None]
            if e.sw.sleep:
                still = d["asleep"] == 1
                v[still] = 0.0
                w[still] = 0.0
        return dict(position=d["x"], velocity=v, angular_velocity=w, force=f, torque=t,
                    radius=d["radius"].astype(float), material=d["mat"], mass=mass, charge=self._host["charge"].copy())

    def n_asleep(self) -> int:
        """Number of sleeping particles (0 without sleeping)."""
        if self._engine is None or self._engine_stale:
            return 0
        return int(self._engine.n_asleep(self.n_particles))

    def contacts(self) -> int:
        """Number of particle-particle contacts (pairs with overlap > 0)."""
        s = self.state()
        from scipy.spatial import cKDTree

        box = np.array(self.domain.size)
        pos = s["position"] - np.array(self.domain.lo)
        per = np.array(self.domain.periodic)
        if per.any():
            pos = np.where(per, np.mod(pos, box), pos)
            tree = cKDTree(pos, boxsize=np.where(per, box, 1e300))
        else:
            tree = cKDTree(pos)
        pairs = tree.query_pairs(2 * s["radius"].max(), output_type="ndarray")
        if len(pairs) == 0:
            return 0
        d = pos[pairs[:, 1]] - pos[pairs[:, 0]]
        d = np.where(per, d - box * np.round(d / box), d)
        return int(np.sum(np.linalg.norm(d, axis=1) < s["radius"][pairs[:, 0]] + s["radius"][pairs[:, 1]]))

    # ------------------------------------------------------------------ checkpoints
    def checkpoint(self) -> dict:
        """Everything needed to continue bit for bit: particles, contact history, time, step."""
        self._ensure_ready() if self._engine is None else None
        e, n = self._engine, self.n_particles
        order = self._order()
        extra = (("home",) if e.st.nl.awake_counts else ()) + (("nb_far", "count_far") if e.st.nl.far else ())
        d = self._device("count", "nb", "x_ref", "xi", "xi_w", "f", "t", "v", "vp", "w",
                         optional=("mr", "mr_w", "asleep", "calm", "slept_at") + extra)
        count, nb = d["count"], d["nb"]
        live = np.arange(nb.shape[1])[None, :] < count[:, None]
        nb = np.where(live, order[np.clip(nb, 0, n - 1)], 0)  # partner slots -> particle indices
        ck = dict(self.state(), step=self.step, time=self.time, K=e.st.K, kicked=self._kicked,
                  nb=nb.astype(np.int32), nb_count=count, half=e.sw.half, slot_order=order,
                  x_ref=d["x_ref"], xi=d["xi"], xi_w=d["xi_w"], force_raw=d["f"], torque_raw=d["t"],
                  velocity_raw=d["v"], velocity_pred=d["vp"], omega_raw=d["w"])
        ck.update({k: d[k] for k in ("mr", "mr_w", "asleep", "calm", "slept_at", "home", "nb_far", "count_far")
                   if k in d})
        if e.sw.far_field and self._far_force is not None:  # held until the next refresh
            ck.update(far_force=self._far_force.copy())
        return ck

    def _restore_history(self, ck):
        e = self._engine
        self._push_state()  # slots = particle indices again: the checkpoint's arrays are in that order
        n = len(ck["nb_count"])
        cap, k_new = e.st.capacity, e.st.K
        k_old = ck["nb"].shape[1]
        if k_old > k_new:
            raise ValueError(f"restore: checkpoint has {k_old} neighbour slots, engine {k_new}")

        pending = []  # (field, padded array), written together by flush (one copy kernel)

        def put(field, arr, shape_tail):
            out = np.zeros((cap,) + shape_tail, dtype=numpy_dtype(field))
            sl = (slice(0, n),) + tuple(slice(0, s) for s in arr.shape[1:])
            out[sl] = arr
            pending.append((field, out))

        def flush():
            if pending:
                e.st.copies.push(*zip(*pending))
                pending.clear()

        nb, count = np.asarray(ck["nb"]), np.asarray(ck["nb_count"])
        rows = {"xi": np.asarray(ck["xi"])}
        if "mr" in ck:
            rows["mr"] = np.asarray(ck["mr"])
        half = bool(ck["half"]) if "half" in ck else _rows_are_half(nb, count)
        if half != e.sw.half:  # written with the other kind of list
            nb, count, rows = _convert_rows(nb, count, rows, half, k_new)
            ck = dict(ck, xi=rows["xi"], **({"mr": rows["mr"]} if "mr" in rows else {}))
        put(e.st.nl.nb, nb, (k_new,))
        put(e.st.nl.count, count, ())
        put(e.st.x_ref, ck["x_ref"], (3,))
        put(e.st.xi, ck["xi"], (k_new, 3))
        nw = e.st.xi_w.shape[1]
        put(e.st.xi_w, ck["xi_w"][:, :nw], (nw, 3))
        if hasattr(e.st, "mr") and "mr" in ck:
            put(e.st.mr, ck["mr"], (k_new, 3))
            put(e.st.mr_w, ck["mr_w"][:, :nw], (nw, 3))
        if e.sw.sleep and "asleep" in ck:
            # 3 = woken at the last drift: a checkpoint follows that step's forces, so its spring
            # handoff is done; awake (0), no second handoff from a force re-evaluation
            put(e.st.asleep, np.where(np.asarray(ck["asleep"]) == 3, 0, ck["asleep"]), ())
            put(e.st.calm, ck["calm"], ())
            if "slept_at" in ck:
                put(e.st.slept_at, ck["slept_at"], ())
        if e.st.nl.awake_counts and "home" in ck:
            put(e.st.nl.home, ck["home"], ())
        if e.st.nl.far:  # the charges' list as the run had it, or (from a checkpoint without it) a new one
            if "nb_far" in ck and ck["nb_far"].shape[1] <= e.st.nl.K_far:
                put(e.st.nl.nb_far, ck["nb_far"], (e.st.nl.K_far,))
                put(e.st.nl.count_far, ck["count_far"], ())
            else:
                flush()
                self._rebuild(int(ck["step"]))
        flush()
        if e.sw.far_field:  # the long-range forces the run held (slots = indices with charges)
            if "far_force" in ck and len(ck["far_force"]) == self.n_particles:
                self._put_far(np.asarray(ck["far_force"]))
            else:
                self._refresh_far()
        put(e.st.f, ck["force_raw"], (3,))
        put(e.st.t, ck["torque_raw"], (3,))
        put(e.st.v, ck["velocity_raw"], (3,))
        put(e.st.vp, ck["velocity_pred"], (3,))
        put(e.st.w, ck["omega_raw"], (3,))
        flush()
        e.sort_slabs(n)
        if e.sw.reorder and "slot_order" in ck:  # the slots the run had: the same sums, the same bits
            e.set_order(n, np.asarray(ck["slot_order"], dtype=np.int32))
        # rows from another kind of list (or an older version) may point backward in the slab
        # order, which the slab list's force pass relies on: then rebuild the list (the history
        # goes with each pair; the restored forces stand)
        if e.sw.slabs and e.backward_pairs(n) > 0:
            self._rebuild(int(ck["step"]))
        elif e.st.nl.awake_counts:  # the awake counts of the cells (NeighborList.quiet): recount,
            if "home" in ck:  # or, from a checkpoint without the rows' cells, rebuild the list
                e.st.nl.count_awake(n, e.st.asleep)
            else:
                self._rebuild(int(ck["step"]))
        self._forces_valid = True
        self._kicked = bool(ck.get("kicked", True))

    def restore(self, ck: dict):
        """Load a :meth:`checkpoint` into this Simulation (same particles, walls and model)."""
        n = len(ck["radius"])
        if n != self.n_particles:
            raise ValueError(f"restore: checkpoint has {n} particles, simulation {self.n_particles}")
        self._host.update(position=np.asarray(ck["position"]), velocity=np.asarray(ck["velocity"]),
                          angular_velocity=np.asarray(ck["angular_velocity"]))
        self.step, self.time = int(ck["step"]), float(ck["time"])
        self._build_engine()
        self._restore_history(ck)


def _only(ids) -> int:
    """The one value of ``ids`` if they are all equal, else -1."""
    ids = np.unique(ids)
    return int(ids[0]) if len(ids) == 1 else -1


def _rows_are_half(nb, count) -> bool:
    """A half list holds each pair once, in the row of its lower index; a full list both ways.
    For checkpoints written before the slots were renumbered; newer ones record ``half``."""
    i = np.repeat(np.arange(len(count)), count)
    j = nb[np.arange(nb.shape[1])[None, :] < count[:, None]]
    return not np.any(j < i)


def _convert_rows(nb, count, rows, from_half, k):
    """List rows and their history (xi, mr: the pair's state seen from the row's particle) from a
    full list to a half one (keep j > i) or back (each pair once in some row: add the partner's
    row, history negated, as the gather sees it from j). For restoring a checkpoint into a
    Simulation with another ``pair_list``."""
    to_half = not from_half
    n = len(count)
    pairs = [(i, int(nb[i, q]), q) for i in range(n) for q in range(int(count[i]))]
    new_nb = np.zeros((n, k), dtype=nb.dtype)
    new_count = np.zeros(n, dtype=count.dtype)
    new_rows = {name: np.zeros((n, k, 3), dtype=a.dtype) for name, a in rows.items()}

    def add(i, j, src, sign):
        c = new_count[i]
        if c >= k:
            raise ValueError(f"restore: particle {i} needs more than {k} neighbour slots in the "
                             "converted list; raise Simulation(max_neighbors=...)")
        new_nb[i, c] = j
        for name, a in rows.items():
            new_rows[name][i, c] = sign * a[src]
        new_count[i] = c + 1

    for i, j, q in pairs:
        if from_half or j > i:
            add(i, j, (i, q), 1)
            if not to_half:
                add(j, i, (i, q), -1)
    return new_nb, new_count, new_rows

