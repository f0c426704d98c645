"""Sleeping: resting particles stop being integrated and wake when disturbed."""
import math

import numpy as np
import pytest

import taichi_dem as td
from taichi_dem.materials import effective_moduli
from taichi_dem.simulation import Sleep

from helpers import model_for, settle_overlap

R = 25e-6


def resting_z(powder, steel):
    """Height of a sphere's centre resting on the platform under its weight."""
    m = powder.density * 4 / 3 * math.pi * R**3
    e_star, _ = effective_moduli(powder, steel)
    return R - settle_overlap(e_star, R, m)


def resting_sim(powder, steel, sleep, pair_list, xy, lo=(-6 * R, -6 * R, 0), hi=(60 * R, 6 * R, 40 * R), **kw):
    """Spheres at the (x, y) points ``xy`` resting on the platform z = 0."""
    sim = td.Simulation(domain=td.Box(lo=lo, hi=hi), model=model_for(powder, steel),
                        backup_interval=0, sleep=sleep, pair_list=pair_list, **kw)
    sim.add_wall(td.Plane(point=(0, 0, 0), normal=(0, 0, 1), material=steel))
    z0 = resting_z(powder, steel)
    sim.add_particles(position=[[x, y, z0] for x, y in xy], radius=R, material=powder)
    return sim


def resting_pair_sim(powder, steel, sleep, pair_list="full", **kw):
    return resting_sim(powder, steel, sleep, pair_list, [(0.0, 0.0)], **kw)


def test_resting_sphere_sleeps_and_is_woken_by_an_impact(table1):
    powder, steel = table1
    sim = resting_pair_sim(powder, steel, Sleep(speed=1e-4, steps=500))
    sim.run(steps=3000)
    assert sim.n_asleep() == 1
    z_sleep = sim.state()["position"][0, 2]
    sim.run(steps=1000)
    assert sim.state()["position"][0, 2] == z_sleep  # not integrated while asleep
    # drop a second sphere onto it: the impact wakes it and pushes it into the floor
    sim.add_particles(position=[[0.0, 0.0, z_sleep + 2 * R + 1e-7]], radius=R, material=powder,
                      velocity=[[0, 0, -0.05]])
    awake = []
    sim.run(steps=400, callback=lambda s: awake.append(s.n_asleep()), callback_interval=1)
    assert min(awake) == 0
    assert abs(sim.state()["position"][0, 2] - z_sleep) > 1e-10  # integrated again after the impact


def _free_fall_sim(powder, steel, fraction):
    """One sphere let go from rest in mid-air, far from any wall, with Sleep(steps=500) at
    ``fraction`` x |g| 500 dt."""
    sim = td.Simulation(domain=td.Box(lo=(-6 * R, -6 * R, 0), hi=(6 * R, 6 * R, 40 * R)),
                        model=model_for(powder, steel), backup_interval=0)
    sim.add_particles(position=[[0, 0, 20 * R]], radius=R, material=powder)
    dt = sim.dt
    sim = td.Simulation(domain=sim.domain, model=sim.model, backup_interval=0, dt=dt,
                        sleep=Sleep(speed=fraction * 9.81 * 500 * dt, steps=500))
    sim.add_particles(position=[[0, 0, 20 * R]], radius=R, material=powder)
    assert sim.sleep.free_fall_fraction(dt) == pytest.approx(fraction)
    return sim


def test_free_fall_sleeps_only_above_the_documented_threshold(table1, recwarn):
    """Sleep.free_fall_fraction: below 1 a sphere falling freely from rest passes the sleep speed
    before it has been calm for ``steps`` steps and never sleeps; above 1 it falls asleep in mid-air
    (and hangs there), which Simulation.run warns about."""
    powder, steel = table1
    sim = _free_fall_sim(powder, steel, 0.5)
    sim.run(steps=2000)
    assert sim.n_asleep() == 0 and sim.state()["velocity"][0, 2] == pytest.approx(-9.81 * 2000 * sim.dt, rel=1e-6)
    assert not [w for w in recwarn if "free fall" in str(w.message)]
    sim = _free_fall_sim(powder, steel, 2.0)
    with pytest.warns(RuntimeWarning, match="fall asleep in mid-air"):
        sim.run(steps=600)
    assert sim.n_asleep() == 1
    z = sim.state()["position"][0, 2]
    sim.run(steps=1000)
    assert sim.state()["position"][0, 2] == z  # hangs in mid-air: what the rule exists to prevent
    assert Sleep(speed=1.0).free_fall_fraction(1e-8, gravity=0.0) == 0.0  # nothing falls: no warning


