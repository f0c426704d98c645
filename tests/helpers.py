"""Shared set-ups for the engine tests (SI units)."""
import math


import taichi_dem as td


def model_for(powder, steel, e_pp=0.11, e_pw=0.52, mu_pp=0.48, mu_pw=0.51, mur_pp=0.24,
              mur_pw=0.15, **kw):
    m = td.ContactModel(**kw)
    m.set_pair(powder, powder, restitution=e_pp, friction=mu_pp, rolling_friction=mur_pp)
    m.set_pair(powder, steel, restitution=e_pw, friction=mu_pw, rolling_friction=mur_pw)
    return m


def hertz_reference(e_star, r_eff, m_eff, v):
    """Elastic Hertz impact: (contact duration, maximum overlap)."""
    k = 4.0 / 3.0 * e_star * math.sqrt(r_eff)
    delta_max = (5.0 * m_eff * v * v / (4.0 * k)) ** 0.4
    t_c = 2.0 * 1.4716 * delta_max / v
    return t_c, delta_max


def settle_overlap(e_star, r, m, g=9.81):
    """Static Hertz overlap of a sphere resting on a plane under its weight."""
    return (m * g / (4.0 / 3.0 * e_star * math.sqrt(r))) ** (2.0 / 3.0)
