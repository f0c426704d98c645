"""The integrator: kick, drift and sleeping of the particles, on a :class:`~taichi_dem.state.DeviceState`.

Velocity Verlet in its kick-drift (leapfrog) form. After a force evaluation at t
the velocity is kicked by a full dt (a half dt on the very first step) and the position
drifted; forces are then evaluated once, so the contact history is advanced exactly once per
step with the half-step velocity, i.e. by the displacement the positions really made (the
"synchronised" scheme of LAMMPS); the normal dashpot uses the predicted full-step velocity
``vp``. The device always holds half-step velocities: ``Simulation.state()`` adds the closing
half kick on the host, so splitting a run into pieces never changes the trajectory. SI units;
positions float64, velocities in the engine's ``real``.

Each drift reports (:mod:`taichi_dem.status`) NAN for a non-finite position and LEFT_DOMAIN for a
particle beyond a closed side (the lowest such slot goes to ``bad_particle``), and the largest
squared displacement since the last list build, from which the step body sets REBUILD
(more than half the skin).

Sleeping (``Simulation(sleep=Sleep(...))``, compiled in only then): ``asleep[i]`` is 0 awake,
1 asleep, 2 wake requested (by a moving partner in the force pass, or a moving wall near), 3
woken at the last drift (full list: before its next force pass its row takes its partners'
newer springs, :meth:`Integrator.handoff_springs`). A sleeper is neither integrated nor
gathers forces; a force pass reads every particle's sleep state as it was when the pass began.
"""

import taichi as ti

from .contact import EPSD
from .state import DeviceState, Params, Switches
from .status import LEFT_DOMAIN, NAN, REBUILD  # noqa: F401  (REBUILD: read here by older callers)
from .walls import wall_geometry


@ti.func
def not_finite(x):
    """True if any component of the float64 vector x is NaN or ±inf (bit test: immune to fast_math)."""
    bad = False
    for a in ti.static(range(3)):
        bits = ti.bit_cast(x[a], ti.u64)
        if (bits & ti.u64(0x7FF0000000000000)) == ti.u64(0x7FF0000000000000):
            bad = True
    return bad


