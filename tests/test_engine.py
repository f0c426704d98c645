"""Engine invariants: conservation, neighbour search, determinism, input validation, failures."""
import math
import os
import warnings

import numpy as np
import pytest
import taichi as ti

import taichi_dem as td
from taichi_dem.errors import SimulationError

from helpers import ended, model_for, settle_overlap

R = 25e-6


def dense_cloud(powder, steel, precision, n=400, seed=1, rolling="constant_torque"):
    """Fully periodic, overlapping cloud with random velocities and spins, no gravity."""
    rng = np.random.default_rng(seed)
    L = 2 * R * (n / 0.5) ** (1 / 3)  # solid fraction ~ 0.5 of monodisperse spheres of r = R
    model = model_for(powder, steel, rolling=rolling)
    sim = td.Simulation(domain=td.Box(lo=(0, 0, 0), hi=(L, L, L), periodic=(True, True, True)),
                        model=model, gravity=(0, 0, 0), precision=precision, backup_interval=0,
                        radius_range=(0.8 * R, 1.2 * R))  # clouds of one n share a compiled engine
    sim.add_particles(position=rng.uniform(0, L, (n, 3)), radius=rng.uniform(0.8, 1.2, n) * R,
                      material=powder, velocity=rng.normal(0, 0.05, (n, 3)),
                      angular_velocity=rng.normal(0, 500, (n, 3)))
    return sim


# f32: 400 steps, each velocity update rounded at 6e-8 relative: 400 x 6e-8 = 2.4e-5 (1.1e-5 measured)
@pytest.mark.parametrize("precision,tol", [("f64", 1e-13), ("f32", 2.4e-5)])
def test_momentum_conserved_in_dense_periodic_cloud(table1, precision, tol):
    powder, steel = table1
    sim = dense_cloud(powder, steel, precision)
    s0 = sim.state()
    p0 = (s0["mass"][:, None] * s0["velocity"]).sum(0)
    scale = (s0["mass"][:, None] * np.abs(s0["velocity"])).sum(0)
    sim.run(steps=400)
    s1 = sim.state()
    assert sim.contacts() > 100  # the cloud really is dense
    p1 = (s1["mass"][:, None] * s1["velocity"]).sum(0)
    assert np.all(np.abs(p1 - p0) <= tol * scale)
    # pair forces cancel: the interaction forces sum to zero
    f = s1["force"]
    assert np.abs(f.sum(0)).max() <= tol * np.abs(f).sum(0).max()


@pytest.mark.parametrize("pair_list", ["full", "colored"])
def test_neighbour_list_matches_brute_force(table1, pair_list):
    powder, steel = table1
    sim = dense_cloud(powder, steel, "f64", n=300, seed=3)
    sim.pair_list = pair_list
    sim.run(steps=1)
    e = sim._engine
    n = sim.n_particles
    rad = e.radius.to_numpy()[:n]
    L = np.array(sim.domain.size)
    cnt = e.nl.count.to_numpy()[:n]
    nb = e.nl.nb.to_numpy()[:n]
    ref_x = e.x_ref.to_numpy()[:n]  # the list was built at these positions
    d = ref_x[None, :, :] - ref_x[:, None, :]
    d -= L * np.round(d / L)
    dist = np.linalg.norm(d, axis=2)
    want = dist < rad[:, None] + rad[None, :] + e.skin
    np.fill_diagonal(want, False)
    if pair_list == "full":  # each pair in both rows
        for i in range(n):
            got = set(nb[i, :cnt[i]].tolist())
            assert got == set(np.flatnonzero(want[i]).tolist()), f"particle {i}"
    else:  # half list: each pair once, in one of its two rows (slots are renumbered by reorder)
        rows = [(min(i, j), max(i, j)) for i in range(n) for j in nb[i, :cnt[i]].tolist()]
        assert len(rows) == len(set(rows)), "a pair is listed twice"
        assert set(rows) == {(i, j) for i, j in zip(*np.nonzero(np.triu(want, 1)))}


def test_fixed_seed_run_is_bit_reproducible(table1):
    powder, steel = table1
    a = dense_cloud(powder, steel, "f64", seed=5)
    b = dense_cloud(powder, steel, "f64", seed=5)
    a.run(steps=300)
    b.run(steps=300)
    sa, sb = a.state(), b.state()
    assert np.array_equal(sa["position"], sb["position"])
    assert np.array_equal(sa["angular_velocity"], sb["angular_velocity"])


def test_run_in_pieces_equals_run_at_once_after_restore(table1):
    powder, steel = table1
    a = dense_cloud(powder, steel, "f64", seed=7)
    a.run(steps=200)
    ck = a.checkpoint()
    a.run(steps=200)
    b = dense_cloud(powder, steel, "f64", seed=7)
    b.restore(ck)
    b.run(steps=200)
    assert np.array_equal(a.state()["position"], b.state()["position"])


