"""Kick, drift and sleeping of the particles: the part of :class:`~taichi_dem.engine.Engine`
that advances the state (a mixin; the fields are the Engine's).

Velocity Verlet in its kick-drift (leapfrog) form. After a force evaluation at t
the velocity is kicked by a full dt (a half dt on the very first step) and the position
drifted; forces are then evaluated once, so the contact history is advanced exactly once per
step with the half-step velocity, i.e. by the displacement the positions really made (the
"synchronised" scheme of LAMMPS); the normal dashpot uses the predicted full-step velocity
``vp``. The device always holds half-step velocities: ``Simulation.state()`` adds the closing
half kick on the host, so splitting a run into pieces never changes the trajectory.

Sleeping (``Simulation(sleep=Sleep(...))``, compiled in only then): ``asleep[i]`` is 0 awake,
1 asleep, 2 wake requested (by a moving partner in the force pass, or a moving wall near), 3
woken at the last drift (full list: before its next force pass its row takes its partners'
newer springs, :meth:`Integration.handoff_springs`). A sleeper is neither integrated nor
gathers forces; a force pass reads every particle's sleep state as it was when the pass began.
"""

import taichi as ti

from .contact import EPSD
from .walls import wall_geometry

REBUILD, NAN, LEFT_DOMAIN = 1, 2, 4


@ti.func
def not_finite(x):
    """True if any component of the float64 vector x is NaN or ±inf (bit test: immune to fast_math)."""
    bad = False
    for a in ti.static(range(3)):
        bits = ti.bit_cast(x[a], ti.u64)
        if (bits & ti.u64(0x7FF0000000000000)) == ti.u64(0x7FF0000000000000):
            bad = True
    return bad