@pytest.mark.parametrize("pair_list,cpu_serial", [("full", None), ("half", None), ("colored", None),
                                                  pytest.param("full", False, marks=pytest.mark.threads),
                                                  pytest.param("colored", False, marks=pytest.mark.threads)])
def test_sleeper_is_woken_by_an_arriving_neighbour(table1, pair_list, cpu_serial):
    """No engine rebuild in between: only the moving partner can wake the sleeper. In the half
    lists the pair (0, 1) lives in the sleeper's row (index 0), so that row must wake it.
    cpu_serial=False: the parallel path (the CPU team where Taichi has several threads)."""
    powder, steel = table1
    sim = resting_pair_sim(powder, steel, Sleep(speed=1e-4, steps=500), pair_list, cpu_serial=cpu_serial)
    z0 = sim.state()["position"][0, 2]
    v_drop = 0.05
    gap = v_drop * 2500 * sim.dt  # arrives after ~2500 steps, long after sphere 0 fell asleep
    sim.add_particles(position=[[0.0, 0.0, z0 + 2 * R + gap]], radius=R, material=powder,
                      velocity=[[0, 0, -v_drop]])
    asleep, z = [], []

    def watch(s):
        asleep.append(s.n_asleep())
        z.append(s.state()["position"][0, 2])

    sim.run(steps=4000, callback=watch, callback_interval=20)
    first = asleep.index(1)
    assert first * 20 < 2000  # sphere 0 slept before the impact
    assert asleep[-1] == 0  # ... and the impact woke it
    assert min(z[first:]) < z[first] - 1e-10  # integrated again: pushed into the floor


def test_sleeping_is_compiled_out_by_default(table1):
    powder, steel = table1
    sim = resting_pair_sim(powder, steel, None)
    sim.run(steps=10)
    assert not sim._engine.sleep and not hasattr(sim._engine, "asleep")
    assert sim.n_asleep() == 0


@pytest.mark.parametrize("pair_list", ["full", "colored"])
def test_roller_wakes_sleeping_particles(table1, pair_list):
    powder, steel = table1
    sim = resting_pair_sim(powder, steel, Sleep(speed=1e-4, steps=500, wake_distance=10e-6), pair_list)
    roller = td.Roller(radius=2e-3, gap=30e-6, start_x=-1.2e-3, translational_velocity=0.0,
                       surface_velocity_ratio=0.0, material=steel, start_time=0.0)
    sim.add_wall(roller)
    sim.run(steps=3000)
    assert sim.n_asleep() == 1
    roller.translational_velocity = 0.5
    roller.start_time = sim.time
    sim.update_wall(roller)
    sim.run(time=(1.2e-3 + 2 * R) / 0.5)
    s = sim.state()
    assert s["position"][0, 0] > 0  # pushed ahead by the roller, so it was woken


def _incline_sim(powder, steel, pair_list, n_side=1, rolling="epsd", **kw):
    """Spheres resting on a platform under gravity tilted 5° along x: static friction and the
    rolling spring hold them (tan 5° < μ, μ_r), so they rest with loaded springs; they sleep
    once they have crept slower than 1 µm/s for 10000 steps, i.e. at rest. A roller parked far
    away (a wall that may move) is the wake trigger. n_side > 1: a row of spheres along y."""
    model = model_for(powder, steel, rolling=rolling)
    g = 9.81
    a = math.radians(5.0)
    m = powder.density * 4 / 3 * math.pi * R**3
    e_star, _ = effective_moduli(powder, steel)
    z0 = R - settle_overlap(e_star, R, m)
    sim = td.Simulation(domain=td.Box(lo=(-40 * R, -40 * R, 0), hi=(40 * R, 40 * R, 40 * R)), model=model,
                        gravity=(g * math.sin(a), 0.0, -g * math.cos(a)), backup_interval=0,
                        sleep=Sleep(speed=1e-6, steps=10000, wake_distance=30e-6), pair_list=pair_list, **kw)
    sim.add_wall(td.Plane(point=(0, 0, 0), normal=(0, 0, 1), material=steel))
    roller = td.Roller(radius=2e-3, gap=2 * R + 10e-6, start_x=-0.9e-3, translational_velocity=0.0,
                       surface_velocity_ratio=0.0, material=steel, start_time=0.0)
    sim.add_wall(roller)
    pos = [[0.0, k * 1.98 * R, z0] for k in range(n_side)]
    sim.add_particles(position=pos, radius=R, material=powder)
    return sim, roller