def test_an_ended_simulation_hands_its_compiled_engine_on(table1, monkeypatch):
    """A Simulation with the same compile-time signature as one that was closed runs on its engine
    (no new compile) and gives the bits a new engine gives; anything else gets its own engine."""
    from taichi_dem import simulation

    built = []
    real_engine = simulation.Engine
    monkeypatch.setattr(simulation, "Engine", lambda *a, **k: built.append(1) or real_engine(*a, **k))
    powder, steel = table1
    a = dense_cloud(powder, steel, "f64", seed=5, n=200)
    a.run(steps=200)
    first = a.state()
    a.close()
    assert np.array_equal(a.state()["position"], first["position"])  # still readable
    with pytest.raises(ValueError, match="closed"):
        a.run(steps=1)
    b = dense_cloud(powder, steel, "f64", seed=5, n=200)
    b.run(steps=200)
    assert len(built) == 1  # b ran on a's engine
    assert np.array_equal(b.state()["position"], first["position"])
    assert np.array_equal(b.state()["angular_velocity"], first["angular_velocity"])
    st = b._engine.st
    b.close()
    fields = st.fields()
    assert len(fields) > 30 and len([f for f in fields if np.any(f.to_numpy())]) > 10  # b's state is there
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # e.g. Taichi's warning on unrolling too many fields in one kernel
        st.reset()
    assert not [f for f in fields if np.any(f.to_numpy())]  # all zero, as a new engine's
    dense_cloud(powder, steel, "f32", seed=5, n=200).run(steps=1)  # another signature: compiled anew
    assert len(built) == 2


def test_radius_range_sizes_the_lists_for_a_distribution(table1, monkeypatch):
    """Samples of one size distribution share an engine when the Simulation is told the range;
    a sphere outside it is refused, with the range in plain numbers."""
    from taichi_dem import simulation

    built = []
    real_engine = simulation.Engine
    monkeypatch.setattr(simulation, "Engine", lambda *a, **k: built.append(1) or real_engine(*a, **k))
    powder, steel = table1
    model = model_for(powder, steel)
    box = td.Box(lo=(0, 0, 0), hi=(1e-3, 1e-3, 1e-3), periodic=(True, True, False))
    for seed in (1, 2):
        rng = np.random.default_rng(seed)
        sim = td.Simulation(domain=box, model=model, radius_range=(0.8 * R, 1.2 * R), capacity=64)
        sim.add_wall(td.Plane(point=(0, 0, 0), normal=(0, 0, 1), material=steel))
        gx, gy = np.meshgrid(np.arange(6) * 1.5e-4 + 1e-4, np.arange(5) * 1.5e-4 + 1e-4)
        x = np.c_[gx.ravel(), gy.ravel(), np.full(30, 2e-4)]  # apart: each falls freely
        sim.add_particles(position=x, radius=rng.uniform(0.8, 1.2, 30) * R, material=powder)
        sim.run(steps=20)
        assert np.all(sim.state()["velocity"][:, 2] < 0)
        sim.close()
    assert len(built) == 1
    with pytest.raises(ValueError, match=r"radius_range \[2e-05, 3e-05\] m; particle 1 has 3\.5e-05"):
        sim = td.Simulation(domain=box, model=model, radius_range=(0.8 * R, 1.2 * R))
        sim.add_particles(position=[[2e-4, 2e-4, 1e-4], [4e-4, 4e-4, 1e-4]], radius=[R, 1.4 * R], material=powder)
    with pytest.raises(ValueError, match="radius_range"):
        td.Simulation(domain=box, model=model, radius_range=(2 * R, R))


@pytest.mark.parametrize("rolling", ["constant_torque", "epsd"])
def test_rolling_stop_distance_and_no_creep(table1, rolling):
    """A sphere rolling on the floor stops after 7 v0² / (10 μ_r g) and then stays put."""
    powder, steel = table1
    mu_r, g, v0 = 0.15, 9.81, 0.004
    model = model_for(powder, steel, rolling=rolling)
    from taichi_dem.materials import effective_moduli

    m = powder.density * 4 / 3 * math.pi * R**3
    e_star, _ = effective_moduli(powder, steel)
    z0 = R - settle_overlap(e_star, R, m)
    sim = td.Simulation(domain=td.Box(lo=(-1e-3, -4 * R, 0), hi=(1e-3, 4 * R, 4 * R)),
                        model=model, gravity=(0, 0, -g), backup_interval=0, max_neighbors=4)
    sim.add_wall(td.Plane(point=(0, 0, 0), normal=(0, 0, 1), material=steel))
    sim.add_particles(position=[[0, 0, z0]], radius=R, material=powder, velocity=[[v0, 0, 0]],
                      angular_velocity=[[0, v0 / R, 0]])
    t_stop = v0 / (5 / 7 * mu_r * g)
    sim.run(time=1.3 * t_stop)
    x_stop = sim.state()["position"][0, 0]
    expected = 7 * v0**2 / (10 * mu_r * g)
    assert x_stop == pytest.approx(expected, rel=0.03)
    sim.run(time=0.3 * t_stop)
    s = sim.state()
    assert abs(s["position"][0, 0] - x_stop) < 1e-3 * expected  # no creep
    assert abs(s["velocity"][0, 0]) < 1e-4 * v0


