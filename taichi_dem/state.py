"""The engine's device data, in three parts handed to every kernel part explicitly:

* :class:`Switches`: which terms and modes the kernels contain (compile-time, read as
  ``ti.static(sw.x)``); frozen, one per engine, so changing one builds a new engine.
* :class:`Params`: what the contacts and motion depend on but never change: the
  per-material-pair table (precomputed on the host, :meth:`ContactModel.pair_table`), the wall
  table (0-D fields per wall, so moving a wall never recompiles) and the scalar constants
  (gravity, skin, cut-offs, sleep thresholds, the box), compiled in as numbers.
* :class:`DeviceState`: what a step changes: one field per particle attribute (structure of
  arrays, grouped by the phases that read them together, see :func:`interleaved`), the
  neighbour-list rows with the contact history beside them, the wall contact history, the
  slot order and the report of a failed step.

Units: SI throughout (m, s, kg, N, N m, C). Precision: positions are always float64 (a 20 mm
coordinate in float32 has a ~1 nm step while overlaps are 5–200 nm); ``real`` (float32 or
float64, the ``precision`` option) is used for velocities, forces, torques, radii, masses and
contact history. Relative positions are formed in float64 and then cast, so float32 loses
nothing on position resolution. Device slots are not the Simulation's indices once a list build
has renumbered them: ``order[slot]`` is the index, and every host-side array uses the index.
"""

from dataclasses import dataclass
from typing import Any

import numpy as np
import taichi as ti

from .contact import EPSD
from .neighbor import NeighborList
from .transfer import Copies, FieldCopy


@dataclass(frozen=True)
class Switches:
    """The compile-time switches of one engine (each gates code as ``ti.static(...)``)."""

    real: Any                  # ti.f32 or ti.f64: velocities, forces, history
    half: bool                 # each pair once in the list ("half" or "slabs")
    slabs: bool                # the slab list: each pair once, no atomics (see taichi_dem.contact_pass)
    sleep: bool                # particles at rest sleep (Simulation(sleep=Sleep(...)))
    tangential: bool           # Mindlin tangential force with history
    rolling: int               # contact.NONE, CONSTANT_TORQUE or EPSD
    clamp: bool                # normal force clamped at >= 0 (damping != "paper")
    vdw: bool                  # van der Waals cohesion
    coulomb: bool              # charges within a cutoff (eq. 13, the far list; eq. 14 on conducting walls)
    far_field: bool            # charges in long range: each particle's Coulomb force comes from the host
                               # (taichi_dem.longrange), eq. 14 on the conducting walls but the platform
    reorder: bool              # renumber the slots in cell order at every list build
    one_material: int          # >= 0: every particle has this material id
    periodic: tuple            # per axis
    wall_kinds: tuple          # walls.PLANE / walls.CYLINDER, per wall
    wall_conducting: tuple     # per wall: image charges
    wall_moving: tuple         # per wall: may move (a roller, a plane with a velocity): wakes sleepers

    @property
    def n_walls(self) -> int:
        return len(self.wall_kinds)

    @property
    def epsd(self) -> bool:
        return self.rolling == EPSD

    @staticmethod
    def of(model, domain, walls, real, pair_list: str, sleep: bool, vdw: bool, coulomb: bool,
           reorder: bool, one_material: int = -1, far_field: bool = False, platform: int = -1) -> "Switches":
        """The switches of a Simulation's engine; ``pair_list`` is "full", "half" or "slabs";
        ``platform``: the wall whose images the long-range field carries (-1: none)."""
        slabs = pair_list == "slabs"
        return Switches(
            real=real, half=pair_list == "half" or slabs, slabs=slabs, sleep=bool(sleep),
            tangential=model.tangential != "none", rolling=int(model.rolling_id),
            clamp=model.damping != "paper", vdw=bool(vdw), coulomb=bool(coulomb), far_field=bool(far_field),
            reorder=bool(reorder) and not (coulomb or far_field), one_material=int(one_material),
            periodic=tuple(bool(p) for p in domain.periodic),
            wall_kinds=tuple(w.kind for w in walls),
            wall_conducting=tuple(bool(getattr(w, "conducting", False)) and k != platform
                                  for k, w in enumerate(walls)),
            wall_moving=tuple(w.kind != 0 or bool(np.any(np.asarray(getattr(w, "velocity", 0.0)) != 0))
                              for w in walls))


_VEC64 = ti.types.vector(3, ti.f64)


