"""The contact pass: (state, parameters) -> forces and torques of every particle.

One row of the neighbour list at a time (:meth:`ContactPass.particle_forces`): load the pair,
call the pure force laws (:mod:`taichi_dem.forces`), store the force, the torque and the
contact history. Conventions (SI; ``n`` from particle i towards its partner; overlap δ > 0
when the surfaces interpenetrate) are those of :mod:`taichi_dem.forces`. Which terms exist is
decided by the engine's :class:`~taichi_dem.state.Switches` (``ti.static``), what they depend on
by its :class:`~taichi_dem.state.Params`; the loops over rows are the step body's
(:mod:`taichi_dem.step`).

Constants in the force arithmetic are written ``typed(c, x)`` (:func:`taichi_dem.forces.typed`),
so a float32 contact is computed in float32 under ``ti.init(default_fp=ti.f64)`` too (a bare
literal has default_fp's type and promoted it: f32 ran 15-18 % slower than f64 before).

Pair lists (``Simulation(pair_list=...)``):

* "full" (gather): each particle sums its own contacts from a full Verlet list, without float
  atomics. Both sides of a pair evaluate the same expressions on exactly negated inputs, so the
  pair forces cancel bit for bit (momentum is conserved to round-off) and a run is reproducible
  on any backend.
* "half": each pair once (in one of its two rows), both particles updated with float atomics;
  the sums are order-dependent on a GPU.
* "slabs" (also accepted as "colored", its first name): each pair once, without atomics: the
  particles are grouped in slabs one list range thick, so a particle's partners are in its own
  or the two adjacent slabs. Each pair is in the row of the particle that comes first in the
  slab order, cyclically across a periodic seam (:meth:`NeighborList.owns`), so a row reaches
  only its own slab and the next. What the rows of a slab add to a particle goes to one of two
  partial sums of that particle (from its own slab, from the slab before;
  :meth:`ContactPass.push`), each written by one slab only and in row order, and
  :meth:`ContactPass.finish_forces` adds the two in a fixed order. So any number of slabs may
  run at once, in any order, and the sums are the same bits on any number of threads; meant
  for CPUs (a GPU wants more parallelism than slabs give). The default on a CPU. (Its first
  version ran the slabs in three colours, one colour pass after another: three passes over the
  data per step. On one thread that took 133-170 ns per particle-step on the 200k bed against
  116 ns now; on the 1M bed, whose slabs outgrow a core's L2, the three passes were faster.
  Intel Xeon, 2026-12-13.)
"""

import taichi as ti

from .contact import CONSTANT_TORQUE, EPSD
from .forces import typed
from .forces.cohesion import coulomb_force, image_force, vdw_force
from .forces.hertz_mindlin import mindlin_tangential, normal_force
from .forces.rolling import constant_torque, epsd_torque, rolling_part
from .state import DeviceState, Params, Switches
from .walls import wall_geometry

ROLL_INERTIA = 1.4  # (I + m r²) / (m r²) of a solid sphere (I = 2/5 m r²): rolling about the contact