class Integration:
    """Mixed into :class:`~taichi_dem.engine.Engine`: :meth:`integrate` (one kick and drift of
    every particle), :meth:`advance` (one particle's, also called inside the fused paths'
    force passes) and the sleeping rules."""

    @ti.kernel
    def integrate(self, n: ti.i32, kick: ti.f64, dt: ti.f64, t: ti.f64) -> ti.i32:
        """Kick (v += kick·a), drift (x += dt·v), wrap periodic axes; returns REBUILD/NAN/LEFT bits."""
        self.bad_particle[None] = n
        code = 0
        max_d2 = 0.0
        for i in range(n):
            c, d2 = self.advance(i, kick, dt, t)
            if c != 0:
                ti.atomic_or(code, c)
            ti.atomic_max(max_d2, d2)
        if max_d2 > 0.25 * self.skin * self.skin:
            code |= REBUILD
        return code

    @ti.func
    def advance(self, i, kick, dt, t):
        """One particle's kick and drift (see :meth:`integrate`). Returns (NAN/LEFT bits, squared
        displacement since the last list build; 0 for a sleeper)."""
        g = ti.Vector(self.gravity, dt=self.real)
        k = ti.cast(kick, self.real)
        code = 0
        d2 = 0.0
        moving = True
        if ti.static(self.sleep):
            if self.asleep[i] == 3:  # woken at the last drift, its springs handed over since
                self.asleep[i] = 0
            if self.asleep[i] != 0 and self.wakes(i, t):
                self.asleep[i] = 2
            if self.asleep[i] == 2:  # woken: integrate from rest, springs as they are
                self.asleep[i] = 0
                if ti.static(not self.half):  # its own copies of the pair springs froze meanwhile
                    self.asleep[i] = 3
                self.calm[i] = 0
            if self.asleep[i] == 1:
                if ti.static(self.half):
                    self.f[i] = ti.Vector.zero(self.real, 3)
                    self.t[i] = ti.Vector.zero(self.real, 3)
                moving = False
        if moving:
            a = self.f[i] / self.mass[i] + g
            v = self.v[i] + k * a
            w = self.w[i] + k * self.inv_inertia[i] * self.t[i]
            if ti.static(self.half):  # the force pass accumulates into f: start from zero
                self.f[i] = ti.Vector.zero(self.real, 3)
                self.t[i] = ti.Vector.zero(self.real, 3)
            if ti.static(self.sleep):
                v, w = self.maybe_sleep(i, v, w, t)
            self.v[i] = v
            self.vp[i] = v + ti.cast(0.5 * dt, self.real) * a
            self.w[i] = w
            x = self.x[i] + dt * ti.cast(v, ti.f64)
            xr = self.x_ref[i]
            wrapped = False
            for c in ti.static(range(3)):
                if ti.static(self.periodic[c]):
                    if x[c] < self.lo[c]:
                        x[c] += self.L[c]
                        xr[c] += self.L[c]
                        wrapped = True
                    elif x[c] >= self.hi[c]:
                        x[c] -= self.L[c]
                        xr[c] -= self.L[c]
                        wrapped = True
            self.x[i] = x
            if wrapped:
                self.x_ref[i] = xr
            if not_finite(x):
                code = NAN
                ti.atomic_min(self.bad_particle[None], i)
            else:
                for c in ti.static(range(3)):
                    if ti.static(not self.periodic[c]):
                        if x[c] < self.lo[c] or x[c] > self.hi[c]:
                            code = LEFT_DOMAIN
                            ti.atomic_min(self.bad_particle[None], i)
                d2 = (x - xr).norm_sqr()
        return code, d2

    # ------------------------------------------------------------------ sleeping
    @ti.func
    def near_moving_wall(self, i, t):
        near = False
        for w in ti.static(range(self.n_walls)):
            if ti.static(self.wall_moving[w]):
                h, nw, vs, ws = wall_geometry(self.wall_kinds[w], self.w_origin[w], self.w_axis[w],
                                              self.w_radius[w], self.w_vel[w], self.w_omega[w],
                                              self.x[i], t)
                if h - ti.cast(self.radius[i], ti.f64) < self.wake_distance:
                    near = True
        return near

    @ti.func
    def wakes(self, i, t):
        return self.asleep[i] == 2 or self.near_moving_wall(i, t)

    @ti.func
    def maybe_sleep(self, i, v, w, t):
        """Count calm steps (|v| and |ω| r below the sleep speed, no moving wall near); after
        ``calm_steps`` of them the particle sleeps: it is neither integrated nor gathers forces."""
        if v.norm() < self.v_sleep and w.norm() * self.radius[i] < self.v_sleep and not self.near_moving_wall(i, t):
            self.calm[i] += 1
            if self.calm[i] >= self.calm_steps:
                self.asleep[i] = 1
                self.slept_at[i] = t
                v = ti.zero(v)
                w = ti.zero(w)
        else:
            self.calm[i] = 0
        return v, w

    @ti.func
    def handoff_springs(self, i):
        """Full list, particle i woken at the last drift: its copies of the pair springs froze when
        it fell asleep, while a partner awake since kept advancing its own copy. Where the
        partner's copy is newer (the partner was awake in the last force pass, or fell asleep
        later; a tie goes to the lower index) i takes it, seen from i (negated), so both copies
        of each pair agree again and a pair's spring evolves whenever one of the two is awake,
        as in the half lists, which keep one copy. Race-free in a parallel loop: of two woken
        partners exactly one takes the other's copy, and nothing else is written. Wall springs
        stay as they froze (a sleeper is at rest; a moving wall near it wakes it)."""
        if self.asleep[i] == 3:
            t_i = self.slept_at[i]
            for k in range(self.nl.count[i]):
                j = self.nl.nb[i, k]
                t_j = self.slept_at[j]
                if self.asleep[j] == 0 or t_j > t_i or (t_j == t_i and j < i):
                    for q in range(self.nl.count[j]):
                        if self.nl.nb[j, q] == i:
                            self.xi[i, k] = -self.xi[j, q]
                            if ti.static(self.rolling == EPSD):
                                self.mr[i, k] = -self.mr[j, q]
                            break

    @ti.kernel
    def n_asleep(self, n: ti.i32) -> ti.i32:
        c = 0
        if ti.static(self.sleep):
            for i in range(n):
                if self.asleep[i] == 1:
                    c += 1
        return c