def test_bad_input_is_refused_with_the_field_named(table1):
    powder, steel = table1
    model = model_for(powder, steel)
    box = td.Box(lo=(0, 0, 0), hi=(1e-3, 1e-3, 1e-3))
    sim = td.Simulation(domain=box, model=model)
    with pytest.raises(ValueError, match="radius"):
        sim.add_particles(position=[[5e-4] * 3], radius=-1e-6, material=powder)
    with pytest.raises(ValueError, match="radius"):
        sim.add_particles(position=[[5e-4] * 3], radius=float("nan"), material=powder)
    with pytest.raises(ValueError, match="position"):
        sim.add_particles(position=[[5e-4, float("inf"), 5e-4]], radius=R, material=powder)
    with pytest.raises(ValueError, match="velocity"):
        sim.add_particles(position=[[5e-4] * 3], radius=R, material=powder, velocity=[[0, float("nan"), 0]])
    with pytest.raises(ValueError, match="outside the domain"):
        sim.add_particles(position=[[2e-3, 5e-4, 5e-4]], radius=R, material=powder)
    other = td.Material("glass", density=2500.0, shear_modulus=30e9, poisson=0.2)
    with pytest.raises(ValueError, match="unknown material"):
        sim.add_particles(position=[[5e-4] * 3], radius=R, material=other)
    m2 = td.ContactModel()
    m2.set_pair(powder, steel, restitution=0.5, friction=0.5)
    sim2 = td.Simulation(domain=box, model=m2)
    with pytest.raises(ValueError, match="no contact parameters.*PA3200.*PA3200"):
        sim2.add_particles(position=[[5e-4] * 3], radius=R, material=powder)
    with pytest.raises(ValueError, match="restitution must be in \\(0, 1\\]"):
        td.ContactModel().set_pair(powder, powder, restitution=1.5, friction=0.3)
    with pytest.raises(ValueError, match="restitution"):
        td.ContactModel().set_pair(powder, powder, restitution=0.0, friction=0.3)
    with pytest.raises(ValueError, match="friction"):
        td.ContactModel().set_pair(powder, powder, restitution=0.5, friction=-0.1)
    with pytest.raises(ValueError, match="rolling must be one of"):
        td.ContactModel(rolling="sticky")
    with pytest.raises(ValueError, match="precision"):
        td.Simulation(domain=box, model=model, precision="f16")


def test_dt_above_stability_limit_is_refused(table1):
    powder, steel = table1
    model = model_for(powder, steel)
    box = td.Box(lo=(0, 0, 0), hi=(1e-3, 1e-3, 1e-3))
    probe = td.Simulation(domain=box, model=model)
    probe.add_particles(position=[[5e-4] * 3], radius=R, material=powder)
    limit = probe.critical_dt()
    assert probe.dt == pytest.approx(0.15 * limit)
    sim = td.Simulation(domain=box, model=model, dt=1.01 * limit)
    with pytest.raises(ValueError, match="dt = .* exceeds the stability limit"):
        sim.add_particles(position=[[5e-4] * 3], radius=R, material=powder)


def test_blow_up_stops_with_step_particle_and_dump(table1, tmp_path):
    """Two spheres inserted almost on top of each other are ejected: the run stops cleanly."""
    powder, steel = table1
    model = model_for(powder, steel)
    box = td.Box(lo=(0, 0, 0), hi=(6 * R, 6 * R, 6 * R))
    sim = td.Simulation(domain=box, model=model, gravity=(0, 0, 0), failure_dir=str(tmp_path),
                        backup_interval=1)
    sim.add_particles(position=[[3 * R, 3 * R, 3 * R], [3 * R, 3 * R, 3.2 * R]], radius=R,
                      material=powder)
    with pytest.raises(SimulationError, match=r"step \d+: particle [01] left the domain") as exc:
        sim.run(steps=2000)
    assert exc.value.particle in (0, 1) and exc.value.step > 0
    last = np.load(exc.value.dump)
    assert last["position"].shape == (2, 3) and np.all(np.isfinite(last["position"]))


def test_failure_names_the_particle_by_its_index_not_its_device_slot(table1, tmp_path):
    """The device renumbers particles in cell order at list builds (reorder=True); a failure
    still names the particle as the user added it, and the dump is in the user's order."""
    powder, steel = table1
    model = model_for(powder, steel)
    box = td.Box(lo=(0, 0, 0), hi=(60 * R, 6 * R, 6 * R))
    sim = td.Simulation(domain=box, model=model, gravity=(0, 0, 0), failure_dir=str(tmp_path),
                        backup_interval=1)
    x = np.array([[(56 - 3 * k) * R, 3 * R, 3 * R] for k in range(16)])  # right to left
    sim.add_particles(position=x, radius=R, material=powder)
    sim.add_particles(position=[[4 * R, 3 * R, 3 * R], [4 * R, 3 * R, 3.2 * R]], radius=R, material=powder)
    with pytest.raises(SimulationError, match=r"step \d+: particle 1[67] left the domain") as exc:
        sim.run(steps=2000)
    assert exc.value.particle in (16, 17)
    assert not np.array_equal(sim._order(), np.arange(18))  # the slots really were renumbered
    last = np.load(exc.value.dump)
    np.testing.assert_array_equal(last["position"][:16], x)  # the resting row, in the user's order


