"""The device engine: particle and contact state, the pair parameters, and the contact-force pass.

State (structure of arrays, one field per attribute) is kept apart from parameters (the
per-material-pair table, precomputed on the host by :meth:`ContactModel.pair_table`).

Precision: positions are always float64 (a 20 mm coordinate in float32 has a ~1 nm step while
overlaps are 5–200 nm); ``real`` (float32 or float64, the ``precision`` option) is used for
velocities, forces, torques, radii, masses and contact history. Relative positions are formed
in float64 and then cast, so float32 loses nothing on position resolution. Constants in the
force arithmetic are written ``typed(c, x)`` (:func:`taichi_dem.forces.typed`), so a float32
contact is computed in float32 under ``ti.init(default_fp=ti.f64)`` too (a bare literal has
default_fp's type and promoted it: f32 ran 15-18 % slower than f64 before).

Pair lists (``Simulation(pair_list=...)``):


* "full" (gather): each particle sums its own contacts from a full Verlet list, without float
  atomics. Both sides of a pair evaluate the same expressions on exactly negated inputs, so the
  pair forces cancel bit for bit (momentum is conserved to round-off) and a run is reproducible
  on any backend.
* "half": each pair once (in one of its two rows), both particles updated with float atomics;
  the sums are order-dependent on a GPU.
* "colored": each pair once, without atomics: the particles are grouped in slabs one list range
  thick, so a particle's partners are in its own or the two adjacent slabs. Each pair is in the
  row of the particle that comes first in the slab order, cyclically across a periodic seam
  (:meth:`NeighborList.owns`), so a row reaches only its own slab and the next. What the rows of
  a slab add to a particle goes to one of two partial sums of that particle (from its own slab,
  from the slab before; :meth:`Engine.push`), each written by one slab only and in row order,
  and :meth:`Engine.finish_forces` adds the two in a fixed order. So any number of slabs may run
  at once, in any order, and the sums are the same bits on any number of threads;
  meant for CPUs (a GPU wants more parallelism than slabs give). The default on a CPU. (The
  name is from its first version, which ran the slabs in three colours, one colour pass after
  another: three passes over the data per step. On one thread that took 133-170 ns per
  particle-step on the 200k bed against 116 ns now; on the 1M bed, whose slabs outgrow a core's
  L2, the three passes were faster: benchmarks/RESULTS.md, session 5.)

The Engine is composed of one mixin per concern, each in its own module: kick, drift and
sleeping (:mod:`taichi_dem.integrate`), the CPU paths that run many steps per launch and the
chooser between them (:mod:`taichi_dem.paths`), list rebuilds and the renumbering of the slots
in memory (:mod:`taichi_dem.renumber`). This module holds the state, the parameters and the
contact-force pass.
"""

import numpy as np
import taichi as ti

from .contact import CONSTANT_TORQUE, EPSD
from .forces import typed
from .forces.cohesion import coulomb_force, image_force, vdw_force
from .forces.hertz_mindlin import mindlin_tangential, normal_force
from .forces.rolling import constant_torque, epsd_torque, rolling_part
from .integrate import Integration
from .neighbor import NeighborList, on_cpu
from .paths import SERIAL_BELOW, SERIAL_BELOW_TEAM, CpuPaths, PathChooser, team_threads
from .renumber import Renumbering
from .walls import wall_geometry

SPREAD = 1024  # loop iterations per slab in the coloured force loop (see compute_forces)
ROLL_INERTIA = 1.4  # (I + m r²) / (m r²) of a solid sphere (I = 2/5 m r²): rolling about the contact


def interleaved(cap: int, *fields):
    """Place per-particle fields side by side in memory ([cap] of structs): the fields a phase
    reads together share cache lines, so a pass over particles runs a few memory streams instead
    of one per field. On the AMD EPYC (32 MB L3) the 50k settled bed ran 20 % faster with the
    particle groups below and the history in the list's slots, 10k unchanged (benchmarks/RESULTS.md,
    session 14); the same bits, only the layout changes."""
    ti.root.dense(ti.i, cap).place(*fields)
    return fields


