"""Long-range Coulomb forces of a layer periodic in x and y (taichi_dem.longrange, taichi_dem.coulomb_near):
Gauss's law for charged sheets over a grounded platform, the direct sum over periodic copies, the device's
near part against the host's, and what the Simulation holds between refreshes."""
import math

import numpy as np
import pytest

from taichi_dem.longrange import K_COULOMB, SlabEwald, slab_forces

R = 20e-6  # sphere radius (m)
Q = 1e-14  # charge (C)


def _lattice(nx, a, z, shift=0.0):
    xy = np.array([(i * a + a / 2 + shift, j * a + a / 2 + shift) for i in range(nx) for j in range(nx)])
    return np.column_stack([xy, np.full(len(xy), z)])


def _cloud(n, L, z_top, seed, gap=4e-6):
    """n spheres of radius R placed without overlap in [0, L)^2 x [R, z_top] (periodic in x and y)."""
    rng = np.random.default_rng(seed)
    pts = []
    while len(pts) < n:
        p = np.array([rng.uniform(0, L), rng.uniform(0, L), rng.uniform(R, z_top)])
        if all(np.linalg.norm(np.r_[(p[:2] - o[:2] + L / 2) % L - L / 2, p[2] - o[2]]) > 2 * R + gap for o in pts):
            pts.append(p)
    return np.array(pts)


def _direct(pos, q, L, floor=None, copies=24):
    """Eq. 13 between every charge (and, over a grounded floor, every image) and every lateral copy within
    ``copies`` box lengths (a neutral system: the copies' sum converges)."""
    src, qs = pos, q
    if floor is not None:
        src = np.vstack([pos, pos * (1, 1, -1) + (0, 0, 2 * floor)])
        qs = np.concatenate([q, -q])
    shifts = np.array([(a * L, b * L, 0.0) for a in range(-copies, copies + 1) for b in range(-copies, copies + 1)
                       if a * a + b * b <= copies * copies])
    f = np.zeros_like(pos)
    for i in range(len(pos)):
        d = (src[None] + shifts[:, None]) - pos[i]
        dist = np.linalg.norm(d, axis=2)
        with np.errstate(divide="ignore", invalid="ignore"):
            mag = np.where(dist > 0, -K_COULOMB * q[i] * qs[None] / np.maximum(dist, 2 * R) ** 3, 0.0)
        f[i] = np.einsum("sm,smc->c", mag, np.nan_to_num(d))
    return f


@pytest.mark.parametrize("grounded", [True, False])
def test_charged_sheets_feel_gauss_field(grounded):
    """Two like-charged square lattices (sigma = Q / a^2) at z1 < z2. An infinite sheet's field is 2 pi k sigma
    on either side. Over a grounded platform each layer has an image sheet -sigma below it: the lower layer
    feels -6 pi k sigma Q (pushed down by the upper one and pulled by both images), the upper -2 pi k sigma Q;
    without the platform -2 pi k sigma Q and +2 pi k sigma Q. A lattice's own lateral field is zero."""
    a, nx = 100e-6, 8
    L = nx * a
    pos = np.vstack([_lattice(nx, a, 300e-6), _lattice(nx, a, 500e-6, shift=a / 2)])
    n1 = nx * nx
    q = np.full(len(pos), Q)
    f = slab_forces(pos, q, np.full(len(pos), R), (0, 0, 0), (L, L, 2e-3), floor=0.0 if grounded else None,
                    **SlabEwald().parameters(2 * R))
    e = 2 * math.pi * K_COULOMB * (Q / a**2) * Q
    want = (-3 * e, -e) if grounded else (-e, e)
    for layer, w in zip((slice(0, n1), slice(n1, None)), want):
        np.testing.assert_allclose(f[layer, 2], w, rtol=1e-3)
        assert np.abs(f[layer, :2]).max() < 1e-3 * abs(w)  # the mesh's error


@pytest.mark.parametrize("grounded", [True, False])
def test_slab_sum_matches_the_direct_sum_over_periodic_copies(grounded):
    """Random-sign charges (a neutral set) in a periodic box: the split sum with the default settings against
    eq. 13 summed directly over the lateral copies within 24 box lengths (the copies out to 48 change each
    charge's force by 0.3 % of the mean). The default settings are 1.1 % off (mean error over the mean
    force); the target is 2 %. Without a platform the total force vanishes (Newton's third law)."""
    L = 0.4e-3
    pos = _cloud(40, L, 0.25e-3, seed=3)
    q = Q * np.array([1.0, -1.0] * 20)
    par = SlabEwald().parameters(2 * R)
    par["cutoff"] = min(par["cutoff"], 0.49 * L)
    f = slab_forces(pos, q, np.full(len(pos), R), (0, 0, 0), (L, L, 1e-3), floor=0.0 if grounded else None, **par)
    ref = _direct(pos, q, L, floor=0.0 if grounded else None)
    err = np.linalg.norm(f - ref, axis=1).mean() / np.linalg.norm(ref, axis=1).mean()
    assert err < 0.02
    if not grounded:
        assert np.linalg.norm(f.sum(axis=0)) < 1e-3 * np.linalg.norm(f, axis=1).sum()