@pytest.mark.parametrize("pair_list", ["full", "colored"])
def test_reorder_changes_nothing_but_the_device_order(table1, pair_list):
    """With and without renumbering the slots at list builds the run is the same to round-off
    (the sums run in another order), across several rebuilds: in the half lists a pair whose
    owner becomes the higher slot keeps its history (found in the partner's row, mirrored)."""
    powder, steel = table1

    def run(reorder):
        s = dense_cloud(powder, steel, "f64", seed=4, rolling="epsd")
        s.pair_list, s.reorder, s._skin_user = pair_list, reorder, 0.4e-6  # thin skin: many builds
        s.run(steps=300)
        return s

    a, b = run(False), run(True)
    assert b.n_rebuilds >= 3 and a.n_rebuilds == b.n_rebuilds
    assert not np.array_equal(b._order(), np.arange(b.n_particles))
    sa, sb = a.state(), b.state()
    np.testing.assert_array_equal(sa["radius"], sb["radius"])  # the user's order
    np.testing.assert_allclose(sa["position"], sb["position"], rtol=0, atol=1e-14)
    for k in ("force", "torque"):
        assert np.abs(sa[k] - sb[k]).max() < 1e-7 * np.abs(sa[k]).max(), k


def test_neighbour_overflow_is_reported(table1):
    powder, steel = table1
    sim = dense_cloud(powder, steel, "f64")
    sim._max_neighbors_user = 2
    with pytest.raises(SimulationError, match="neighbour-list overflow.*max_neighbors"):
        sim.run(steps=1)


def test_add_particles_after_run_grows_capacity(table1):
    powder, steel = table1
    model = model_for(powder, steel)
    box = td.Box(lo=(0, 0, 0), hi=(1e-3, 1e-3, 1e-3), periodic=(True, True, False))
    sim = td.Simulation(domain=box, model=model, capacity=2)
    sim.add_wall(td.Plane(point=(0, 0, 0), normal=(0, 0, 1), material=steel))
    sim.add_particles(position=[[2e-4, 2e-4, 1e-4]], radius=R, material=powder)
    sim.run(steps=10)
    sim.add_particles(position=[[6e-4, 6e-4, 1e-4], [4e-4, 4e-4, 1e-4], [8e-4, 8e-4, 1e-4]],
                      radius=R, material=powder)
    sim.run(steps=10)
    s = sim.state()
    assert s["position"].shape == (4, 3)
    assert np.all(s["velocity"][:, 2] < 0)  # all fall under gravity


def test_half_list_with_atomics_agrees_with_gather(table1):
    """The atomic half-list variant computes the same forces (to round-off; sums are order-dependent)."""
    powder, steel = table1
    a = dense_cloud(powder, steel, "f64", seed=11)
    b = dense_cloud(powder, steel, "f64", seed=11)
    a.pair_list = "full"
    b.pair_list = "half"
    a.run(steps=50)
    b.run(steps=50)
    sa, sb = a.state(), b.state()
    scale = np.abs(sa["force"]).max()
    assert np.abs(sa["force"] - sb["force"]).max() < 1e-9 * scale
    assert np.abs(sa["torque"] - sb["torque"]).max() < 1e-9 * np.abs(sa["torque"]).max()
    np.testing.assert_allclose(sa["position"], sb["position"], rtol=0, atol=1e-15)
    assert b._engine.nl.count.to_numpy().sum() * 2 == a._engine.nl.count.to_numpy().sum()


@pytest.mark.parametrize("rolling", ["epsd", "constant_torque"])
def test_colored_half_list_agrees_with_gather(table1, rolling):
    """The coloured half list (slabs, no atomics) computes the same forces as the gather (to
    round-off), and from a checkpoint it runs the same bits twice (deterministic, restore unchanged)."""
    powder, steel = table1

    def make(pl):
        s = dense_cloud(powder, steel, "f64", seed=11, rolling=rolling)
        s.pair_list = pl
        return s

    a, b = make("full"), make("colored")
    for s in (a, b):
        s.run(steps=50)
    assert b._engine.nl.n_slabs >= 3
    sa, sb = a.state(), b.state()
    scale = np.abs(sa["force"]).max()
    assert np.abs(sa["force"] - sb["force"]).max() < 1e-9 * scale
    assert np.abs(sa["torque"] - sb["torque"]).max() < 1e-9 * np.abs(sa["torque"]).max()
    np.testing.assert_allclose(sa["position"], sb["position"], rtol=0, atol=1e-15)
    assert abs(sb["force"].sum(axis=0)).max() < 1e-12 * scale * len(sb["force"])  # momentum
    ck = b.checkpoint()
    b.run(steps=30)
    once = b.state()
    b.restore(ck)
    b.run(steps=30)
    twice = b.state()
    for key in ("position", "velocity", "force", "torque"):
        np.testing.assert_array_equal(once[key], twice[key])