@ti.data_oriented
class Integrator:
    """Kick and drift (:meth:`advance`, :meth:`drift`) and the sleeping rules, on the state ``st``
    with the parameters ``pr`` under the switches ``sw``."""

    def __init__(self, st: DeviceState, pr: Params, sw: Switches):
        self.st, self.pr, self.sw = st, pr, sw

    @ti.func
    def drift(self, p_lo, p_hi, by_place: ti.template(), kick, dt, t):
        """Kick (v += kick·a), drift (x += dt·v) and wrap the particles at [p_lo, p_hi): slots,
        or with ``by_place`` places of the slab order. Returns (NAN/LEFT_DOMAIN bits, largest
        squared displacement since the last list build). At a kernel's top level this is one
        parallel loop (its sums are reductions), inside a worker a serial one."""
        code = 0
        max_d2 = 0.0
        for p in range(p_lo, p_hi):
            i = p
            if ti.static(by_place):
                i = self.st.nl.slab_ids[p]
            c, d2 = self.advance(i, kick, dt, t)
            if c != 0:
                ti.atomic_or(code, c)
            ti.atomic_max(max_d2, d2)
        return code, max_d2

    @ti.func
    def past_skin(self, max_d2):
        """Has some particle moved more than half the skin since the last build (REBUILD)?"""
        return max_d2 > 0.25 * self.pr.skin * self.pr.skin

    @ti.func
    def advance(self, i, kick, dt, t):
        """One particle's kick and drift (see :meth:`drift`). Returns (NAN/LEFT bits, squared
        displacement since the last list build; 0 for a sleeper)."""
        g = ti.Vector(self.pr.gravity, dt=self.sw.real)
        k = ti.cast(kick, self.sw.real)
        code = 0
        d2 = 0.0
        moving = True
        if ti.static(self.sw.sleep):
            if self.st.asleep[i] == 3:  # woken at the last drift, its springs handed over since
                self.st.asleep[i] = 0
            if self.st.asleep[i] != 0 and self.wakes(i, t):
                self.st.asleep[i] = 2
            if self.st.asleep[i] == 2:  # woken: integrate from rest, springs as they are
                self.st.asleep[i] = 0
                self.st.calm[i] = 0
                if ti.static(self.st.nl.awake_counts):
                    self.st.nl.mark(i, 1)
                if ti.static(self.sw.half):  # its force of the last pass is partial (sleepers skip
                    moving = False  # their walls and sleeping partners): at rest until a full one
                else:  # its own copies of the pair springs froze meanwhile
                    self.st.asleep[i] = 3
            if self.st.asleep[i] == 1 or not moving:
                if ti.static(self.sw.half):
                    self.st.f[i] = ti.Vector.zero(self.sw.real, 3)
                    self.st.t[i] = ti.Vector.zero(self.sw.real, 3)
                moving = False
        if moving:
            a = self.st.f[i] / self.st.mass[i] + g
            v = self.st.v[i] + k * a
            w = self.st.w[i] + k * self.st.inv_inertia[i] * self.st.t[i]
            if ti.static(self.sw.half):  # the force pass accumulates into f: start from zero
                self.st.f[i] = ti.Vector.zero(self.sw.real, 3)
                self.st.t[i] = ti.Vector.zero(self.sw.real, 3)
            if ti.static(self.sw.sleep):
                v, w = self.maybe_sleep(i, v, w, t)
            self.st.v[i] = v
            self.st.vp[i] = v + ti.cast(0.5 * dt, self.sw.real) * a
            self.st.w[i] = w
            x = self.st.x[i] + dt * ti.cast(v, ti.f64)
            xr = self.st.x_ref[i]
            wrapped = False
            for c in ti.static(range(3)):
                if ti.static(self.sw.periodic[c]):
                    if x[c] < self.pr.lo[c]:
                        x[c] += self.pr.L[c]
                        xr[c] += self.pr.L[c]
                        wrapped = True
                    elif x[c] >= self.pr.hi[c]:
                        x[c] -= self.pr.L[c]
                        xr[c] -= self.pr.L[c]
                        wrapped = True
            self.st.x[i] = x
            if wrapped:
                self.st.x_ref[i] = xr
            if not_finite(x):
                code = NAN
                ti.atomic_min(self.st.bad_particle[None], i)
            else:
                for c in ti.static(range(3)):
                    if ti.static(not self.sw.periodic[c]):
                        if x[c] < self.pr.lo[c] or x[c] > self.pr.hi[c]:
                            code = LEFT_DOMAIN
                            ti.atomic_min(self.st.bad_particle[None], i)
                d2 = (x - xr).norm_sqr()
        return code, d2

    # ------------------------------------------------------------------ sleeping
    @ti.func
    def near_moving_wall(self, i, t):
        near = False
        for w in ti.static(range(self.sw.n_walls)):
            if ti.static(self.sw.wall_moving[w]):
                h, nw, vs, ws = wall_geometry(self.sw.wall_kinds[w], self.pr.w_origin[w], self.pr.w_axis[w],
                                              self.pr.w_radius[w], self.pr.w_vel[w], self.pr.w_omega[w],
                                              self.st.x[i], t)
                if h - ti.cast(self.st.radius[i], ti.f64) < self.pr.wake_distance:
                    near = True
        return near

    @ti.func
    def wakes(self, i, t):
        return self.st.asleep[i] == 2 or self.near_moving_wall(i, t)

    @ti.func
    def maybe_sleep(self, i, v, w, t):
        """Count calm steps (|v| and |ω| r below the sleep speed, no moving wall near); after
        ``calm_steps`` of them the particle sleeps: it is neither integrated nor gathers forces."""
        slow = v.norm() < self.pr.v_sleep and w.norm() * self.st.radius[i] < self.pr.v_sleep
        if slow and not self.near_moving_wall(i, t):
            self.st.calm[i] += 1
            if self.st.calm[i] >= self.pr.calm_steps:
                self.st.asleep[i] = 1
                self.st.slept_at[i] = t
                if ti.static(self.st.nl.awake_counts):
                    self.st.nl.mark(i, -1)
                v = ti.zero(v)
                w = ti.zero(w)
        else:
            self.st.calm[i] = 0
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
        if self.st.asleep[i] == 3:
            t_i = self.st.slept_at[i]
            for k in range(self.st.nl.count[i]):
                j = self.st.nl.nb[i, k]
                t_j = self.st.slept_at[j]
                if self.st.asleep[j] == 0 or t_j > t_i or (t_j == t_i and j < i):
                    for q in range(self.st.nl.count[j]):
                        if self.st.nl.nb[j, q] == i:
                            self.st.xi[i, k] = -self.st.xi[j, q]
                            if ti.static(self.sw.rolling == EPSD):
                                self.st.mr[i, k] = -self.st.mr[j, q]
                            break

    @ti.kernel
    def n_asleep(self, n: ti.i32) -> ti.i32:
        """How many particles sleep (0 without sleeping)."""
        c = 0
        if ti.static(self.sw.sleep):
            for i in range(n):
                if self.st.asleep[i] == 1:
                    c += 1
        return c