def _bed_sim(table1, pos, q, pair_list="auto", precision="f64", long_range=None, conducting=True, **kw):
    import taichi_dem as td
    from taichi_dem.materials import table1_model

    powder, steel, model = table1_model(cohesion=False, long_range=long_range or SlabEwald())
    L = 0.4e-3
    sim = td.Simulation(td.Box((0, 0, 0), (L, L, 0.6e-3), (True, True, False)), model, pair_list=pair_list,
                        precision=precision, backup_interval=0, **kw)
    sim.add_wall(td.Plane((0, 0, 0), (0, 0, 1), steel, conducting=conducting))
    sim.add_particles(pos, R, powder, charge=q)
    return sim


@pytest.mark.parametrize("pair_list,precision,grounded", [("slabs", "f64", True), ("full", "f64", False),
                                                          ("half", "f64", True), ("slabs", "f32", False)])
def test_device_forces_are_the_host_sum(ti_cpu, table1, pair_list, precision, grounded):
    """The Simulation's force at step 0 on spheres 4 um apart or more (no contact, no cohesion: the
    Coulomb force alone) is the host's slab_forces: the near part summed on the device over the far list
    (each pair once in the slab and half lists, twice in the full list), the far part from the host."""
    L = 0.4e-3
    pos = _cloud(60, L, 0.3e-3, seed=5)
    q = Q * np.random.default_rng(1).choice([-1.0, 1.0], len(pos))
    sim = _bed_sim(table1, pos, q, pair_list, precision, conducting=grounded)
    sim.run(steps=0)
    fq = sim.state()["force"]
    par = SlabEwald().parameters(2 * R)
    ref = slab_forces(pos, q, np.full(len(pos), R), (0, 0, 0), (L, L, 0.6e-3), floor=0.0 if grounded else None,
                      **par)
    tol = 1e-7 if precision == "f64" else 2e-4  # the device's erfc: fractional error < 1.2e-7
    assert np.abs(fq - ref).max() < tol * np.abs(ref).max()


def test_forces_are_held_between_refreshes_and_resume_bit_equal(ti_cpu, table1, tmp_path):
    """With refresh_steps = 7 the held force changes only at steps 7, 14, ... (or at a list build); a run
    resumed from a checkpoint between two refreshes gives the same bits as the run that went on."""
    L = 0.4e-3
    pos = _cloud(60, L, 0.3e-3, seed=7)
    q = Q * np.random.default_rng(2).choice([-1.0, 1.0], len(pos))
    lr = SlabEwald(refresh_steps=7)
    sim = _bed_sim(table1, pos, q, long_range=lr)
    sim.run(steps=1)
    held = [sim._far_force.copy()]
    for _ in range(12):
        sim.run(steps=1)
        held.append(sim._far_force.copy())
    builds = sim.n_rebuilds
    changed = [k + 2 for k in range(12) if not np.array_equal(held[k], held[k + 1])]  # the steps it changed at
    assert 7 in changed and (builds > 1 or changed == [7])
    ck = sim.checkpoint()
    sim.run(steps=20)
    other = _bed_sim(table1, pos, q, long_range=lr)
    other.restore(ck)
    other.run(steps=20)
    a, b = sim.state(), other.state()
    np.testing.assert_array_equal(a["position"], b["position"])
    np.testing.assert_array_equal(a["force"], b["force"])


def test_long_range_is_compiled_out_without_charges(ti_cpu, table1):
    sim = _bed_sim(table1, _cloud(20, 0.4e-3, 0.3e-3, seed=1), 0.0)
    sim.run(steps=1)
    assert not sim._engine.sw.far_field and not hasattr(sim._engine.st, "f_q")


def test_bad_settings_and_geometry_are_refused(ti_cpu, table1):
    import taichi_dem as td
    from taichi_dem.materials import table1_model

    with pytest.raises(ValueError, match=r"mesh must be in \[0.1, 2\], got 5"):
        SlabEwald(mesh=5)
    with pytest.raises(ValueError, match="refresh_steps"):
        SlabEwald(refresh_steps=0)
    powder, steel, model = table1_model(cohesion=False, long_range=SlabEwald())
    sim = td.Simulation(td.Box((0, 0, 0), (1e-3, 1e-3, 1e-3), (False, True, False)), model)
    sim.add_particles([[5e-4, 5e-4, 1e-4]], R, powder, charge=Q)
    with pytest.raises(ValueError, match="periodic in x and y"):
        sim.run(steps=1)
    with pytest.raises(ValueError, match="long_range must be None or a taichi_dem.SlabEwald"):
        table1_model(long_range="ewald")