@pytest.mark.parametrize("reorder", [True, False])
def test_colored_rows_point_forward_in_the_slab_order(table1, reorder):
    """Each pair of the coloured list is in the row of the particle that comes first in the slab
    order (inside a slab: the earlier place; across slabs: the slab before, cyclically across
    the periodic seam), after every rebuild, with and without renumbering the slots; each pair
    once. The force pass drifts a particle as soon as its own and the previous slab's rows ran,
    which is only right for such rows."""
    powder, steel = table1
    s = dense_cloud(powder, steel, "f64", seed=4, rolling="epsd")
    s.pair_list, s.reorder, s._skin_user = "colored", reorder, 0.4e-6  # thin skin: many builds
    s.run(steps=300)
    e, n = s._engine, s.n_particles
    assert s.n_rebuilds >= 3 and e.nl.n_slabs >= 3 and e.nl.seam_slab == e.nl.n_slabs - 1
    assert e.backward_pairs(n) == 0
    ids = e.nl.slab_ids.to_numpy()[:n]
    place = np.empty(n, int)
    place[ids] = np.arange(n)
    slab = e.nl.slab_of.to_numpy()[:n]
    count, nb = e.nl.count.to_numpy()[:n], e.nl.nb.to_numpy()[:n]
    i = np.repeat(np.arange(n), count)
    j = nb[np.arange(nb.shape[1])[None, :] < count[:, None]]
    same = slab[i] == slab[j]
    assert np.all(place[j][same] > place[i][same])
    assert np.all(slab[j][~same] == (slab[i][~same] + 1) % e.nl.n_slabs)
    assert np.any(slab[i][~same] == e.nl.n_slabs - 1)  # the seam's pairs are there, in the last slab
    pairs = np.sort(np.stack([i, j], 1), axis=1)
    assert len(np.unique(pairs, axis=0)) == len(pairs)  # each pair once


@pytest.mark.parametrize("pair_list", ["full", "colored"])
def test_list_rows_put_the_closest_partners_first(table1, pair_list):
    """A freshly built row lists its partners by |x_j - x_i| / (r_i + r_j), closest first, so
    the pairs in contact come first (the force loop's contact test is then predictable); the
    rows hold the same pairs as the distance rule says."""
    powder, steel = table1
    s = dense_cloud(powder, steel, "f64", seed=5, rolling="epsd")
    s.pair_list = pair_list
    s.run(steps=50)
    e, n = s._engine, s.n_particles
    assert e.nl.build(n, e.x, e.radius, e.skin) == 0
    x, r = e.x.to_numpy()[:n], e.radius.to_numpy()[:n]
    count, nb = e.nl.count_new.to_numpy()[:n], e.nl.nb_new.to_numpy()[:n]
    L = np.asarray(s.domain.hi) - np.asarray(s.domain.lo)
    per = np.asarray(s.domain.periodic)
    sorted_rows = 0
    for i in range(n):
        js = nb[i, :count[i]]
        d = x[js] - x[i]
        d[:, per] -= L[per] * np.round(d[:, per] / L[per])
        q = (d**2).sum(1) / (r[i] + r[js]) ** 2
        assert np.all(np.diff(q) >= 0), (i, q)
        assert np.all(q < ((r[i] + r[js] + e.skin) / (r[i] + r[js])) ** 2)
        sorted_rows += count[i] >= 2
    assert sorted_rows > n // 4  # rows long enough for the order to mean something


@pytest.mark.threads
@pytest.mark.parametrize("cells", [2.5, 3.5])
def test_colored_list_on_two_or_three_periodic_slabs(table1, cells):
    """With 2 (or 3) slabs across a periodic axis each slab is its neighbour's neighbour on both
    sides; the partial sums must still cancel every pair force and give the same bits on the
    one-thread path as on the parallel kernels (all slabs at once)."""

    powder, steel = table1
    r_max = 1.2 * R
    L = cells * (2 * r_max + 0.2 * r_max)  # cells x the search range (2 r_max + skin)
    n = int(0.5 * L**3 / (4 / 3 * np.pi * R**3))

    def run(pair_list, cpu_serial=None, team=True):
        rng = np.random.default_rng(3)
        sim = td.Simulation(domain=td.Box(lo=(0, 0, 0), hi=(L, L, L), periodic=(True, True, True)),
                            model=model_for(powder, steel, rolling="epsd"), gravity=(0, 0, 0),
                            backup_interval=0, pair_list=pair_list, cpu_serial=cpu_serial, cpu_team=team)
        sim.add_particles(position=rng.uniform(0, L, (n, 3)), radius=rng.uniform(0.8, 1.2, n) * R,
                          material=powder, velocity=rng.normal(0, 0.05, (n, 3)),
                          angular_velocity=rng.normal(0, 500, (n, 3)))
        sim.run(steps=200)
        return ended(sim)

    a, b, c = run("colored", cpu_serial=True), run("colored", cpu_serial=False, team=False), run("full")
    assert a.nl.n_slabs == int(cells) and a.contacts > 10
    assert a.serial and not b.serial and not b.team
    sa, sb, sc = a.state, b.state, c.state
    for k in ("position", "velocity", "force", "torque"):
        np.testing.assert_array_equal(sa[k], sb[k], err_msg=k)
    scale = np.abs(sc["force"]).max()
    assert np.abs(sa["force"] - sc["force"]).max() < 1e-6 * scale  # the gather, to round-off growth
    assert abs(sa["force"].sum(axis=0)).max() < 1e-12 * scale * n  # pair forces cancel