@pytest.mark.parametrize("pair_list", ["full", "colored"])
def test_a_woken_sphere_keeps_its_wall_springs(table1, pair_list):
    """A sphere held on a 5° slope by its tangential and rolling wall springs sleeps, then a
    roller parked next to it (not touching) wakes it. Woken, it must stay where it is: its
    springs still hold it: it moves by 1e-15 m (restarting them from zero, as the full list did,
    let it slip by 7.7e-11 m)."""
    powder, steel = table1
    sim, roller = _incline_sim(powder, steel, pair_list)
    sim.run(steps=14000)
    assert sim.n_asleep() == 1
    x_sleep = sim.state()["position"][0].copy()
    roller.start_x = 0.0  # its lowest line 10 µm above the sphere: within the wake distance
    sim.update_wall(roller)
    sim.run(steps=3000)
    assert sim.n_asleep() == 0  # the parked roller keeps it awake
    moved = float(np.linalg.norm(sim.state()["position"][0] - x_sleep))
    assert moved < 1e-13, moved


def _pile(powder, steel, pair_list, **kw):
    """14 spheres dropped as a pyramid (3 x 3, 2 x 2, 1) onto the platform; they settle into a
    small pile with loaded pair and wall springs and sleep at rest (slower than 1 µm/s for 10000
    steps). A roller parked far away is the wake trigger (wake distance 150 µm)."""
    model = model_for(powder, steel, rolling="epsd")
    sim = td.Simulation(domain=td.Box(lo=(-40 * R, -40 * R, 0), hi=(40 * R, 40 * R, 40 * R)), model=model,
                        backup_interval=0, sleep=Sleep(speed=1e-6, steps=10000, wake_distance=150e-6),
                        pair_list=pair_list, **kw)
    sim.add_wall(td.Plane(point=(0, 0, 0), normal=(0, 0, 1), material=steel))
    roller = td.Roller(radius=2e-3, gap=6 * R, start_x=-2e-3, translational_velocity=0.0,
                       surface_velocity_ratio=0.0, material=steel, start_time=0.0)
    sim.add_wall(roller)
    s = 2.04 * R
    pos = [[(i - 1) * s, (j - 1) * s, R] for i in range(3) for j in range(3)]
    pos += [[(i - 0.5) * s, (j - 0.5) * s, 2.45 * R] for i in range(2) for j in range(2)]
    pos += [[0.0, 0.0, 3.95 * R]]
    sim.add_particles(position=pos, radius=R, material=powder)
    return sim, roller


def _pair_spring_mismatch(sim):
    """Largest |ξ_ij + ξ_ji| over the pairs held in both rows (full list), and the largest |ξ|."""
    ck = sim.checkpoint()
    nb, cnt, xi = ck["nb"], ck["nb_count"], ck["xi"]
    worst = size = 0.0
    for i in range(len(cnt)):
        for k in range(cnt[i]):
            j = nb[i, k]
            for q in range(cnt[j]):
                if nb[j, q] == i:
                    worst = max(worst, float(np.abs(xi[i, k] + xi[j, q]).max()))
                    size = max(size, float(np.abs(xi[i, k]).max()))
    return worst, size


@pytest.mark.parametrize("pair_list,kw", [("full", {}),
                                          pytest.param("full", dict(cpu_serial=False), marks=pytest.mark.threads),
                                          ("full", dict(cpu_serial=False, cpu_team=False)), ("colored", {})])
