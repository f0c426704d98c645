"""Shared set-ups for the engine tests (SI units)."""
import math

import taichi_dem as td
from taichi_dem.materials import TABLE1_POWDER_POWDER as PP
from taichi_dem.materials import TABLE1_POWDER_WALL as PW


def model_for(powder, steel, e_pp=PP["restitution"], e_pw=PW["restitution"], mu_pp=PP["friction"],
              mu_pw=PW["friction"], mur_pp=PP["rolling_friction"], mur_pw=PW["rolling_friction"], **kw):
    """A ContactModel with Table 1's pair parameters (no cohesion) unless overridden."""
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


def ended(sim):
    """What a test reads of a Simulation that has run (its state, its contacts and steps, its engine's
    drivers and list shape), then the Simulation closed: the next one built alike runs on the same compiled
    engine, with any CPU driver (``Engine.drive``)."""
    from types import SimpleNamespace

    e = sim._engine
    nl = SimpleNamespace(**{k: getattr(e.nl, k, None) for k in ("n_slabs", "n_strips", "strip_axis",
                                                                 "strip_periodic")})
    out = SimpleNamespace(state=sim.state(), contacts=sim.contacts(), n_rebuilds=sim.n_rebuilds, step=sim.step,
                          time=sim.time, serial=e.serial(), team=e.team, cost=dict(e.path.cost), nl=nl)
    sim.close()
    return out