@pytest.mark.threads
@pytest.mark.parametrize("strip_periodic", [True, False])
def test_colored_list_walks_slabs_strip_by_strip(table1, monkeypatch, strip_periodic):
    """Slabs cut into tiles along a second axis (NeighborList.n_strips > 1): the pass walks
    strip by strip and settles each tile's body and end layers as soon as every row reading
    them has run. The one-thread path, the CPU team and the all-slabs-at-once kernels must give
    the same bits, the forces must match the gather, and the pair forces cancel (without walls). Fails when a
    layer is drifted before a row of the next strip (or, periodic, of the last strip) reads it."""

    from taichi_dem import neighbor

    monkeypatch.setattr(neighbor, "STRIP_CELLS", 3)
    powder, steel = table1
    r_max = 1.2 * R
    h = 2 * r_max + 0.2 * r_max  # the search range (2 r_max + skin)
    L = np.array([10.5, 9.5, 2.5]) * h  # 10 slabs along x, 3 strips of 3 cells along y
    n = int(0.5 * L.prod() / (4 / 3 * np.pi * R**3))
    periodic = (True, strip_periodic, True)

    def run(pair_list, cpu_serial=None, team=True):
        rng = np.random.default_rng(5)
        pos = rng.uniform(0, 1, (n, 3)) * L
        if not strip_periodic:
            pos[:, 1] = rng.uniform(R, L[1] - R, n)
        sim = td.Simulation(domain=td.Box(lo=(0, 0, 0), hi=tuple(L), periodic=periodic),
                            model=model_for(powder, steel, rolling="epsd"), gravity=(0, 0, 0),
                            backup_interval=0, pair_list=pair_list, cpu_serial=cpu_serial, cpu_team=team)
        if not strip_periodic:  # walls close the strip axis (and touch the end strips' rows)
            sim.add_wall(td.Plane(point=(0, 0, 0), normal=(0, 1, 0), material=steel))
            sim.add_wall(td.Plane(point=(0, L[1], 0), normal=(0, -1, 0), material=steel))
        sim.add_particles(position=pos, radius=rng.uniform(0.8, 1.2, n) * R, material=powder,
                          velocity=rng.normal(0, 0.05, (n, 3)), angular_velocity=rng.normal(0, 500, (n, 3)))
        sim.run(steps=200)
        return ended(sim)

    a = run("colored", cpu_serial=True)
    b = run("colored", cpu_serial=False, team=False)
    c = run("colored", cpu_serial=False, team=True)
    d = run("full")
    nl = a.nl
    assert (nl.n_slabs, nl.n_strips, nl.strip_axis, nl.strip_periodic) == (10, 3, 1, strip_periodic)
    assert a.contacts > 50 and a.serial and not b.serial and not b.team and c.team and not c.serial
    sa, sb, sc, sd = a.state, b.state, c.state, d.state
    for k in ("position", "velocity", "force", "torque"):
        np.testing.assert_array_equal(sa[k], sb[k], err_msg=k)
        np.testing.assert_array_equal(sa[k], sc[k], err_msg=k)
    scale = np.abs(sd["force"]).max()
    assert np.abs(sa["force"] - sd["force"]).max() < 1e-6 * scale  # the gather, to round-off growth
    if strip_periodic:  # no walls: the pair forces cancel
        assert abs(sa["force"].sum(axis=0)).max() < 1e-12 * scale * n


@pytest.mark.threads
@pytest.mark.parametrize("pair_list", ["full", "colored"])
def test_serial_fused_steps_equal_the_parallel_kernels_bit_for_bit(table1, pair_list):
    """The one-thread driver runs many steps per launch; the slab list's rows go in the
    parallel loop's order, so the trajectory is the same bits as with the parallel kernels,
    list rebuilds and the first half kick included. So is one where PathChooser switches."""

    powder, steel = table1

    def run(cpu_serial, probe=None, team=True):
        s = dense_cloud(powder, steel, "f64", seed=5)
        s.pair_list, s.cpu_serial, s.cpu_team = pair_list, cpu_serial, team
        s.run(steps=1)
        if probe:  # a small scene always runs serially: make it time both paths, in short windows
            s._engine.path.fixed = None
            s._engine.path.PROBE, s._engine.path.HOLD = probe
        s.run(steps=399)
        return ended(s)

    a, b, c, d = run(False), run(True), run(None, probe=(7, 23)), run(False, team=False)
    assert not a.serial and b.serial
    assert a.team and not d.team  # a: the CPU team; d: one launch per parallel loop
    assert c.cost[True] is not None and c.cost[False] is not None
    assert a.n_rebuilds == b.n_rebuilds and a.n_rebuilds > 1
    assert a.step == b.step == c.step and a.time == b.time == c.time
    sa, sb, sc, sd = a.state, b.state, c.state, d.state
    for k in ("position", "velocity", "angular_velocity", "force", "torque"):
        np.testing.assert_array_equal(sa[k], sb[k], err_msg=k)
        np.testing.assert_array_equal(sa[k], sc[k], err_msg=k)
        np.testing.assert_array_equal(sa[k], sd[k], err_msg=k)


