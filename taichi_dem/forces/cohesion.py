"""Non-contact forces: van der Waals (paper eq. 11-12), Coulomb (eq. 13), image charge (eq. 14).

Conventions: see :mod:`taichi_dem.forces`; every function returns a scalar magnitude along n
(n points from particle i to its partner): positive = attraction (force on i along +n).

* van der Waals, Hamaker smooth spheres: F = A/(12 Z²) · d_i d_j/(d_i + d_j) = A R*/(6 Z²)
  (eq. 11; eq. 12 is the same with R* = R_i for a wall), multiplied by ``scale`` (an
  asperity/roughness reduction factor, 1 = the paper's smooth spheres). Z is the surface gap
  clamped below at Z0 (``vdw_min_separation``): while two surfaces overlap the force stays at
  its Z0 value, F0 = A R*/(6 Z0²). Zero beyond ``cutoff`` (a gap).
* Coulomb: F = -q_i q_j / (4π ε0 r²) (like charges repel), with r clamped below at r_i + r_j so
  that overlapping or coincident particles give a finite force (coincident: no direction, zero).
* Image charge above a conducting wall: F = q² / (4π ε0 (2h)²) towards the wall, h the distance
  from the particle centre to the surface (eq. 14 with Z0 + s = h), clamped below at R_i.
* Near part of the long-range Coulomb sum (:mod:`taichi_dem.longrange`): eq. 13 minus its smooth
  Ewald part, k q_i q_j (erf(αr)/r² - 2α/√π exp(-α²r²)/r), which the host's mesh carries.
"""
import taichi as ti

from . import typed

K_COULOMB = 8.9875517923e9  # 1/(4π ε0), N m² C⁻²


@ti.func
def vdw_force(hamaker, r_eff, gap, z0, cutoff, scale):
    f = typed(0.0, hamaker)
    if gap < typed(cutoff, hamaker):
        z = ti.max(gap, typed(z0, hamaker))
        f = typed(scale, hamaker) * hamaker * r_eff / (typed(6.0, hamaker) * z * z)
    return f


@ti.func
def coulomb_force(qq, dist, r_sum):
    r = ti.max(dist, r_sum)
    return -typed(K_COULOMB, qq) * qq / (r * r)


@ti.func
def erfc(x):
    """Complementary error function, x >= 0: a Chebyshev fit, fractional error < 1.2e-7
    (Press et al., Numerical Recipes, section 6.2)."""
    t = typed(1.0, x) / (typed(1.0, x) + typed(0.5, x) * x)
    p = typed(0.17087277, x)
    for c in ti.static((-0.82215223, 1.48851587, -1.13520398, 0.27886807, -0.18628806, 0.09678418,
                        0.37409196, 1.00002368)):
        p = typed(c, x) + t * p
    return t * ti.exp(-x * x + typed(-1.26551223, x) + t * p)


@ti.func
def coulomb_near(qq, dist, r_sum, alpha):
    """Eq. 13 (clamped as :func:`coulomb_force`) minus the smooth part the long-range mesh carries."""
    x = alpha * dist
    smooth = ((typed(1.0, qq) - erfc(x)) / (dist * dist)
              - typed(1.1283791670955126, qq) * alpha * ti.exp(-x * x) / dist)  # 2/sqrt(pi)
    return coulomb_force(qq, dist, r_sum) + typed(K_COULOMB, qq) * qq * smooth


@ti.func
def image_force(q, h, radius):
    s = typed(2.0, q) * ti.max(h, radius)
    return typed(K_COULOMB, q) * q * q / (s * s)
