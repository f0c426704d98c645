"""Binary impacts against closed-form Hertz theory (Table 1 material, R = 25 µm)."""
import math

import numpy as np
import pytest

import taichi_dem as td
from taichi_dem.materials import effective_moduli

from helpers import hertz_reference, model_for

R = 25e-6


def impact(powder, steel, v, restitution, wall, precision="f64", steps_per_contact=400):
    """Head-on impact; returns (duration, max overlap, restitution achieved, e_star, r_eff, m_eff)."""
    model = model_for(powder, steel, e_pp=restitution, e_pw=restitution, rolling="none")
    m = powder.density * 4 / 3 * math.pi * R**3
    if wall:
        e_star, _ = effective_moduli(powder, steel)
        r_eff, m_eff = R, m
    else:
        e_star, _ = effective_moduli(powder, powder)
        r_eff, m_eff = R / 2, m / 2
    t_c, d_max = hertz_reference(e_star, r_eff, m_eff, v)
    dt = t_c / steps_per_contact
    box = td.Box(lo=(-4 * R, -4 * R, -R), hi=(4 * R, 4 * R, 8 * R))
    sim = td.Simulation(domain=box, model=model, gravity=(0, 0, 0), dt=dt, precision=precision,
                        backup_interval=0)
    gap = 0.25 * R
    if wall:
        sim.add_wall(td.Plane(point=(0, 0, 0), normal=(0, 0, 1), material=steel))
        sim.add_particles(position=[[0, 0, R + gap]], radius=R, material=powder, velocity=[[0, 0, -v]])
        vi = -v
    else:
        sim.add_particles(position=[[0, 0, 2 * R], [0, 0, 4 * R + gap]], radius=R, material=powder,
                          velocity=[[0, 0, v / 2], [0, 0, -v / 2]])
        vi = -v
    sim.run(steps=int(gap / v / dt) - 5)
    overlaps, forces = [], []

    def rec(s):
        st = s.state()
        z = st["position"][:, 2]
        overlaps.append(R - z[0] if wall else 2 * R - (z[1] - z[0]))
        forces.append(np.abs(st["force"][0, 2]))

    sim.run(steps=3 * steps_per_contact, callback=rec, callback_interval=1)
    st = sim.state()
    vz = st["velocity"][:, 2]
    v_out = vz[0] if wall else vz[1] - vz[0]
    in_contact = np.array(overlaps) > 0
    duration = in_contact.sum() * dt
    return duration, max(overlaps), abs(v_out / vi), e_star, r_eff, m_eff, t_c, d_max


@pytest.mark.parametrize("wall", [False, True], ids=["sphere-sphere", "sphere-plane"])
@pytest.mark.parametrize("v", [0.1, 1.0])
def test_elastic_impact_matches_hertz(table1, wall, v):
    powder, steel = table1
    duration, d_max, e, *_, t_c, d_ref = impact(powder, steel, v, 1.0, wall)
    assert duration == pytest.approx(t_c, rel=0.01)
    assert d_max == pytest.approx(d_ref, rel=0.005)
    assert e == pytest.approx(1.0, abs=0.005)


@pytest.mark.parametrize("precision,tol", [("f64", 0.01), ("f32", 0.01)])
@pytest.mark.parametrize("v", [0.1, 0.3, 1.0])
@pytest.mark.parametrize("wall,e_in", [(False, 0.11), (True, 0.52)], ids=["pp-0.11", "pw-0.52"])
def test_achieved_restitution_equals_input(table1, wall, e_in, v, precision, tol):
    powder, steel = table1
    _, _, e, *_ = impact(powder, steel, v, e_in, wall, precision=precision, steps_per_contact=200)
    assert e == pytest.approx(e_in, rel=tol)


def test_paper_damping_without_clamp_is_eq9(table1):
    """damping='paper' uses eq. 9 verbatim (tensile damping allowed): also exact for Hertz."""
    from taichi_dem.contact import clamped_restitution, paper_beta

    assert clamped_restitution(math.sqrt(5) * abs(paper_beta(0.11))) > 0.2  # clamping changes e
    powder, steel = table1
    model = model_for(powder, steel, e_pw=0.3, rolling="none", damping="paper")
    m = powder.density * 4 / 3 * math.pi * R**3
    e_star, _ = effective_moduli(powder, steel)
    t_c, _ = hertz_reference(e_star, R, m, 0.5)
    dt = t_c / 300
    sim = td.Simulation(domain=td.Box(lo=(-2 * R, -2 * R, -R), hi=(2 * R, 2 * R, 6 * R)),
                        model=model, gravity=(0, 0, 0), dt=dt, max_neighbors=4)
    sim.add_wall(td.Plane(point=(0, 0, 0), normal=(0, 0, 1), material=steel))
    sim.add_particles(position=[[0, 0, R * 1.01]], radius=R, material=powder, velocity=[[0, 0, -0.5]])
    sim.run(steps=1200)
    assert sim.state()["velocity"][0, 2] / 0.5 == pytest.approx(0.3, rel=0.01)


def test_clamped_beta_is_kept_on_disk_exactly_as_solved(tmp_path, monkeypatch):
    """The solved β reproduces the restitution through the contact ODE; the value kept on disk is the same
    float; a second process-level lookup reads it without solving; an unreadable file is solved again."""
    from taichi_dem import contact

    monkeypatch.setenv("TAICHI_DEM_CACHE", str(tmp_path))
    solve = contact.clamped_beta.__wrapped__  # without the in-process lru_cache
    beta = solve(0.3)
    assert contact.clamped_restitution(-math.sqrt(5.0) * beta) == pytest.approx(0.3, abs=1e-9)
    path = tmp_path / contact._BETA_FILE
    assert contact._read_beta_cache(path) == {"0.3": beta}
    calls = []
    monkeypatch.setattr(contact, "clamped_restitution", lambda g: calls.append(g) or 0.0)
    assert solve(0.3) == beta and calls == []  # read, not solved
    path.write_text("{not json")
    with pytest.raises(ValueError):  # solved again (here with the stub ODE, which brackets nothing)
        solve(0.3)