@pytest.mark.parametrize("src,dst", [("full", "colored"), ("colored", "full")])
def test_checkpoint_restores_into_the_other_kind_of_list(table1, src, dst):
    """A checkpoint keeps its contact history when restored into a Simulation with the other
    kind of list (full rows <-> half rows, history negated for the mirrored row)."""
    powder, steel = table1

    def make(pl):
        s = dense_cloud(powder, steel, "f64", seed=3, rolling="epsd")
        s.pair_list = pl
        return s

    a = make(src)
    a.run(steps=60)
    ck = a.checkpoint()
    assert np.abs(ck["xi"]).max() > 0  # there is history to carry
    b, c = make(dst), make(dst)
    b.restore(ck)
    c.restore(dict(ck, xi=np.zeros_like(ck["xi"]), mr=np.zeros_like(ck["mr"])))  # history lost
    for s in (a, b, c):
        s.run(steps=30)
    sa, sb, sc = a.state(), b.state(), c.state()
    scale = np.abs(sa["force"]).max()
    assert np.abs(sa["force"] - sb["force"]).max() < 1e-9 * scale
    assert np.abs(sa["torque"] - sb["torque"]).max() < 1e-9 * np.abs(sa["torque"]).max()
    assert np.abs(sa["torque"] - sc["torque"]).max() > 1e-3 * np.abs(sa["torque"]).max()  # the test can fail


def test_auto_pair_list_is_the_coloured_half_list_on_a_cpu(table1):
    from taichi_dem.scenes import spreading
    from taichi_dem.simulation import PAIR_LISTS

    assert spreading.PAIR_LISTS == PAIR_LISTS  # configs validate without importing Taichi
    powder, steel = table1
    sim = dense_cloud(powder, steel, "f64")
    assert sim.pair_list == "auto" and sim.pair_list_used() == "slabs"
    sim.run(steps=2)
    assert sim._engine.colored and sim._engine.half
    with pytest.raises(ValueError, match="pair_list"):
        td.Simulation(domain=td.Box(lo=(0, 0, 0), hi=(1, 1, 1)), model=model_for(powder, steel),
                      pair_list="fastest")
    for name in ("slabs", "colored"):  # "colored": the slab list's first name, still accepted
        s = td.Simulation(domain=td.Box(lo=(0, 0, 0), hi=(1, 1, 1)), model=model_for(powder, steel),
                          pair_list=name)
        assert s.pair_list_used() == "slabs"


def test_input_errors_print_plain_numbers(table1):
    """Messages name the offending value as a number, not as a numpy repr."""
    powder, steel = table1
    sim = td.Simulation(domain=td.Box(lo=(0, 0, 0), hi=(1, 1, 1)), model=model_for(powder, steel))
    with pytest.raises(ValueError) as err:
        sim.add_particles(position=np.full((2, 3), 0.5), radius=np.array([-1e-5, 1e-5]), material=powder)
    assert str(err.value).endswith("particle 0 has -1e-05") and "np." not in str(err.value)
    with pytest.raises(ValueError) as err:
        sim.add_particles(position=np.array([[0.5, np.nan, 0.5]]), radius=1e-5, material=powder)
    assert "particle 0 has [0.5, nan, 0.5]" in str(err.value)
    with pytest.raises(ValueError) as err:
        td.Simulation(domain=td.Box(lo=(0, 0, 0), hi=(1, 1, 1)), model=model_for(powder, steel),
                      skin=np.float64(-1.0))
    assert "got -1.0" in str(err.value) and "np." not in str(err.value)


@pytest.mark.threads
def test_team_barrier_timeout_stops_the_run_with_the_last_good_state(table1, tmp_path, monkeypatch):
    """A team of more workers than Taichi has threads can never meet at its first barrier: the
    spin gives up, and the run stops with a SimulationError that says what to change and
    leaves the last good state on disk (instead of hanging)."""
    from taichi_dem import drivers, engine

    threads = ti.lang.impl.current_cfg().cpu_max_num_threads
    powder, steel = table1
    monkeypatch.setattr(engine, "team_threads", lambda: threads + 1)
    monkeypatch.setattr(drivers, "TEAM_SPIN_LIMIT", 200_000)  # read by the team barrier
    sim = dense_cloud(powder, steel, "f64", seed=7)
    sim.cpu_serial, sim.backup_interval, sim.failure_dir = False, 10, str(tmp_path)
    with pytest.raises(td.SimulationError, match="cpu_team=False") as err:
        sim.run(steps=50)
    assert err.value.dump is not None and os.path.exists(err.value.dump)
    assert np.load(err.value.dump)["position"].shape == (400, 3)