@ti.data_oriented
class ContactPass:
    """Forces and torques of particle rows, from the state ``st`` and the parameters ``pr``
    under the switches ``sw``. Writes ``st.f``/``st.t`` (the half lists: adds to them, and to
    the slab list's partial sums ``st.f_s``/``st.t_s``) and the contact history."""

    def __init__(self, st: DeviceState, pr: Params, sw: Switches):
        self.st, self.pr, self.sw = st, pr, sw
        # what push writes for a partner outside the row's slab
        self.parts = (st.f_s, st.t_s) if sw.slabs else (st.f, st.t)

    @ti.func
    def contact(self, mi, mj, n, delta, vc, vn_pred, w_rel, r_eff, m_eff, arm, inv_i_sum, inertia_r,
                xi, mr, dt, hist_dt, f_coh):
        """Compose the slots for one contact. Returns (force on i, n × F_t, rolling torque on i, xi, mr);
        the torque on i is arm_i (n × F_t) + M_r, on the partner r_j (n × F_t) - M_r."""
        vn = vc.dot(n)
        f_n, f_el, s_n, c_n = normal_force(self.pr.pair["e_star"][mi, mj], r_eff, m_eff,
                                           self.pr.pair["damp"][mi, mj], delta, vn_pred, self.sw.clamp)
        force = -f_n * n
        tt = ti.Vector.zero(self.sw.real, 3)
        m_roll = ti.Vector.zero(self.sw.real, 3)
        if ti.static(self.sw.tangential):
            vt = vc - vn * n
            f_t, xi = mindlin_tangential(xi, n, vt, hist_dt, s_n * self.pr.pair["kt_kn"][mi, mj],
                                         c_n * self.pr.pair["ct_cn"][mi, mj], self.pr.pair["mu"][mi, mj],
                                         f_el + f_coh)
            force += f_t
            tt = n.cross(f_t)
        if ti.static(self.sw.rolling == CONSTANT_TORQUE):
            m_roll = constant_torque(rolling_part(w_rel, n), self.pr.pair["mu_r"][mi, mj], f_n,
                                      r_eff, inv_i_sum, dt)
        elif ti.static(self.sw.rolling == EPSD):
            m_r, mr = epsd_torque(mr, n, rolling_part(w_rel, n), hist_dt, self.pr.pair["mu_r"][mi, mj],
                                  f_n, r_eff, s_n, inertia_r, self.pr.eta_r)
            m_roll = m_r
        return force, tt, m_roll, xi, mr

    @ti.func
    def row(self, i, t, dt, hist_dt):
        """Particle i's list row and walls, unless it sleeps with the gather (then it keeps the
        force it fell asleep with); the half lists visit a sleeper's row for its awake partners,
        and skip it when no particle near it is awake (:meth:`NeighborList.quiet`; a pass that does
        not advance the history, after a start or a restore, visits every row)."""
        if ti.static(self.sw.sleep and not self.sw.half):
            if self.st.asleep[i] == 0 or self.st.asleep[i] == 3:  # 1, 2: asleep when the pass began
                self.particle_forces(i, t, dt, hist_dt)
        elif ti.static(self.sw.sleep):
            if self.st.asleep[i] == 0 or hist_dt == 0.0 or not self.st.nl.quiet(i):
                self.particle_forces(i, t, dt, hist_dt)
        else:
            self.particle_forces(i, t, dt, hist_dt)

    @ti.func
    def store_history(self, i, k, xi, mr, wall: ti.template()):
        """Write one contact's tangential (and, with EPSD, rolling) history: list slot k of particle
        i, or its wall slot k."""
        if ti.static(wall):
            self.st.xi_w[i, k] = xi
            if ti.static(self.sw.rolling == EPSD):
                self.st.mr_w[i, k] = mr
        else:
            self.st.xi[i, k] = xi
            if ti.static(self.sw.rolling == EPSD):
                self.st.mr[i, k] = mr

    @ti.func
    def push(self, fld: ti.template(), part: ti.template(), j, side, value):
        """fld[j] += value in the half-list modes. "half": an atomic add. Slab list: ``side``
        says where the running row's slab lies from j: 0 its own slab (into fld[j]), 1 the slab
        before (part[j]; rows reach no other slab, see :meth:`NeighborList.owns`). Only one
        slab writes each of these sums of a particle, so slabs may run together without atomics."""
        if ti.static(self.sw.slabs):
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
        if ti.static(self.sw.slabs):
            if self.st.nl.slab_of[j] != s_i:
                side = 1
        return side

    @ti.func
    def push_force(self, j, side, f):
        self.push(self.st.f, self.parts[0], j, side, f)

    @ti.func
    def push_torque(self, j, side, tq):
        self.push(self.st.t, self.parts[1], j, side, tq)

    @ti.func
    def finish_forces(self, i):
        """Slab list: f = f_before + f_own (and t likewise), the partial sum set back to 0:
        the same order on any number of threads."""
        if ti.static(self.sw.slabs):
            zero3 = ti.Vector.zero(self.sw.real, 3)
            self.st.f[i] = self.st.f_s[i] + self.st.f[i]
            self.st.t[i] = self.st.t_s[i] + self.st.t[i]
            self.st.f_s[i] = zero3
            self.st.t_s[i] = zero3

    @ti.func
    def material_of(self, i):
        """Particle i's material id: the one material all particles have, or its own."""
        m = 0
        if ti.static(self.sw.one_material >= 0):
            m = ti.static(self.sw.one_material)
        else:
            m = self.st.mat[i]
        return m

    @ti.func
    def particle_forces(self, i, t, dt, hist_dt):
        """All contacts, cohesion and charges of particle i (its whole row of the list), and its walls."""
        xi_pos = self.st.x[i]
        ri = self.st.radius[i]
        mi = self.material_of(i)
        vi = self.st.v[i]
        vpi = self.st.vp[i]
        wi = self.st.w[i]
        m_i = self.st.mass[i]
        inv_ii = self.st.inv_inertia[i]
        force = ti.Vector.zero(self.sw.real, 3)
        torque = ti.Vector.zero(self.sw.real, 3)
        zero3 = ti.Vector.zero(self.sw.real, 3)
        roll_i = ti.cast(0.0, self.sw.real)
        if ti.static(self.sw.rolling == EPSD):
            roll_i = typed(ROLL_INERTIA, m_i) * m_i * ri * ri  # rolling inertia about the contact point
        i_asleep = False
        if ti.static(self.sw.sleep and self.sw.half):
            i_asleep = self.st.asleep[i] != 0  # asleep when the pass began (2: woken since)
        s_i = 0
        if ti.static(self.sw.slabs):
            s_i = self.st.nl.slab_of[i]
        for k in range(self.st.nl.count[i]):
            j = self.st.nl.nb[i, k]
            if ti.static(self.sw.sleep and self.sw.half):
                if i_asleep and self.st.asleep[j] != 0:
                    continue  # two sleepers: the pair (and its one history row) stays frozen
            d = ti.cast(self.st.nl.min_image(self.st.x[j] - xi_pos), self.sw.real)
            rj = self.st.radius[j]
            rs = ri + rj
            dist2 = d.norm_sqr()
            reach = rs
            if ti.static(self.sw.vdw):
                reach = rs + typed(self.pr.vdw_cutoff, rs)
            f_coh = ti.cast(0.0, self.sw.real)
            if ti.static(self.sw.vdw):
                if dist2 < reach * reach and dist2 > 0.0:
                    dist = ti.sqrt(dist2)
                    f_coh = vdw_force(self.pr.pair["hamaker"][mi, self.material_of(j)], ri * rj / rs,
                                      dist - rs, self.pr.vdw_z0, self.pr.vdw_cutoff, self.pr.vdw_scale)
                    fv = (f_coh / dist) * d  # eq. 11, attractive along n
                    force += fv
                    if ti.static(self.sw.half):
                        self.push_force(j, self.side_of(j, s_i), -fv)
            if dist2 < rs * rs and dist2 > typed(0.0, dist2):  # coincident centres: no normal, no force
                dist = ti.sqrt(dist2)
                nrm = (typed(1.0, dist) / dist) * d  # one division, not three
                m_j = self.st.mass[j]
                inv_ij = self.st.inv_inertia[j]
                # R* = r_i r_j / (r_i + r_j), m* = m_i m_j / (m_i + m_j) with one shared division
                q = typed(1.0, rs) / (rs * (m_i + m_j))
                r_eff = ri * rj * (m_i + m_j) * q
                m_eff = m_i * m_j * rs * q
                vc = (vi - self.st.v[j]) + (ri * wi + rj * self.st.w[j]).cross(nrm)
                if ti.static(self.sw.sleep):
                    if vc.norm() > 2.0 * self.pr.v_sleep:  # a moving partner wakes a sleeper (next step)
                        if self.st.asleep[j] == 1:  # (a write of 2 only: the same result in any order)
                            self.st.asleep[j] = 2
                        if ti.static(self.sw.half):  # the pair is in this row only: wake i as well
                            if i_asleep:
                                self.st.asleep[i] = 2
                mr = zero3
                inertia_r = ti.cast(0.0, self.sw.real)
                if ti.static(self.sw.rolling == EPSD):
                    mr = self.st.mr[i, k]
                    roll_j = typed(ROLL_INERTIA, m_j) * m_j * rj * rj
                    inertia_r = roll_i * roll_j / (roll_i + roll_j)
                fc, tt, m_roll, h, mr = self.contact(mi, self.material_of(j), nrm, rs - dist, vc,
                                             (vpi - self.st.vp[j]).dot(nrm), wi - self.st.w[j],
                                             r_eff, m_eff, ri,
                                             inv_ii + inv_ij, inertia_r, self.st.xi[i, k], mr, dt,
                                             hist_dt, f_coh)
                force += fc
                torque += ri * tt + m_roll
                if ti.static(self.sw.half):
                    side = self.side_of(j, s_i)
                    self.push_force(j, side, -fc)
                    self.push_torque(j, side, rj * tt - m_roll)
                self.store_history(i, k, h, mr, False)
            else:
                self.store_history(i, k, zero3, zero3, False)
        if ti.static(self.sw.coulomb):
            qi = self.st.charge[i]
            for k in range(self.st.nl.count_far[i]):
                j = self.st.nl.nb_far[i, k]
                d = ti.cast(self.st.nl.min_image(self.st.x[j] - xi_pos), self.sw.real)
                dist = d.norm()
                if dist < self.pr.coulomb_cutoff and dist > 0.0:
                    fq = coulomb_force(qi * self.st.charge[j], dist, ri + self.st.radius[j]) * (d / dist)  # eq. 13
                    force += fq
                    if ti.static(self.sw.half):
                        self.push_force(j, self.side_of(j, s_i), -fq)
        if ti.static(self.sw.far_field):
            force += self.st.f_q[i]  # eq. 13 over all pairs and copies, the platform's images (host)
        # walls: not for a sleeper of the half lists (its force is not used: woken, it rests a pass)
        if not i_asleep:
            for w in ti.static(range(self.sw.n_walls)):
                h, nw, vs, ws = wall_geometry(self.sw.wall_kinds[w], self.pr.w_origin[w], self.pr.w_axis[w],
                                              self.pr.w_radius[w], self.pr.w_vel[w], self.pr.w_omega[w],
                                              xi_pos, t)
                delta = ri - ti.cast(h, self.sw.real)
                f_coh_w = ti.cast(0.0, self.sw.real)
                if ti.static(self.sw.vdw):
                    f_coh_w = vdw_force(self.pr.pair["hamaker"][mi, self.pr.w_mat[w]], ri, -delta, self.pr.vdw_z0,
                                        self.pr.vdw_cutoff, self.pr.vdw_scale)
                    force += f_coh_w * ti.cast(nw, self.sw.real)  # eq. 12
                if ti.static((self.sw.coulomb or self.sw.far_field) and self.sw.wall_conducting[w]):
                    if h < self.pr.coulomb_cutoff:
                        force += (image_force(self.st.charge[i], ti.cast(h, self.sw.real), ri)  # eq. 14
                                  * ti.cast(nw, self.sw.real))
                if delta > 0.0:
                    nrm = ti.cast(nw, self.sw.real)
                    vc = (vi - ti.cast(vs, self.sw.real)) + (ri * wi).cross(nrm)
                    mr = zero3
                    inertia_r = ti.cast(0.0, self.sw.real)
                    if ti.static(self.sw.rolling == EPSD):
                        mr = self.st.mr_w[i, w]
                        inertia_r = roll_i
                    fc, tt, m_roll, hist, mr = self.contact(mi, self.pr.w_mat[w], nrm, delta, vc,
                                                    (vpi - ti.cast(vs, self.sw.real)).dot(nrm),
                                                    wi - ti.cast(ws, self.sw.real), ri, m_i, ri, inv_ii,
                                                    inertia_r, self.st.xi_w[i, w], mr, dt, hist_dt, f_coh_w)
                    force += fc
                    torque += ri * tt + m_roll
                    self.store_history(i, w, hist, mr, True)
                else:
                    self.store_history(i, w, zero3, zero3, True)
        if ti.static(self.sw.half):
            self.push_force(i, 0, force)
            self.push_torque(i, 0, torque)
        else:
            self.st.f[i] = force
            self.st.t[i] = torque
