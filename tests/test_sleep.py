"""Sleeping: resting particles stop being integrated and wake when disturbed."""
import math

import pytest

import taichi_dem as td
from taichi_dem.materials import effective_moduli
from taichi_dem.simulation import Sleep
from helpers import model_for, settle_overlap

R = 25e-6


def resting_pair_sim(powder, steel, sleep, pair_list="full", **kw):
    model = model_for(powder, steel)
    m = powder.density * 4 / 3 * math.pi * R**3
    e_star, _ = effective_moduli(powder, steel)
    z0 = R - settle_overlap(e_star, R, m)
    sim = td.Simulation(domain=td.Box(lo=(-6 * R, -6 * R, 0), hi=(60 * R, 6 * R, 40 * R)), model=model,
                        backup_interval=0, sleep=sleep, pair_list=pair_list, **kw)
    sim.add_wall(td.Plane(point=(0, 0, 0), normal=(0, 0, 1), material=steel))
    sim.add_particles(position=[[0, 0, z0]], radius=R, material=powder)
    return sim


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


@pytest.mark.parametrize("pair_list,cpu_serial", [("full", None), ("half", None), ("colored", None),
                                                  ("full", False), ("colored", False)])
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