def test_path_chooser_keeps_the_faster_path_and_ignores_compile_time():
    from taichi_dem.paths import PathChooser

    p = PathChooser()
    p.PROBE, p.HOLD = 3, 10
    p.left = p.PROBE
    cost = {True: 2.0, False: 1.0}  # the parallel path is faster
    seq = []
    for k in range(40):
        c = p.serial
        seq.append("s" if c else "p")
        compile_time = 50.0 if k in (0, 4) else 0.0  # each path's first launch
        p.record(1, cost[c] + compile_time)
    assert "".join(seq) == "ssss" + "pppp" + "p" * 10 + "sss" + "p" * 10 + "sss" + "p" * 6
    assert p.cost == cost
    big = PathChooser(n=1_000_000)  # probes of ~2e6 particle-steps, at least 20 steps
    assert (big.PROBE, big.HOLD, big.budget()) == (20, 2000, 1)  # first launch: one untimed step
    assert PathChooser(n=10_000).PROBE == 200
    fixed = PathChooser(fixed=True)
    fixed.record(5, 1.0)
    assert fixed.serial and fixed.cost[True] is None


def test_path_chooser_is_not_misled_by_one_slow_chunk():
    """One interrupted stretch of a probe (here 20 s lost in one of the parallel path's eight
    chunks) must not make the faster path look slower: a probe counts its fastest chunk."""
    from taichi_dem.paths import PathChooser

    p = PathChooser()
    p.PROBE, p.HOLD = 16, 80
    p.left = p.PROBE
    cost = {True: 2.0, False: 1.0}
    chunks = {True: 0, False: 0}
    while p.phase == "probe":
        c = p.serial
        steps = p.budget()
        assert steps <= p.chunk == 2
        spike = 20.0 if (not c and chunks[c] == 2) else 0.0  # the 2nd timed chunk of the parallel path
        chunks[c] += 1
        p.record(steps, steps * cost[c] + spike)
    assert p.phase == "hold" and not p.serial and p.cost == cost


def test_path_chooser_leaves_a_hold_that_runs_slower_than_the_other_path():
    """A hold whose fastest chunk so far is slower than the other path's last probe (the probe
    was misread, or the scene changed) ends at once, and the other path is timed again."""
    from taichi_dem.paths import PathChooser

    p = PathChooser()
    p.PROBE, p.HOLD = 16, 160
    p.left = p.PROBE
    cost = {True: 1.0, False: 3.0}  # one thread looks faster while probed ...
    while p.phase == "probe":
        steps = p.budget()
        p.record(steps, steps * cost[p.serial])
    assert p.phase == "hold" and p.serial
    cost[True] = 4.0  # ... but runs slower than the parallel path in its hold
    assert p.budget() == p.PROBE and not p.decided  # a hold runs in launches of PROBE steps
    p.record(16, 16 * cost[True])  # the first launch of the hold
    assert p.phase == "probe" and not p.serial and p.cost[True] == 4.0
    while p.phase == "probe":
        steps = p.budget()
        p.record(steps, steps * cost[p.serial])
    assert p.phase == "hold" and not p.serial
    p.record(16, 16 * cost[False])
    assert p.decided and not p.serial  # held: 3.0 per step is not slower than 4.0


@pytest.mark.threads
def test_light_build_loops_serial_or_parallel_give_the_same_bits(table1, monkeypatch, tmp_path):
    """Below neighbor.SERIAL_LIGHT_BELOW particles the light loops of a list build and
    renumbering (counts, clears, copies) run on the calling thread. Through several rebuilds,
    with the slots renumbered each time, that must give the same list, slot order and state as
    running every loop on the thread pool."""
    from taichi_dem import neighbor
    from taichi_dem.insertion import random_packing

    powder, steel = table1
    L = 12 * R
    n = 300

    def run(light_below):
        monkeypatch.setattr(neighbor, "SERIAL_LIGHT_BELOW", light_below)
        rng = np.random.default_rng(5)
        sim = td.Simulation(domain=td.Box(lo=(0, 0, 0), hi=(L, L, 4 * L), periodic=(True, True, False)),
                            model=model_for(powder, steel, rolling="epsd"), gravity=(0, 0, -9.81),
                            backup_interval=0, pair_list="colored", cpu_serial=False,
                            failure_dir=str(tmp_path))
        sim.add_wall(td.Plane(point=(0, 0, 0), normal=(0, 0, 1), material=steel))
        pos, rad = random_packing((0, 0, 0), (L, L, 3 * L), rng.uniform(0.8, 1.2, n) * R, rng,
                                  periodic=(True, True, False))
        sim.add_particles(position=pos, radius=rad, material=powder, velocity=rng.normal(0, 0.3, (n, 3)))
        sim.run(steps=1500)
        return sim

    a, b = run(neighbor.SERIAL_LIGHT_BELOW), run(0)
    assert a._engine.nl.light and not b._engine.nl.light and not b._engine.nl.light_cells
    assert a.n_rebuilds >= 3 and a.n_rebuilds == b.n_rebuilds
    ea, eb = a._engine, b._engine
    np.testing.assert_array_equal(ea.order.to_numpy()[:n], eb.order.to_numpy()[:n])
    np.testing.assert_array_equal(ea.nl.count.to_numpy()[:n], eb.nl.count.to_numpy()[:n])
    np.testing.assert_array_equal(ea.nl.nb.to_numpy()[:n], eb.nl.nb.to_numpy()[:n])
    sa, sb = a.state(), b.state()
    for k in ("position", "velocity", "angular_velocity", "force"):
        np.testing.assert_array_equal(sa[k], sb[k], err_msg=k)
    assert a.contacts() > 0  # histories carried through the rebuilds
