"""The near part of the long-range Coulomb sum, on the device (:mod:`taichi_dem.longrange`'s split).

At each refresh of the long-range forces, :meth:`NearCoulomb.evaluate` sets every particle's held
Coulomb force ``f_q`` (N) to the host's far part (``f_far``: the mesh and the charged sheets) plus, over
the far list (pairs closer than the near cutoff + skin at the last list build), eq. 13 minus its smooth
part (:func:`~taichi_dem.forces.cohesion.coulomb_near`); with a grounded platform at z = ``floor`` also
each partner's image -q_j at 2 floor - z_j and the particle's own image (eq. 14's clamp, 2 max(h, r_i)).
The contact pass adds ``f_q`` in every step until the next refresh. With a list that holds each pair
once (slabs, half) a row adds to its partners too, so the rows run on one thread, in row order; with
the full list each row writes only its own particle and the rows run in parallel (a GPU's default).
Either way the sums are the same bits on every driver and thread count.
"""
import taichi as ti

from .forces.cohesion import coulomb_near


@ti.data_oriented
class NearCoulomb:
    def __init__(self, st, sw):
        self.st, self.sw = st, sw

    @ti.func
    def pair(self, qq, d, r_sum, alpha, cutoff):
        """Force on the particle whose partner (charge product qq) lies at d; zero beyond the cutoff."""
        f = ti.Vector.zero(self.sw.real, 3)
        dist = d.norm()
        if dist < cutoff and dist > 0.0:
            f = coulomb_near(qq, dist, r_sum, alpha) * (d / dist)  # along n: positive attracts
        return f

    @ti.kernel
    def evaluate(self, n: ti.i32, alpha: ti.f64, cutoff: ti.f64, floor: ti.f64, grounded: ti.i32):
        ti.loop_config(serialize=True)
        for i in range(n):
            self.st.f_q[i] = self.st.f_far[i]
        ti.loop_config(serialize=self.sw.half)
        for i in range(n):
            a = ti.cast(alpha, self.sw.real)
            c = ti.cast(cutoff, self.sw.real)
            qi = self.st.charge[i]
            ri = self.st.radius[i]
            zi = self.st.x[i][2] - floor
            for k in range(self.st.nl.count_far[i]):
                j = self.st.nl.nb_far[i, k]
                d = ti.cast(self.st.nl.min_image(self.st.x[j] - self.st.x[i]), self.sw.real)
                qq = qi * self.st.charge[j]
                rs = ri + self.st.radius[j]
                f = self.pair(qq, d, rs, a, c)
                if ti.static(self.sw.half):
                    self.st.f_q[j] -= f
                zj = self.st.x[j][2] - floor
                if grounded and zi + zj < cutoff:  # j's image (-q_j, below the platform) on i, and i's on j
                    dz = ti.cast(-(zi + zj), self.sw.real)
                    f += self.pair(-qq, ti.Vector([d[0], d[1], dz]), rs, a, c)
                    if ti.static(self.sw.half):
                        self.st.f_q[j] += self.pair(-qq, ti.Vector([-d[0], -d[1], dz]), rs, a, c)
                self.st.f_q[i] += f
            if grounded and 2.0 * zi < cutoff:  # its own image, at 2 h below it
                h = ti.cast(zi, self.sw.real)
                self.st.f_q[i] += self.pair(-qi * qi, ti.Vector([0.0, 0.0, -2.0 * h], self.sw.real), 2.0 * ri, a, c)
