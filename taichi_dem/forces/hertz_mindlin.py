"""Hertz normal force, restitution damping and the Mindlin tangential spring (paper eq. 4-10).

Conventions: see :mod:`taichi_dem.forces`. ``damp`` is the dimensionless damping factor
``-2 sqrt(5/6) β`` (≥ 0) precomputed on the host per material pair by
:func:`taichi_dem.contact.damping_factor`; with tensile clamping (the default) β is the value
that makes the *achieved* restitution equal the input one.

Coulomb limit: the tangential force is capped at μ (F_n,el + F_coh), with F_n,el the elastic
Hertz force (eq. 4, damping excluded, so the limit does not spike at impact) and F_coh the
magnitude of the cohesive (van der Waals) force pressing the surfaces together (0 without
cohesion). When the cap is reached the stored displacement is rescaled so that spring plus
damping equal the capped force (history rescaling, as in LAMMPS granular/mindlin).
"""
import taichi as ti


@ti.func
def hertz_force(e_star, r_eff, delta):
    """Elastic normal force magnitude, eq. 4: 4/3 E* sqrt(R*) δ^(3/2)."""
    return 4.0 / 3.0 * e_star * ti.sqrt(r_eff * delta) * delta


@ti.func
def hertz_stiffness(e_star, r_eff, delta):
    """Normal contact stiffness, eq. 10: S_n = 2 E* sqrt(R* δ)."""
    return 2.0 * e_star * ti.sqrt(r_eff * delta)


@ti.func
def mindlin_stiffness(g_star, r_eff, delta):
    """Tangential contact stiffness: S_t = 8 G* sqrt(R* δ)."""
    return 8.0 * g_star * ti.sqrt(r_eff * delta)


@ti.func
def damping_force(damp, stiffness, m_eff, v):
    """Damping opposing the relative velocity ``v`` (scalar or vector), eq. 5:
    -2 sqrt(5/6) β sqrt(S m*) v, with ``damp`` = -2 sqrt(5/6) β."""
    return -damp * ti.sqrt(stiffness * m_eff) * v


@ti.func
def normal_force(e_star, r_eff, m_eff, damp, delta, vn, clamp: ti.template()):
    """Total normal force magnitude (repulsive > 0), eq. 3-5, and the elastic part.

    ``vn`` > 0 when closing, so damping adds to the repulsion while loading."""
    f_el = hertz_force(e_star, r_eff, delta)
    f_n = f_el - damping_force(damp, hertz_stiffness(e_star, r_eff, delta), m_eff, vn)
    if ti.static(clamp):
        f_n = ti.max(f_n, 0.0)  # no tensile contact force from damping
    return f_n, f_el


@ti.func
def project_history(h, n):
    """Rotate a stored tangential vector into the plane normal to ``n``, keeping its length
    (one sqrt: the length ratio is taken from squared norms)."""
    h_old2 = h.norm_sqr()
    h_t = h - h.dot(n) * n
    h_new2 = h_t.norm_sqr()
    if h_new2 > 0.0:
        h_t *= ti.sqrt(h_old2 / h_new2)
    return h_t


@ti.func
def mindlin_tangential(xi, n, vt, dt, g_star, r_eff, m_eff, damp, delta, mu, f_limit):
    """Mindlin spring with history and Coulomb cap.

    ``xi``: stored tangential displacement (m); ``vt``: tangential slip velocity of i
    relative to j at the contact point. Returns (force on i, updated xi)."""
    s_t = mindlin_stiffness(g_star, r_eff, delta)
    xi = project_history(xi, n) + vt * dt
    f_damp = damping_force(damp, s_t, m_eff, vt)
    f_t = -s_t * xi + f_damp
    cap = mu * f_limit
    f_mag2 = f_t.norm_sqr()
    if f_mag2 > cap * cap:  # sliding (squared norms: the sqrt only when it slides)
        f_t *= cap / ti.sqrt(f_mag2)
        xi = -(f_t - f_damp) / s_t  # history rescaled to the sliding force
    return f_t, xi