def test_a_woken_pile_keeps_its_springs(table1, pair_list, kw):
    """A small pile sleeps at rest, then a roller parked above it wakes every sphere at once.
    Woken, the pile must stay put (it moves by ~1e-14 m; restarting the springs from zero, as the
    full list did, let it slump by 1.2e-10 m). In the full list each pair has two copies of its
    springs, frozen at different times while the spheres fell asleep one by one: the woken row
    takes the newer one, so the copies agree (ξ_ij = -ξ_ji) and are not zero. The one-thread,
    team and parallel paths give the same bits (the handoff is race-free), and so does a run
    resumed from a checkpoint taken just after the wake."""
    powder, steel = table1
    sim, roller = _pile(powder, steel, pair_list, **kw)
    sim.run(steps=40000)
    assert sim.n_asleep() == 14
    x_sleep = sim.state()["position"].copy()
    roller.start_x = 0.0  # lowest line 6R above the platform: within 150 µm of every sphere
    sim.update_wall(roller)
    sim.run(steps=1)
    assert sim.n_asleep() == 0
    if pair_list == "full":
        worst, size = _pair_spring_mismatch(sim)
        assert size > 1e-12 and worst <= 1e-9 * size, (worst, size)
    ck = sim.checkpoint()  # just after the wake: a resumed run must not hand the springs over twice
    sim.run(steps=3000)
    moved = float(np.abs(sim.state()["position"] - x_sleep).max())
    assert moved < 1e-13, moved
    if not kw:
        again, roller2 = _pile(powder, steel, pair_list)
        roller2.start_x = 0.0
        again.update_wall(roller2)
        again.restore(ck)
        again.run(steps=3000)
        assert again.state()["position"].tobytes() == sim.state()["position"].tobytes()
    _PILE_BITS.setdefault(pair_list, sim.state()["position"].tobytes())
    assert sim.state()["position"].tobytes() == _PILE_BITS[pair_list]


_PILE_BITS: dict = {}


def _sleeping_layer(powder, steel, pair_list, sleep, **kw):
    """A 6 x 6 square layer of spheres (spacing 2.2 R, not touching) resting on the platform."""
    s = 2.2 * R
    xy = [((i - 2.5) * s, (j - 2.5) * s) for i in range(6) for j in range(6)]
    sim = resting_sim(powder, steel, sleep, pair_list, xy, lo=(-8 * R, -8 * R, 0), hi=(8 * R, 8 * R, 20 * R), **kw)
    return sim, resting_z(powder, steel), s


@pytest.mark.parametrize("pair_list,cpu_serial", [("colored", None), ("colored", False), ("half", None)])
def test_spheres_dropped_on_a_sleeping_layer_land_on_it(table1, pair_list, cpu_serial):
    """A sleeper's row is skipped while no particle near it is awake (NeighborList.quiet). Nine
    spheres falling into the pockets of a layer that fell asleep long before must still meet it:
    the pairs sit in the sleepers' rows (lower slots in the half list), so only a sleeper's row
    that runs once a falling sphere is near can stop them. Skipping every sleeping row lets them
    fall through to the platform."""
    powder, steel = table1
    sim, z0, s = _sleeping_layer(powder, steel, pair_list, Sleep(speed=1e-4, steps=500), cpu_serial=cpu_serial)
    v_drop = 0.05
    gap = v_drop * 2500 * sim.dt  # arrives after ~2500 steps, long after the layer fell asleep
    dz = math.sqrt((2 * R) ** 2 - 2 * (s / 2) ** 2)  # touching the 4 spheres below
    pockets = [((i - 2.5 + 0.5) * s, (j - 2.5 + 0.5) * s) for i in (0, 2, 4) for j in (0, 2, 4)]
    sim.add_particles(position=[[x, y, z0 + dz + gap] for x, y in pockets], radius=R, material=powder,
                      velocity=[[0, 0, -v_drop]] * 9)
    asleep = []
    sim.run(steps=2000, callback=lambda q: asleep.append(q.n_asleep()), callback_interval=100)
    assert asleep[-1] == 36  # the layer sleeps, the falling spheres are awake
    ck = sim.checkpoint()
    owned = sum(int(np.isin(np.arange(36, 45), ck["nb"][j, :ck["nb_count"][j]]).sum()) for j in range(36))
    assert owned > 0  # pairs of the falling spheres in sleepers' rows
    sim.run(steps=3000)
    z = sim.state()["position"][36:, 2]
    assert z.min() > z0 + R, z  # they rest on the layer (z0 + 1.26 R; through it: z ~ R)