@ti.data_oriented
class Params:
    """Parameters apart from state: the material-pair table and the wall table (fields, set from
    the host) and the scalar constants (plain numbers, compiled into the kernels)."""

    PAIR_KEYS = ("e_star", "kt_kn", "ct_cn", "damp", "mu", "mu_r", "hamaker")

    def __init__(self, sw: Switches, domain, pair_table, n_materials: int, gravity, skin: float,
                 vdw_cutoff: float, coulomb_cutoff: float, model, sleep=None):
        real = sw.real
        # -- constants (numbers in the kernels)
        self.__dict__.update(self.constants(domain, gravity, skin, vdw_cutoff, coulomb_cutoff, model, sleep))
        # -- material-pair table
        m = max(n_materials, 1)
        self.pair = {k: ti.field(real, (m, m)) for k in self.PAIR_KEYS}
        self._np_real = np.float32 if real == ti.f32 else np.float64
        self.set_pairs(pair_table)
        # -- wall table (motion at t = 0; see walls.wall_geometry)
        nw = max(sw.n_walls, 1)
        self.w_origin = ti.Vector.field(3, ti.f64, nw)
        self.w_axis = ti.Vector.field(3, ti.f64, nw)
        self.w_vel = ti.Vector.field(3, ti.f64, nw)
        self.w_omega = ti.Vector.field(3, ti.f64, nw)
        self.w_radius = ti.field(ti.f64, nw)
        self.w_mat = ti.field(ti.i32, nw)

    @staticmethod
    def constants(domain, gravity, skin: float, vdw_cutoff: float, coulomb_cutoff: float, model,
                  sleep=None) -> dict:
        """The scalar constants compiled into the kernels, by name (two engines with equal
        switches, list geometry and constants run the same compiled code)."""
        c = dict(lo=tuple(domain.lo), hi=tuple(domain.hi), L=tuple(domain.size),
                 gravity=tuple(float(g) for g in gravity), skin=float(skin), eta_r=float(model.rolling_damping),
                 vdw_cutoff=float(vdw_cutoff), vdw_z0=float(model.vdw_min_separation),
                 vdw_scale=float(model.vdw_scale), coulomb_cutoff=float(coulomb_cutoff))
        if sleep is not None:
            c.update(v_sleep=float(sleep.speed), calm_steps=int(sleep.steps), wake_distance=float(sleep.wake_distance))
        return c

    def set_pairs(self, pair_table):
        """The material-pair table, from the host (:meth:`ContactModel.pair_table`), in one launch."""
        if getattr(self, "_pair_copy", None) is None:
            self._pair_copy = FieldCopy(self.pair.values())
        self._pair_copy.push([np.asarray(pair_table[k], dtype=self._np_real) for k in self.pair])

    def set_wall(self, k: int, pk: dict, mat_id: int):
        """Wall k's motion (``wall.packed(t0)``) and material id, from the host, in one launch (a field
        element set from Python compiles an accessor per field)."""
        self._put_wall(k, np.asarray(pk["origin"], float), np.asarray(pk["axis"], float),
                       np.asarray(pk["velocity"], float), np.asarray(pk["omega"], float), float(pk["radius"]),
                       int(mat_id))

    @ti.kernel
    def _put_wall(self, k: ti.i32, origin: _VEC64, axis: _VEC64, vel: _VEC64, omega: _VEC64, radius: ti.f64,
                  mat: ti.i32):
        self.w_origin[k] = origin
        self.w_axis[k] = axis
        self.w_vel[k] = vel
        self.w_omega[k] = omega
        self.w_radius[k] = radius
        self.w_mat[k] = mat


@dataclass(frozen=True)
class ListGeometry:
    """Sizes of the neighbour list (see :class:`~taichi_dem.neighbor.NeighborList`)."""

    cell_size: float           # >= the largest interaction range (m)
    max_neighbors: int         # slots per row
    contact_extra: float = 0.0  # gap added to r_i + r_j + skin (the vdW cutoff, m)
    far_range: float = 0.0     # > 0: a second list for charges (m)
    max_far: int = 0


def interleaved(cap: int, *fields):
    """Place per-particle fields side by side in memory ([cap] of structs): the fields a phase
    reads together share cache lines, so a pass over particles runs a few memory streams instead
    of one per field. On the AMD EPYC (32 MB L3) the 50k settled bed ran 20 % faster with the
    particle groups below and the history in the list's slots, 10k unchanged (2026-12-17); the same
    bits, only the layout changes."""
    ti.root.dense(ti.i, cap).place(*fields)
    return fields


