"""``taichi-dem settle``: settle a bed of Table 1 powder on a steel floor and report it.

A periodic (x, y) box with a floor plane; spheres of radius 25 µm start on a jittered loose
lattice and fall under gravity until their kinetic energy per particle is tiny. Prints the
packing fraction of the settled bed (measured in a slab away from the floor and the free
surface), the mean coordination number and the throughput in particle-steps/s.
"""
import argparse
import json
import math
import time

import numpy as np


def table1_model(rolling="constant_torque"):
    """Table 1 powder and steel, no cohesion: (powder, steel, ContactModel)."""
    from .scenes.spreading import table1_materials

    return table1_materials(cohesion=False, model_kw=dict(rolling=rolling))


def loose_lattice(n, radius, side, rng, spacing=2.06, layer_spacing=1.45):
    """n sphere centres on a jittered body-centred lattice (square layers of pitch spacing·r,
    alternate layers shifted by half a pitch, layers layer_spacing·r apart: slightly loose,
    so the bed collapses into a random packing within a few thousand steps)."""
    pitch = spacing * radius
    m = max(1, int(side // pitch))
    layers = int(math.ceil(n / (m * m)))
    g = np.stack(np.meshgrid(np.arange(m), np.arange(m), np.arange(layers), indexing="ij"), -1)
    g = g.reshape(-1, 3)[:n].astype(float)
    shift = 0.5 * (g[:, 2] % 2)
    pos = np.empty_like(g)
    pos[:, 0] = (g[:, 0] + 0.5 + shift) * pitch
    pos[:, 1] = (g[:, 1] + 0.5 + shift) * pitch
    pos[:, 2] = radius * 1.02 + g[:, 2] * layer_spacing * radius
    pos[:, :2] += rng.uniform(-0.012, 0.012, (n, 2)) * pitch
    pos[:, :2] %= m * pitch
    return pos


def packing_fraction(pos, radius, area, z_lo, z_hi):
    """Solid fraction in the slab z_lo..z_hi (exact sphere-slab cap volumes)."""
    def vol_below(z, zc, r):
        h = np.clip(z - (zc - r), 0.0, 2 * r)
        return np.pi * h * h * (3 * r - h) / 3.0
    v = vol_below(z_hi, pos[:, 2], radius) - vol_below(z_lo, pos[:, 2], radius)
    return float(v.sum() / (area * (z_hi - z_lo)))


def settle(n=4000, radius=25e-6, precision="f64", seed=0, max_steps=60000, ke_tol=1e-16,
           rolling="constant_torque", dt=None, progress=None,
           throw_speed=0.3):
    """Settle n spheres; returns (Simulation, dict of results)."""
    import taichi_dem as td

    from .insertion import random_packing

    powder, steel, model = table1_model(rolling)
    side = 2 * radius * math.sqrt(n / 8.0)
    rng = np.random.default_rng(seed)
    height = n * 4 / 3 * math.pi * radius**3 / (0.25 * side * side)  # loose: solid fraction 0.25
    pos, _ = random_packing((0, 0, 0), (side, side, height), np.full(n, radius), rng,
                            periodic=(True, True, False))
    vel = np.zeros_like(pos)
    vel[:, 2] = -throw_speed  # thrown down: collapses in ~1 ms instead of falling for ~10 ms
    top = pos[:, 2].max() + 4 * radius
    sim = td.Simulation(domain=td.Box(lo=(0, 0, 0), hi=(side, side, top), periodic=(True, True, False)),
                        model=model, gravity=(0, 0, -9.81), dt=dt, precision=precision)
    sim.add_wall(td.Plane(point=(0, 0, 0), normal=(0, 0, 1), material=steel))
    sim.add_particles(position=pos, radius=radius, material=powder, velocity=vel)
    chunk = 2000
    t0 = time.perf_counter()
    steps = 0
    ke = math.inf
    while steps < max_steps:
        sim.run(steps=chunk)
        steps += chunk
        s = sim.state()
        ke = float(0.5 * np.sum(s["mass"][:, None] * s["velocity"] ** 2) / n)
        if progress:
            progress(steps, ke)
        if ke < ke_tol and steps >= 10000:
            break
    wall = time.perf_counter() - t0
    s = sim.state()
    z = s["position"][:, 2]
    z_top = np.percentile(z, 95)
    phi = packing_fraction(s["position"], radius, side * side, 4 * radius, z_top - 2 * radius)
    res = dict(n_particles=n, steps=steps, dt_s=sim.dt, simulated_time_s=sim.time, wall_time_s=wall,
               particle_steps_per_s=n * steps / wall, kinetic_energy_per_particle_J=ke,
               packing_fraction=phi, coordination=2.0 * sim.contacts() / n, precision=precision,
               rebuilds=sim.n_rebuilds)
    return sim, res


def _main(args):
    import taichi as ti

    from .runtime import init

    init(args.arch, log_level=ti.WARN)
    if args.n < 100:
        from .errors import UsageError
        raise UsageError(f"--n must be >= 100, got {args.n}")
    _, res = settle(n=args.n, precision=args.precision, seed=args.seed, max_steps=args.max_steps,
                    progress=lambda s, ke: print(f"  step {s:7d}  KE/particle {ke:.3e} J", flush=True))
    print(json.dumps(res, indent=2))
    print(f"packing fraction {res['packing_fraction']:.3f}, coordination {res['coordination']:.2f}, "
          f"{res['particle_steps_per_s'] / 1e6:.2f} M particle-steps/s")
    return 0


def register(sub):
    p = sub.add_parser("settle", help="settle a bed of Table 1 powder (a quick demo of the engine)",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--n", type=int, default=4000, help="number of spheres (radius 25 µm)")
    p.add_argument("--precision", choices=["f32", "f64"], default="f64")
    p.add_argument("--arch", choices=["cpu", "gpu"], default="cpu")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-steps", type=int, default=60000)
    p.set_defaults(func=_main)