@ti.data_oriented
class Engine(Integration, CpuPaths, Renumbering):
    def __init__(self, capacity, n_materials, pair_table, model, domain, walls, wall_packed,
                 real, gravity, skin, max_neighbors, cell_size, vdw_cutoff=0.0, coulomb_cutoff=0.0,
                 max_far_neighbors=0, sleep=None, half_list=False, colored=False, cpu_serial=None,
                 cpu_team=True, reorder=True, particle_material=-1):
        """``vdw_cutoff`` > 0 compiles the van der Waals term in, ``coulomb_cutoff`` > 0 the charges
        (and the image charges on conducting walls); 0 leaves them out of the kernels.
        ``sleep``: None, or a :class:`~taichi_dem.simulation.Sleep` (compiled in only then).
        ``cpu_serial``: True/False fixes the CPU path, None lets :class:`PathChooser` time both.
        ``cpu_team``: on a CPU with several Taichi threads, run the parallel path as a team
        (:meth:`run_team`); False: one launch per loop, as on a GPU. ``reorder``: renumber the
        slots in cell order at every list build (:meth:`reorder`; not with charges).
        ``particle_material`` >= 0: every particle has that material id (a new engine is built
        when particles are added), so the contact kernels read their pair parameters at a
        fixed place instead of looking up each partner's material."""
        self.capacity = int(capacity)
        self.real = real
        self.model = model
        self.lo = domain.lo
        self.hi = domain.hi
        self.L = domain.size
        self.periodic = domain.periodic
        self.gravity = tuple(float(g) for g in gravity)
        self.skin = float(skin)
        self.use_tangential = model.tangential != "none"
        self.rolling = model.rolling_id
        self.clamp = model.damping != "paper"
        self.eta_r = float(model.rolling_damping)
        self.vdw = vdw_cutoff > 0.0
        self.vdw_cutoff = float(vdw_cutoff)
        self.vdw_z0 = float(model.vdw_min_separation)
        self.vdw_scale = float(model.vdw_scale)
        self.coulomb = coulomb_cutoff > 0.0
        self.coulomb_cutoff = float(coulomb_cutoff)
        self.wall_kinds = tuple(w.kind for w in walls)
        self.wall_conducting = tuple(bool(getattr(w, "conducting", False)) for w in walls)
        # walls that may move (a roller, or a plane given a velocity) can wake sleeping particles
        self.wall_moving = tuple(w.kind != 0 or bool(np.any(np.asarray(getattr(w, "velocity", 0.0)) != 0))
                                 for w in walls)
        self.half = bool(half_list) or bool(colored)
        self.colored = bool(colored)
        self.sleep = sleep is not None
        if self.sleep:
            self.v_sleep = float(sleep.speed)
            self.calm_steps = int(sleep.steps)
            self.wake_distance = float(sleep.wake_distance)
        self.n_walls = len(walls)
        self.K = int(max_neighbors)
        nw = max(self.n_walls, 1)
        cap = self.capacity
        vec = lambda dt, shape: ti.Vector.field(3, dt, shape=shape)  # noqa: E731
        v3 = lambda dt: ti.Vector.field(3, dt)  # noqa: E731  (placed by interleaved or by the list)
        # -- particle state, grouped by the phases that read it together (see interleaved)
        self.x, self.radius = interleaved(cap, v3(ti.f64), ti.field(real))  # every list entry reads both
        self.x_ref = vec(ti.f64, cap)
        # vp: predicted full-step velocity, for the normal dashpot
        (self.v, self.vp, self.w, self.mass,
         self.inv_inertia) = interleaved(cap, v3(real), v3(real), v3(real), ti.field(real), ti.field(real))
        self.f, self.t = interleaved(cap, v3(real), v3(real))
        self.mat = ti.field(ti.i32, cap)
        self.one_material = int(particle_material)
        if colored:  # partial sums of f and t from the slab before i's (the only other slab whose
            # rows reach i); f and t take what i's own slab adds (see push)
            self.f_s, self.t_s = interleaved(cap, v3(real), v3(real))
        self._parts = (self.f_s, self.t_s) if colored else (self.f, self.t)  # what push writes
        if self.sleep:
            # 0 awake, 1 asleep, 2 wake requested (by a partner, in the force pass), 3 woken at
            # the last drift (full list: its row takes its partners' newer springs, handoff_springs)
            self.asleep = ti.field(ti.i32, cap)
            self.calm = ti.field(ti.i32, cap)
            self.slept_at = ti.field(ti.f64, cap)  # time of the last force pass before it slept
        if self.coulomb:
            self.charge = ti.field(real, cap)
        # -- contact history, aligned with the neighbour list rows (placed in the list's slots,
        # beside the partner ids: NeighborList row_fields); walls get their own slots
        self.xi, self.xi_tmp = v3(real), v3(real)
        rows, rows_new = (self.xi,), (self.xi_tmp,)
        self.xi_w = vec(real, (cap, nw))
        if self.rolling == EPSD:
            self.mr, self.mr_tmp = v3(real), v3(real)
            rows, rows_new = (self.xi, self.mr), (self.xi_tmp, self.mr_tmp)
            self.mr_w = vec(real, (cap, nw))
        self.nl = NeighborList(cap, self.K, domain.lo, domain.hi, domain.periodic, cell_size,
                               contact_extra=self.vdw_cutoff,
                               far_range=self.coulomb_cutoff + self.skin if self.coulomb else 0.0,
                               max_far=max_far_neighbors, half=self.half, colored=self.colored,
                               row_fields=rows, row_fields_new=rows_new)
        # -- parameters: material-pair table, walls
        m = max(n_materials, 1)
        self.pair = {k: ti.field(real, (m, m)) for k in ("e_star", "kt_kn", "ct_cn", "damp", "mu", "mu_r",
                                                          "hamaker")}
        for k, fld in self.pair.items():
            fld.from_numpy(np.asarray(pair_table[k], dtype=np.float32 if real == ti.f32 else np.float64))
        self.w_origin = vec(ti.f64, nw)
        self.w_axis = vec(ti.f64, nw)
        self.w_vel = vec(ti.f64, nw)
        self.w_omega = vec(ti.f64, nw)
        self.w_radius = ti.field(ti.f64, nw)
        self.w_mat = ti.field(ti.i32, nw)
        for k, (wall, pk) in enumerate(zip(walls, wall_packed)):
            self.set_wall(k, pk, model.material_id(wall.material))
        self.bad_particle = ti.field(ti.i32, shape=())
        # -- memory order: slot -> Simulation index, and the scratch fields of a renumbering
        self.reorder_on = bool(reorder) and not self.coulomb
        self.order = ti.field(ti.i32, cap)
        if self.reorder_on:
            self.perm = ti.field(ti.i32, cap)
            self.inv = ti.field(ti.i32, cap)
            self.tmp_v = vec(ti.f64, cap)
            self.tmp_r = ti.field(ti.f64, cap)
            self.tmp_i = ti.field(ti.i32, cap)
            self.xi_w_tmp = vec(real, (cap, nw))
            if self.rolling == EPSD:
                self.mr_w_tmp = vec(real, (cap, nw))
            # (field, scratch) pairs that apply_perm carries over
            self._perm_state = ([(f, self.tmp_v) for f in (self.x, self.x_ref, self.v, self.vp, self.w,
                                                            self.f, self.t)]
                                + [(f, self.tmp_r) for f in (self.radius, self.mass, self.inv_inertia)]
                                + [(f, self.tmp_i) for f in [self.mat, self.order]
                                   + ([self.asleep, self.calm] if self.sleep else [])]
                                + ([(self.slept_at, self.tmp_r)] if self.sleep else []))
            epsd = self.rolling == EPSD
            self._perm_rows = [(self.xi, self.xi_tmp)] + ([(self.mr, self.mr_tmp)] if epsd else [])
            self._perm_walls = [(self.xi_w, self.xi_w_tmp)] + ([(self.mr_w, self.mr_w_tmp)] if epsd else [])
        cfg = ti.lang.impl.current_cfg()
        cpu = on_cpu()
        self.team_size = team_threads() if cpu else 1
        self.team = bool(cpu_team) and self.team_size >= 2
        if not cpu:
            cpu_serial = False
        elif cfg.cpu_max_num_threads == 1 or self.capacity < (SERIAL_BELOW_TEAM if self.team
                                                               else SERIAL_BELOW):
            cpu_serial = True if cpu_serial is None else cpu_serial
        self.path = PathChooser(cpu_serial, self.capacity)
        if self.team:
            self.team_bar = ti.field(ti.i32, shape=())      # barrier arrivals (monotonic per launch)
            self.team_code = ti.field(ti.i32, shape=self.team_size)
            self.team_d2 = ti.field(ti.f64, shape=self.team_size)
            self.team_fail = ti.field(ti.i32, shape=())
            self.team_out = ti.field(ti.i32, shape=())

    def set_wall(self, k, pk, mat_id):
        self.w_origin[k] = pk["origin"]
        self.w_axis[k] = pk["axis"]
        self.w_vel[k] = pk["velocity"]
        self.w_omega[k] = pk["omega"]
        self.w_radius[k] = pk["radius"]
        self.w_mat[k] = mat_id

    @ti.kernel
    def zero_forces(self, n: ti.i32):
        for i in range(n):
            self.f[i] = ti.Vector.zero(self.real, 3)
            self.t[i] = ti.Vector.zero(self.real, 3)

    # ------------------------------------------------------------------ forces
    @ti.func
    def contact(self, mi, mj, n, delta, vc, vn_pred, w_rel, r_eff, m_eff, arm, inv_i_sum, inertia_r,
                xi, mr, dt, hist_dt, f_coh):
        """Compose the slots for one contact. Returns (force on i, n × F_t, rolling torque on i, xi, mr);
        the torque on i is arm_i (n × F_t) + M_r, on the partner r_j (n × F_t) - M_r."""
        vn = vc.dot(n)
        f_n, f_el, s_n, c_n = normal_force(self.pair["e_star"][mi, mj], r_eff, m_eff,
                                           self.pair["damp"][mi, mj], delta, vn_pred, self.clamp)
        force = -f_n * n
        tt = ti.Vector.zero(self.real, 3)
        m_roll = ti.Vector.zero(self.real, 3)
        if ti.static(self.use_tangential):
            vt = vc - vn * n
            f_t, xi = mindlin_tangential(xi, n, vt, hist_dt, s_n * self.pair["kt_kn"][mi, mj],
                                         c_n * self.pair["ct_cn"][mi, mj], self.pair["mu"][mi, mj],
                                         f_el + f_coh)
            force += f_t
            tt = n.cross(f_t)
        if ti.static(self.rolling == CONSTANT_TORQUE):
            m_roll = constant_torque(rolling_part(w_rel, n), self.pair["mu_r"][mi, mj], f_n,
                                      r_eff, inv_i_sum, dt)
        elif ti.static(self.rolling == EPSD):
            m_r, mr = epsd_torque(mr, n, rolling_part(w_rel, n), hist_dt, self.pair["mu_r"][mi, mj],
                                  f_n, r_eff, s_n, inertia_r, self.eta_r)
            m_roll = m_r
        return force, tt, m_roll, xi, mr

    @ti.kernel
    def compute_forces(self, n: ti.i32, t: ti.f64, dt_: ti.f64, hist_dt_: ti.f64):
        """Forces and torques at time t; contact history advances by hist_dt (0 when forces
        are only re-evaluated, e.g. at start-up, so history is never advanced twice).

        Coloured half list: the particles are grouped in slabs (see :class:`NeighborList`) and
        every slab runs as its own task; a particle's partners lie in its own or the two
        adjacent slabs (a row only the next one, :meth:`NeighborList.owns`), and what a slab
        adds to a particle goes to that particle's partial sum for this slab (own, before),
        which no other slab writes (:meth:`push`): no atomics, and each sum is taken in one
        fixed order. :meth:`finish_forces` adds the two."""
        dt = ti.cast(dt_, self.real)
        hist_dt = ti.cast(hist_dt_, self.real)
        if ti.static(self.colored):
            # Taichi's CPU backend hands each thread blocks of 512-1024 loop iterations, so a
            # loop over a few slabs would run on one thread: iterate SPREAD times per slab and
            # let the first iteration of each stride do the slab's work.
            for it in range(ti.static(self.nl.n_slabs * SPREAD)):
                if it % SPREAD == 0:
                    s = it // SPREAD
                    for p in range(self.nl.slab_start[s], self.nl.slab_start[s + 1]):
                        self.particle_forces(self.nl.slab_ids[p], t, dt, hist_dt)
            for i in range(n):
                self.finish_forces(i)
        else:
            if ti.static(self.sleep and not self.half):
                for i in range(n):
                    self.handoff_springs(i)
            for i in range(n):
                self.row(i, t, dt, hist_dt)

    @ti.func
    def row(self, i, t, dt, hist_dt):
        """Particle i's list row and walls, unless it sleeps with the gather (then it keeps the
        force it fell asleep with); the half lists visit a sleeper's row for its awake partners."""
        if ti.static(self.sleep and not self.half):
            if self.asleep[i] == 0 or self.asleep[i] == 3:  # 1, 2: asleep when the pass began
                self.particle_forces(i, t, dt, hist_dt)
        else:
            self.particle_forces(i, t, dt, hist_dt)

    def forces(self, n: int, t: float, dt: float, hist_dt: float):
        """Evaluate forces and torques at time t (see :meth:`compute_forces`), serially where
        :meth:`serial` says so."""
        if self.fused():
            self.run_fused(n, 0, dt, t, hist_dt, 1)
        else:
            self.compute_forces(n, t, dt, hist_dt)

    @ti.func
    def store_history(self, i, k, xi, mr, wall: ti.template()):
        """Write one contact's tangential (and, with EPSD, rolling) history: list slot k of particle
        i, or its wall slot k."""
        if ti.static(wall):
            self.xi_w[i, k] = xi
            if ti.static(self.rolling == EPSD):
                self.mr_w[i, k] = mr
        else:
            self.xi[i, k] = xi
            if ti.static(self.rolling == EPSD):
                self.mr[i, k] = mr

    @ti.func
    def push(self, fld: ti.template(), part: ti.template(), j, side, value):
        """fld[j] += value in the half-list modes. "half": an atomic add. Coloured list: ``side``
        says where the running row's slab lies from j: 0 its own slab (into fld[j]), 1 the slab
        before (part[j]; rows reach no other slab, see :meth:`NeighborList.owns`). Only one
        slab writes each of these sums of a particle, so slabs may run together without atomics."""
        if ti.static(self.colored):
            if side == 0:
                fld[j] = fld[j] + value
            else:
                part[j] = part[j] + value
        else:
            fld[j] += value  # atomic add

    @ti.func
    def side_of(self, j, s_i):
        """1 if partner j is outside the running row's slab s_i (0 without slabs)."""
        side = 0
        if ti.static(self.colored):
            if self.nl.slab_of[j] != s_i:
                side = 1
        return side

    @ti.func
    def push_force(self, j, side, f):
        self.push(self.f, self._parts[0], j, side, f)

    @ti.func
    def push_torque(self, j, side, tq):
        self.push(self.t, self._parts[1], j, side, tq)

    @ti.func
    def finish_forces(self, i):
        """Coloured list: f = f_before + f_own (and t likewise), the partial sum set back to 0:
        the same order on any number of threads."""
        if ti.static(self.colored):
            zero3 = ti.Vector.zero(self.real, 3)
            self.f[i] = self.f_s[i] + self.f[i]
            self.t[i] = self.t_s[i] + self.t[i]
            self.f_s[i] = zero3
            self.t_s[i] = zero3

    @ti.func
    def material_of(self, i):
        """Particle i's material id: the one material all particles have, or its own."""
        m = 0
        if ti.static(self.one_material >= 0):
            m = ti.static(self.one_material)
        else:
            m = self.mat[i]
        return m

    @ti.func
    def particle_forces(self, i, t, dt, hist_dt):
        """All contacts, cohesion and charges of particle i (its whole row of the list), and its walls."""
        xi_pos = self.x[i]
        ri = self.radius[i]
        mi = self.material_of(i)
        vi = self.v[i]
        vpi = self.vp[i]
        wi = self.w[i]
        m_i = self.mass[i]
        inv_ii = self.inv_inertia[i]
        force = ti.Vector.zero(self.real, 3)
        torque = ti.Vector.zero(self.real, 3)
        zero3 = ti.Vector.zero(self.real, 3)
        roll_i = ti.cast(0.0, self.real)
        if ti.static(self.rolling == EPSD):
            roll_i = typed(ROLL_INERTIA, m_i) * m_i * ri * ri  # rolling inertia about the contact point
        i_asleep = False
        if ti.static(self.sleep and self.half):
            i_asleep = self.asleep[i] != 0  # asleep when the pass began (2: woken since)
        s_i = 0
        if ti.static(self.colored):
            s_i = self.nl.slab_of[i]
        for k in range(self.nl.count[i]):
            j = self.nl.nb[i, k]
            if ti.static(self.sleep and self.half):
                if i_asleep and self.asleep[j] != 0:
                    continue  # two sleepers: the pair (and its one history row) stays frozen
            d = ti.cast(self.nl.min_image(self.x[j] - xi_pos), self.real)
            rj = self.radius[j]
            rs = ri + rj
            dist2 = d.norm_sqr()
            reach = rs
            if ti.static(self.vdw):
                reach = rs + typed(self.vdw_cutoff, rs)
            f_coh = ti.cast(0.0, self.real)
            if ti.static(self.vdw):
                if dist2 < reach * reach and dist2 > 0.0:
                    dist = ti.sqrt(dist2)
                    f_coh = vdw_force(self.pair["hamaker"][mi, self.material_of(j)], ri * rj / rs,
                                      dist - rs, self.vdw_z0, self.vdw_cutoff, self.vdw_scale)
                    fv = (f_coh / dist) * d  # eq. 11, attractive along n
                    force += fv
                    if ti.static(self.half):
                        self.push_force(j, self.side_of(j, s_i), -fv)
            if dist2 < rs * rs and dist2 > typed(0.0, dist2):  # coincident centres: no normal, no force
                dist = ti.sqrt(dist2)
                nrm = (typed(1.0, dist) / dist) * d  # one division, not three
                m_j = self.mass[j]
                inv_ij = self.inv_inertia[j]
                # R* = r_i r_j / (r_i + r_j), m* = m_i m_j / (m_i + m_j) with one shared division
                q = typed(1.0, rs) / (rs * (m_i + m_j))
                r_eff = ri * rj * (m_i + m_j) * q
                m_eff = m_i * m_j * rs * q
                vc = (vi - self.v[j]) + (ri * wi + rj * self.w[j]).cross(nrm)
                if ti.static(self.sleep):
                    if vc.norm() > 2.0 * self.v_sleep:  # a moving partner wakes a sleeper (next step)
                        if self.asleep[j] == 1:  # (a write of 2 only: the same result in any order)
                            self.asleep[j] = 2
                        if ti.static(self.half):  # the pair is in this row only: wake i as well
                            if i_asleep:
                                self.asleep[i] = 2
                mr = zero3
                inertia_r = ti.cast(0.0, self.real)
                if ti.static(self.rolling == EPSD):
                    mr = self.mr[i, k]
                    roll_j = typed(ROLL_INERTIA, m_j) * m_j * rj * rj
                    inertia_r = roll_i * roll_j / (roll_i + roll_j)
                fc, tt, m_roll, h, mr = self.contact(mi, self.material_of(j), nrm, rs - dist, vc,
                                             (vpi - self.vp[j]).dot(nrm), wi - self.w[j],
                                             r_eff, m_eff, ri,
                                             inv_ii + inv_ij, inertia_r, self.xi[i, k], mr, dt,
                                             hist_dt, f_coh)
                force += fc
                torque += ri * tt + m_roll
                if ti.static(self.half):
                    side = self.side_of(j, s_i)
                    self.push_force(j, side, -fc)
                    self.push_torque(j, side, rj * tt - m_roll)
                self.store_history(i, k, h, mr, False)
            else:
                self.store_history(i, k, zero3, zero3, False)
        if ti.static(self.coulomb):
            qi = self.charge[i]
            for k in range(self.nl.count_far[i]):
                j = self.nl.nb_far[i, k]
                d = ti.cast(self.nl.min_image(self.x[j] - xi_pos), self.real)
                dist = d.norm()
                if dist < self.coulomb_cutoff and dist > 0.0:
                    fq = coulomb_force(qi * self.charge[j], dist, ri + self.radius[j]) * (d / dist)  # eq. 13
                    force += fq
                    if ti.static(self.half):
                        self.push_force(j, self.side_of(j, s_i), -fq)
        # walls for sleepers too: one woken in this pass (its state is read as at the pass start)
        # then has its wall force in its first step
        for w in ti.static(range(self.n_walls)):
            h, nw, vs, ws = wall_geometry(self.wall_kinds[w], self.w_origin[w], self.w_axis[w],
                                          self.w_radius[w], self.w_vel[w], self.w_omega[w],
                                          xi_pos, t)
            delta = ri - ti.cast(h, self.real)
            f_coh_w = ti.cast(0.0, self.real)
            if ti.static(self.vdw):
                f_coh_w = vdw_force(self.pair["hamaker"][mi, self.w_mat[w]], ri, -delta, self.vdw_z0,
                                    self.vdw_cutoff, self.vdw_scale)
                force += f_coh_w * ti.cast(nw, self.real)  # eq. 12
            if ti.static(self.coulomb and self.wall_conducting[w]):
                if h < self.coulomb_cutoff:
                    force += image_force(self.charge[i], ti.cast(h, self.real), ri) * ti.cast(nw, self.real)  # eq. 14
            if delta > 0.0:
                nrm = ti.cast(nw, self.real)
                vc = (vi - ti.cast(vs, self.real)) + (ri * wi).cross(nrm)
                mr = zero3
                inertia_r = ti.cast(0.0, self.real)
                if ti.static(self.rolling == EPSD):
                    mr = self.mr_w[i, w]
                    inertia_r = roll_i
                fc, tt, m_roll, hist, mr = self.contact(mi, self.w_mat[w], nrm, delta, vc,
                                                (vpi - ti.cast(vs, self.real)).dot(nrm),
                                                wi - ti.cast(ws, self.real), ri, m_i, ri, inv_ii,
                                                inertia_r, self.xi_w[i, w], mr, dt, hist_dt, f_coh_w)
                force += fc
                torque += ri * tt + m_roll
                self.store_history(i, w, hist, mr, True)
            else:
                self.store_history(i, w, zero3, zero3, True)
        if ti.static(self.half):
            self.push_force(i, 0, force)
            self.push_torque(i, 0, torque)
        else:
            self.f[i] = force
            self.t[i] = torque