@ti.data_oriented
class DeviceState:
    """The fields a step reads and writes (see the module docstring). Fields that a switch
    leaves out do not exist (``asleep`` without sleeping, ``mr`` without EPSD rolling,
    ``charge`` without charges, ``f_s``/``t_s`` without the slab list)."""

    def __init__(self, capacity: int, sw: Switches, domain, geom: ListGeometry):
        self.capacity = cap = int(capacity)
        self.K = int(geom.max_neighbors)
        real = sw.real
        nw = max(sw.n_walls, 1)
        vec = lambda dt, shape: ti.Vector.field(3, dt, shape=shape)  # noqa: E731
        v3 = lambda dt: ti.Vector.field(3, dt)  # noqa: E731  (placed by interleaved or by the list)
        # -- particles, grouped by the phases that read them together (see interleaved)
        self.x, self.radius = interleaved(cap, v3(ti.f64), ti.field(real))  # every list entry reads both
        self.x_ref = vec(ti.f64, cap)  # position at the last list build
        # vp: predicted full-step velocity, for the normal dashpot
        (self.v, self.vp, self.w, self.mass,
         self.inv_inertia) = interleaved(cap, v3(real), v3(real), v3(real), ti.field(real), ti.field(real))
        self.f, self.t = interleaved(cap, v3(real), v3(real))
        self.mat = ti.field(ti.i32, cap)
        if sw.slabs:  # partial sums of f and t from the slab before i's (the only other slab whose
            # rows reach i); f and t take what i's own slab adds (ContactPass.push)
            self.f_s, self.t_s = interleaved(cap, v3(real), v3(real))
        if sw.sleep:
            # 0 awake, 1 asleep, 2 wake requested (by a partner, in the force pass), 3 woken at
            # the last drift (full list: its row takes its partners' newer springs, handoff_springs)
            self.asleep = ti.field(ti.i32, cap)
            self.calm = ti.field(ti.i32, cap)
            self.slept_at = ti.field(ti.f64, cap)  # time of the last force pass before it slept
        if sw.coulomb or sw.far_field:
            self.charge = ti.field(real, cap)
        if sw.far_field:
            self.f_q = vec(real, cap)  # the long-range Coulomb force, held between refreshes
            self.f_far = vec(real, cap)  # its far part, from the host (taichi_dem.longrange)
        # -- contact history, aligned with the list rows (placed in the list's slots, beside the
        # partner ids: NeighborList row_fields); walls get their own slots
        self.xi, self.xi_tmp = v3(real), v3(real)
        rows, rows_new = (self.xi,), (self.xi_tmp,)
        self.xi_w = vec(real, (cap, nw))
        if sw.epsd:
            self.mr, self.mr_tmp = v3(real), v3(real)
            rows, rows_new = (self.xi, self.mr), (self.xi_tmp, self.mr_tmp)
            self.mr_w = vec(real, (cap, nw))
        self.nl = NeighborList(cap, self.K, domain.lo, domain.hi, domain.periodic, geom.cell_size,
                               contact_extra=geom.contact_extra, far_range=geom.far_range,
                               max_far=geom.max_far, half=sw.half, colored=sw.slabs,
                               row_fields=rows, row_fields_new=rows_new, awake_counts=sw.sleep and sw.half)
        # -- slot -> Simulation index; the first failing slot of a step (NAN / LEFT_DOMAIN)
        self.order = ti.field(ti.i32, cap)
        self.bad_particle = ti.field(ti.i32, shape=())
        self.copies = Copies()  # host <-> device copies of several fields in one launch (taichi_dem.transfer)

    def fields(self) -> list:
        """Every Taichi field of this state and its neighbour list."""
        return [v for part in (self, self.nl) for v in vars(part).values() if isinstance(v, ti.Field)]

    def reset(self):
        """Zero every field (particles, list rows, contact history, cells), as a new state has them:
        an engine handed to another Simulation starts from nothing of the last one's. One kernel per 24
        fields (``Field.fill`` compiles one per field: 2 s for an engine, at its first hand-on)."""
        if getattr(self, "_zeroers", None) is None:
            every = self.fields()
            self._zeroers = [zero_kernel(tuple(every[k:k + 24])) for k in range(0, len(every), 24)]
        for zero in self._zeroers:  # under Taichi's unrolling limit (32) per kernel
            zero()


def zero_kernel(fields):
    """A kernel that zeroes ``fields`` (scalar or vector/matrix fields of any shape)."""

    @ti.kernel
    def zero():
        for f in ti.static(fields):
            if ti.static(len(f.shape) == 0):  # the scalar flags
                f[None] = 0
            else:
                for I in ti.grouped(f):
                    if ti.static(isinstance(f, ti.MatrixField)):
                        for a in ti.static(range(f.n)):
                            if ti.static(f.ndim == 1):
                                f[I][a] = 0
                            else:
                                for b in ti.static(range(f.m)):
                                    f[I][a, b] = 0
                    else:
                        f[I] = 0

    return zero
