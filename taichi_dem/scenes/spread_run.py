"""Drive one spreading case: for each layer lay a fresh supply, settle it, run the roller pass, measure.

Writes into the output folder: ``config.toml`` (resolved), ``metrics.json``, ParaView frames
(``frames/particles_XXXX.vtp`` + ``particles.pvd`` with radius, velocity, angular velocity, force,
contact count and material; ``frames/roller_XXXX.vtp`` + ``roller.pvd``), ``roller.csv`` (roller axis per
frame), PNG figures (side view, surface profile, density map) and ``checkpoint.npz`` (atomic; every
``checkpoint_interval`` pass steps, between phases and on Ctrl-C). ``run_spread(..., resume=True)``
continues from the checkpoint; chunk boundaries are at absolute step multiples, so a resumed pass
reproduces the uninterrupted one bit for bit.
"""
from __future__ import annotations

import json
import math
import os
import sys
import time
import warnings

import numpy as np

from . import bed
from .spreading import (
    STARVED_BELOW,
    Layout,
    SpreadConfig,
    measure_bed,
    size_distribution,
    supply_key,
    supply_plan,
    table1_materials,
)

CHUNK = 2000
GRAVITY = 9.81
LOOSE = 0.26  # solid fraction of the first supply's random insertion (it jams near 0.38)


def _init_taichi(arch):
    import taichi as ti

    from ..runtime import init_once

    init_once(arch, log_level=ti.WARN)  # a worker running case after case keeps its compiled engines


def _save_config(c: SpreadConfig, path):
    import tomli_w

    d = {k: v for k, v in c.to_dict().items() if v is not None}
    with open(path + ".tmp", "wb") as f:
        tomli_w.dump({"spread": d}, f)
    os.replace(path + ".tmp", path)


def load_config(path) -> dict:
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib
    with open(path, "rb") as f:
        d = tomllib.load(f)
    return d.get("spread", d)


class Progress:
    """rich progress bar on a terminal, plain lines (every tenth) otherwise."""

    def __init__(self, total, label, enabled=True):
        self.total, self.label, self.enabled = total, label, enabled
        self.tty = sys.stdout.isatty()
        self.t0 = time.perf_counter()
        self.last_line = -1
        self.bar = None
        if enabled and self.tty:
            from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

            self.bar = Progress(TextColumn("{task.description}"), BarColumn(),
                                TextColumn("{task.fields[info]}"), TimeRemainingColumn())
            self.bar.start()
            self.task = self.bar.add_task(label, total=total, info="")

    def update(self, done, info):
        if not self.enabled:
            return
        if self.bar is not None:
            self.bar.update(self.task, completed=done, info=info)
            return
        tenth = int(10 * done / max(self.total, 1))
        if tenth != self.last_line:
            self.last_line = tenth
            el = time.perf_counter() - self.t0
            eta = el / max(done, 1) * (self.total - done)
            print(f"  {self.label} {100 * done / max(self.total, 1):5.1f}%  {info}  ETA {eta:.0f} s", flush=True)

    def close(self):
        if self.bar is not None:
            self.bar.stop()


# ------------------------------------------------------------------------------------------ the scene
def _roller(c: SpreadConfig, lay: Layout, steel, layer: int, start_x: float):
    import taichi_dem as td

    return td.Roller(radius=lay.R, gap=lay.roller_height(layer), start_x=start_x, translational_velocity=0.0,
                     surface_velocity_ratio=0.0, material=steel, counter_rotating=c.counter_rotating,
                     start_time=0.0)


def make_sim(c: SpreadConfig, lay: Layout, layer: int, particles: dict, roller_x: float, failure_dir="."):
    """A Simulation with the scene's walls, the roller parked at ``roller_x`` at the height of pass
    ``layer``, and ``particles`` (dict with position, radius, optional velocity, charge). Returns
    (sim, roller, powder)."""
    import taichi_dem as td

    from ..materials import rayleigh_time
    from ..paths import SERIAL_BELOW_TEAM, team_threads
    from ..simulation import Sleep

    cut = dict(vdw_cutoff=c.vdw_cutoff_um * 1e-6) if c.vdw_cutoff_um is not None else {}
    powder, steel, model = table1_materials(c.cohesion, c.hamaker_scale, model_kw=cut,
                                            shear_modulus_scale=c.shear_modulus_scale or 1.0)
    dt = c.dt_fraction * rayleigh_time(powder, 0.5 * lay.d_min)  # fixed by the PSD's bound, not the sample
    sleep = (Sleep(speed=c.sleep_speed_mm_s * 1e-3, steps=c.sleep_steps, wake_distance=lay.d50)
             if c.sleep_speed_mm_s > 0 else None)
    n = len(particles["radius"])
    team = n >= SERIAL_BELOW_TEAM and team_threads() >= 2
    cpu_serial = {"auto": None, "serial": True, "team": False if team else None}[c.cpu_path]
    skin = c.skin_fraction * 0.5 * lay.d_max if c.skin_fraction is not None else None
    # list slots from the PSD's bounds, not the sample, so that every layer's Simulation has the same
    # (a checkpoint restores into as many slots or more): partners of a large sphere among small ones
    # within r_i + r_j + skin at close packing, as Simulation does for its own sample
    r_lo, r_hi = 0.5 * lay.d_min, 0.5 * lay.d_max
    extra = (skin if skin is not None else 0.2 * r_hi) + (c.vdw_cutoff_um or 0.1) * 1e-6
    slots = min(max(int(math.ceil(0.74 * ((r_hi + 2 * r_lo + extra) ** 3 - r_hi**3) / r_lo**3)) + 8, 16), 1024)
    dom = td.Box(lo=(0.0, 0.0, 0.0), hi=(lay.x_hi, lay.width, lay.z_hi), periodic=(False, True, False))
    # sized from the PSD's bounds and the plan, not the sample: every layer and seed of a case runs the
    # same compiled engine (Simulation shares it once the last one is closed)
    sim = td.Simulation(domain=dom, model=model, gravity=(0.0, 0.0, -GRAVITY), precision=c.precision, dt=dt,
                        failure_dir=failure_dir, sleep=sleep, pair_list=c.pair_list, cpu_serial=cpu_serial,
                        skin=skin, max_neighbors=slots, radius_range=(r_lo, r_hi), capacity=capacity(c, lay))
    sim.add_wall(td.Plane(point=(0, 0, 0), normal=(0, 0, 1), material=steel))
    sim.add_wall(td.Plane(point=(0, 0, 0), normal=(1, 0, 0), material=steel))
    sim.add_wall(td.Plane(point=(lay.x_hi, 0, 0), normal=(-1, 0, 0), material=steel))
    roller = _roller(c, lay, steel, layer, roller_x)
    sim.add_wall(roller)
    if n:
        sim.add_particles(position=particles["position"], radius=particles["radius"], material=powder,
                          velocity=particles.get("velocity"), charge=particles.get("charge"))
    return sim, roller, powder


def supply_count(c: SpreadConfig, lay: Layout) -> int:
    """Spheres in one supply: its solid volume (:func:`supply_plan`) at the PSD's mean sphere volume."""
    plan = supply_plan(lay.gap, lay.heap_h, lay.x_end - lay.x_h1, c.supply_margin, lay.x_h1 * 1e3)
    return max(10, int(round(plan["supply"] * lay.width / (math.pi / 6.0 * size_distribution(c).moment(3)))))


def capacity(c: SpreadConfig, lay: Layout) -> int:
    """Particle slots for the last pass: its supply and the layers below (each about a supply over
    ``supply_margin``), with a fifth to spare."""
    n = supply_count(c, lay)
    return int(math.ceil(n * (1.0 + 1.2 * (c.layers - 1) / c.supply_margin)))


def new_heap(c: SpreadConfig, lay: Layout, layer: int):
    """Loose spheres for the first supply, in a box at x in [0, x_h1] on the plate, thrown down.

    The count holds the supply (:func:`supply_plan`) at the powder's mean particle volume; the box is as
    high as random insertion needs (solid fraction ``LOOSE``). Returns (position, radius, velocity)."""
    from ..insertion import random_packing

    psd = size_distribution(c)
    rng = np.random.default_rng([c.seed, layer])
    n = supply_count(c, lay)
    diam = np.sort(psd.sample(n, rng))[::-1]
    h = n * math.pi / 6.0 * psd.moment(3) / (LOOSE * lay.x_h1 * lay.width)
    pos, rad = random_packing((0.0, 0.0, 0.0), (lay.x_h1, lay.width, h), 0.5 * diam, rng,
                              periodic=(False, True, False), allow_fewer=True)
    vel = np.zeros_like(pos)
    vel[:, 2] = -0.3  # thrown down: a loose heap collapses in a few ms
    return pos, rad, vel


def heap_on_bed(template: dict, lay: Layout, layer: int, seed: int, bed_position, bed_radius):
    """A later supply: the first settled heap (``template``: position, radius) shifted along y by a random
    period fraction and lifted onto the bed, its lowest sphere just above the highest sphere top of the bed
    under it; it then falls that little way and settles again. Returns (position, radius, velocity)."""
    pos = np.array(template["position"], dtype=float)
    rad = np.array(template["radius"], dtype=float)
    rng = np.random.default_rng([seed, layer, 1])
    pos[:, 1] = np.mod(pos[:, 1] + rng.random() * lay.width, lay.width)
    z0 = 0.0
    under = bed_position[:, 0] - bed_radius < (pos[:, 0] + rad).max() + lay.d_max
    if under.any():
        z0 = float((bed_position[under, 2] + bed_radius[under]).max())
    pos[:, 2] += z0 + 0.05 * lay.d_min - float((pos[:, 2] - rad).min())
    return pos, rad, np.zeros_like(pos)


def park_x(lay: Layout, layer: int, top: float) -> float:
    """Roller axis position where its surface clears everything up to height ``top`` over x >= 0."""
    from .spreading import reach

    return -reach(lay.R, lay.roller_height(layer), top) - lay.d_max


def start_x(lay: Layout, layer: int, position, radius) -> float:
    """Axis position where the roller's front surface just clears every sphere above its lowest line."""
    g = lay.roller_height(layer)
    top = position[:, 2] + radius
    above = top > g
    if not above.any():
        return -lay.d_max
    h = lay.R + g - top[above]
    x_touch = position[above, 0] - radius[above] - np.sqrt(np.maximum(lay.R**2 - h**2, 0.0))
    return float(x_touch.min()) - 0.5 * lay.d_min


def crossed(every: int):
    """A test on a growing count: True the first time the count reaches each multiple of ``every``."""
    last = [0]

    def due(count: int) -> bool:
        if count // every > last[0]:
            last[0] = count // every
            return True
        return False

    return due


def settle(sim, c: SpreadConfig, supply_mass: float, d50: float, on_chunk=None, x_max=math.inf) -> dict:
    """Run until the kinetic energy of the particles at x <= ``x_max`` (the bed and the supply; beyond it
    is the overflow, where a sphere the last pass flung rolls on towards the end) is below
    ``settle_energy`` x supply mass x g x D50 (checked every CHUNK steps), or ``settle_steps`` steps.
    Returns steps, the final energy ratio and whether it came to rest."""
    target = c.settle_energy * supply_mass * GRAVITY * d50
    s0, ratio = sim.step, math.inf
    while sim.step - s0 < c.settle_steps:
        sim.run(steps=min(CHUNK - sim.step % CHUNK, c.settle_steps - (sim.step - s0)))
        s = sim.state()
        here = s["position"][:, 0] <= x_max
        ke = 0.5 * float(np.sum(s["mass"][here] * np.sum(s["velocity"][here] ** 2, axis=1)))
        ratio = ke / (supply_mass * GRAVITY * d50)
        if on_chunk is not None:
            on_chunk(sim.step - s0, ratio)
        if ke < target:
            return dict(steps=sim.step - s0, energy_ratio=ratio, rested=True)
    return dict(steps=sim.step - s0, energy_ratio=ratio, rested=False)


# ------------------------------------------------------------------------------------------ driver
def _roller_state(roller):
    return np.array([roller.start_x, roller.start_time, roller.translational_velocity,
                     roller.surface_velocity_ratio, roller.gap])


def _set_roller(sim, roller, arr):
    roller.start_x, roller.start_time, roller.translational_velocity, roller.surface_velocity_ratio = (
        float(v) for v in arr[:4])
    sim.update_wall(roller)


def _contact_counts(s, width):
    """Particle-particle contacts of each particle (overlap > 0), periodic in y."""
    from scipy.spatial import cKDTree

    pos = s["position"].copy()
    pos[:, 1] = np.mod(pos[:, 1], width)
    tree = cKDTree(pos, boxsize=[1e300, width, 1e300])  # x, z >= 0 inside the domain
    pairs = tree.query_pairs(2 * s["radius"].max(), output_type="ndarray")
    counts = np.zeros(len(pos), np.int32)
    if len(pairs):
        d = pos[pairs[:, 1]] - pos[pairs[:, 0]]
        d[:, 1] -= width * np.round(d[:, 1] / width)
        touch = np.linalg.norm(d, axis=1) < s["radius"][pairs[:, 0]] + s["radius"][pairs[:, 1]]
        np.add.at(counts, pairs[touch, 0], 1)
        np.add.at(counts, pairs[touch, 1], 1)
    return counts


def shift_highest_particle(sim, dx: float):
    """Chaos test: move the highest particle by ``dx`` (m) along x, everything else unchanged."""
    ck = sim.checkpoint()
    k = int(np.argmax(ck["position"][:, 2]))
    ck["position"] = ck["position"].copy()
    ck["position"][k, 0] += dx
    sim.restore(ck)


def run_spread(c: SpreadConfig, out: str, resume: bool = False, progress: bool = True,
               init_taichi: bool = True, on_chunk=None) -> dict:
    """Spread ``c.layers`` layers; returns the metrics (also written to ``out/metrics.json``).

    ``init_taichi``: start Taichi on ``c.arch`` (:func:`taichi_dem.runtime.init_once`: a process that has
    already run a case on the CPU keeps its program and compiled engines); False: use the running one.

    ``on_chunk(sim, roller, layer)``, if given, is called after every chunk of a pass (a probe: the
    stress benchmark checks speeds and penetrations with it)."""
    from .. import io

    c.validate()
    lay = Layout.of(c)
    os.makedirs(os.path.join(out, "frames"), exist_ok=True)
    ck_path = os.path.join(out, "checkpoint.npz")
    if init_taichi:
        _init_taichi(c.arch)
    _save_config(c, os.path.join(out, "config.toml"))
    wall0 = time.perf_counter()
    pvd = io.PVDWriter(os.path.join(out, "particles.pvd"), append=resume)
    pvd_roller = io.PVDWriter(os.path.join(out, "roller.pvd"), append=resume)
    state = dict(layer=0, phase="supply", pass_start_step=0, frame=0, pass_wall=0.0, settle_steps=0,
                 supply_mass=0.0, supply_first=0, layers=[], roller_rows=[])
    sim = roller = None
    if resume and os.path.exists(ck_path):
        ck = io.load_npz(ck_path)
        state = ck["meta"]
        sim, roller, _ = make_sim(c, lay, state["layer"], ck, 0.0, failure_dir=out)
        _set_roller(sim, roller, ck["roller"])
        sim.restore(ck)
        pvd.truncate(sim.time)
        pvd_roller.truncate(sim.time)

    def checkpoint():
        ck = sim.checkpoint()
        ck["roller"] = _roller_state(roller)
        io.save_npz_atomic(ck_path, meta=dict(state), **ck)

    def frame():
        k = state["frame"]
        s = sim.state()
        name = f"frames/particles_{k:04d}.vtp"
        io.write_vtp(os.path.join(out, name), s["position"], s["radius"], velocity=s["velocity"],
                     angular_velocity=s["angular_velocity"], force=s["force"],
                     contacts=_contact_counts(s, lay.width), material=s["material"], diameter=2 * s["radius"])
        pvd.add(sim.time, name)
        rname = f"frames/roller_{k:04d}.vtp"
        io.write_roller_vtp(os.path.join(out, rname), roller.axis_x(sim.time), roller.axis_z,
                            roller.radius, 0.0, lay.width)
        pvd_roller.add(sim.time, rname)
        state["roller_rows"].append([k, sim.time, roller.axis_x(sim.time), roller.axis_z])
        io.write_text_atomic(os.path.join(out, "roller.csv"), "frame,time_s,axis_x_m,axis_z_m\n" + "".join(
            f"{int(r[0])},{r[1]:.9e},{r[2]:.9e},{r[3]:.9e}\n" for r in state["roller_rows"]))
        state["frame"] = k + 1

    def say(msg):
        if progress:
            print(msg, flush=True)

    try:
        while state["layer"] < c.layers:
            k = state["layer"]
            if state["phase"] == "supply":
                sim, roller = _lay_supply(c, lay, k, sim, state, out)
                state["phase"] = "settle"
            if state["phase"] == "settle":
                cache = os.path.join(c.cache_dir, supply_key(c) + ".npz")
                if k == 0 and os.path.exists(cache):
                    sim.restore(io.load_npz(cache))
                    state["settle_steps"] = -1  # from the cache
                else:
                    t0 = time.perf_counter()

                    due = crossed(10 * CHUNK)  # the settle starts where the last pass ended, off the grid

                    def tell(steps, ratio, k=k, due=due):
                        if progress and due(steps):
                            print(f"  layer {k + 1}/{c.layers} settling: {steps} steps, kinetic energy "
                                  f"{ratio:.2g} x M g D50 (target {c.settle_energy:g})", flush=True)

                    r = settle(sim, c, state["supply_mass"], lay.d50, on_chunk=tell, x_max=lay.x_end)
                    state["settle_steps"] = r["steps"]
                    say(f"  layer {k + 1}/{c.layers}: supply of {sim.n_particles - state['supply_first']} "
                        f"particles settled in {r['steps']} steps ({time.perf_counter() - t0:.0f} s), "
                        f"kinetic energy {r['energy_ratio']:.2g} x M g D50")
                    if not r["rested"]:
                        warnings.warn(f"layer {k + 1}: the supply did not come to rest within settle_steps = "
                                      f"{c.settle_steps} (kinetic energy {r['energy_ratio']:.3g} x M g D50, "
                                      f"target {c.settle_energy:g}); raise settle_steps", RuntimeWarning,
                                      stacklevel=2)
                    if k == 0:
                        sim.restore(sim.checkpoint())  # the same state a cache reload gives
                        os.makedirs(c.cache_dir, exist_ok=True)
                        io.save_npz_atomic(cache, **sim.checkpoint())
                if k == 0:  # the template of later supplies
                    s0 = sim.state()
                    io.save_npz_atomic(os.path.join(out, "supply.npz"), position=s0["position"], radius=s0["radius"])
                state["phase"] = "pass"
                state["pass_start_step"] = 0
            if state["phase"] == "pass":
                _run_pass(c, lay, sim, roller, state, checkpoint, frame, progress, on_chunk)
                s = sim.state()
                m = measure_bed(s["position"], s["radius"], _density(sim, s), lay, k + 1)
                ahead = s["position"][:, 0] > lay.x_end
                supply = s["mass"][state["supply_first"]:].sum()
                m.update(layer=k + 1, supply_left_fraction=float(s["mass"][ahead].sum() / supply),
                         supply_particles=int(sim.n_particles - state["supply_first"]),
                         n_particles=int(sim.n_particles), settle_steps=int(state["settle_steps"]),
                         pass_start_step=int(state["pass_start_step"]),
                         pass_steps=int(sim.step - state["pass_start_step"]),
                         pass_wall_time_s=float(state["pass_wall"]), asleep_fraction_end=_asleep(sim),
                         asleep_fraction_mean=state.get("asleep_sum", 0.0) / max(state.get("asleep_chunks", 0), 1))
                state["layers"].append(m)
                say(f"  layer {k + 1}/{c.layers}: bulk {m['bulk_density_kg_m3']:.1f} kg/m³, top layer "
                    f"{m['apparent_density_kg_m3']:.1f} kg/m³, supply left {m['supply_left_fraction']:.2f}")
                state["layer"] = k + 1
                state["phase"] = "supply"
                state["pass_wall"] = 0.0
                checkpoint()
    except KeyboardInterrupt:
        if sim is None:  # before the first supply existed: nothing to keep
            print(f"interrupted before the first supply was laid: no checkpoint; run {out} again", file=sys.stderr)
            raise
        checkpoint()
        print(f"interrupted: checkpoint written to {ck_path}; continue with --resume {out}", file=sys.stderr)
        raise
    result = _summary(c, lay, sim, state, time.perf_counter() - wall0)
    with open(os.path.join(out, "metrics.json.tmp"), "w") as f:
        json.dump(result, f, indent=2)
    os.replace(os.path.join(out, "metrics.json.tmp"), os.path.join(out, "metrics.json"))
    from .plots import spread_figures

    spread_figures(sim, roller, lay, out)
    sim.close()
    return result


def _density(sim, s):
    return np.array([m.density for m in sim.model.materials])[s["material"]]


def _asleep(sim) -> float:
    return float(sim.n_asleep() / max(sim.n_particles, 1))


def _lay_supply(c, lay, k, sim, state, out):
    """Remove the last pass's surplus, add pass k's heap, and build the Simulation that holds them."""
    if sim is None:
        pos, rad, vel = new_heap(c, lay, k)
        sim, roller, _ = make_sim(c, lay, k, dict(position=pos, radius=rad, velocity=vel),
                                  park_x(lay, k, float((pos[:, 2] + rad).max())), failure_dir=out)
        state["supply_first"] = 0
        state["supply_mass"] = float(sim.state()["mass"].sum())
        return sim, roller
    ck = sim.checkpoint()
    sim.close()  # its compiled engine goes to the next pass's Simulation
    ck = bed.select(ck, ck["position"][:, 0] <= lay.x_end)  # the surplus goes to the overflow
    template = dict(np.load(os.path.join(out, "supply.npz")))
    pos, rad, vel = heap_on_bed(template, lay, k, c.seed, ck["position"], ck["radius"])
    rho = sim.model.materials[int(ck["material"][0])].density if len(ck["radius"]) else 1000.0
    first = len(ck["radius"])
    ck = bed.append(ck, pos, rad, int(ck["material"][0]) if first else 0, rho * 4 / 3 * np.pi * rad**3, vel)
    sim, roller, _ = make_sim(c, lay, k, ck, park_x(lay, k, float((pos[:, 2] + rad).max())), failure_dir=out)
    sim.restore(ck)
    state["supply_first"] = first
    state["supply_mass"] = float(np.sum(ck["mass"][first:]))
    return sim, roller


def _run_pass(c, lay, sim, roller, state, checkpoint, frame, progress, on_chunk=None):
    k = state["layer"]
    if state["pass_start_step"] == 0:
        s = sim.state()
        roller.start_x = start_x(lay, k, s["position"], s["radius"])
        roller.translational_velocity = c.vs_mm_s * 1e-3
        roller.surface_velocity_ratio = c.ratio
        roller.start_time = sim.time
        sim.update_wall(roller)
        if c.chaos_shift_nm and k == 0:
            shift_highest_particle(sim, c.chaos_shift_nm * 1e-9)
        state["pass_start_step"] = sim.step
        state["asleep_sum"], state["asleep_chunks"] = 0.0, 0
        if c.frames:
            frame()
    total = int(math.ceil((lay.x_end - roller.start_x) / (c.vs_mm_s * 1e-3) / sim.dt))
    end = state["pass_start_step"] + total
    every = max(CHUNK, (total // max(c.frames, 1)) // CHUNK * CHUNK) if c.frames else None
    bar = Progress(total, f"layer {k + 1}/{c.layers} pass", progress)
    t_pass, steps_here = time.perf_counter(), 0
    while sim.step < end:
        n = min(CHUNK - sim.step % CHUNK, end - sim.step)
        sim.run(steps=n)
        steps_here += n
        state["asleep_sum"] = state.get("asleep_sum", 0.0) + _asleep(sim)
        state["asleep_chunks"] = state.get("asleep_chunks", 0) + 1
        if on_chunk is not None:
            on_chunk(sim, roller, k)
        done = sim.step - state["pass_start_step"]
        pps = sim.n_particles * steps_here / max(time.perf_counter() - t_pass, 1e-9)
        bar.update(done, f"t={sim.time * 1e3:.2f} ms  roller x={roller.axis_x(sim.time) * 1e3:.2f} mm  "
                         f"{pps / 1e6:.2f} M p-steps/s")
        if every and done % every == 0 and sim.step < end:
            frame()
        if c.checkpoint_interval and done % c.checkpoint_interval == 0:
            state["pass_wall"] += time.perf_counter() - t_pass
            t_pass, steps_here = time.perf_counter(), 0
            checkpoint()
    bar.close()
    state["pass_wall"] += time.perf_counter() - t_pass
    if c.frames:
        frame()


def _summary(c, lay, sim, state, wall) -> dict:
    top = state["layers"][-1]
    left = [m["supply_left_fraction"] for m in state["layers"]]
    starved = [m["layer"] for m in state["layers"] if m["supply_left_fraction"] < STARVED_BELOW]
    out = {k: top[k] for k in ("bulk_density_kg_m3", "bed_density_kg_m3", "apparent_density_kg_m3",
                               "density_std_kg_m3", "roughness_um", "coverage", "layer_height_um")}
    steps = sum(m["pass_steps"] for m in state["layers"])
    pass_wall = sum(m["pass_wall_time_s"] for m in state["layers"])
    out.update(supply_left_fraction=float(min(left)), starved_layers=starved, layers=state["layers"],
               n_layers=c.layers, layer_thickness_um=c.thickness_um, n_particles=int(sim.n_particles),
               zone_mm=[(lay.x_f1 - lay.x_f0) * 1e3, lay.width * 1e3], pass_steps=int(steps),
               simulated_pass_time_s=steps * sim.dt, dt_s=sim.dt, wall_time_s=wall, pass_wall_time_s=pass_wall,
               particle_steps_per_s=float(sum(m["n_particles"] * m["pass_steps"] for m in state["layers"])
                                          / max(pass_wall, 1e-9)))
    if starved:
        msg = (f"the layer was starved: supply_left_fraction {min(left):.2f} < {STARVED_BELOW} in layer(s) "
               f"{starved}; the indices are not trustworthy. Raise the supply (--supply-margin, now "
               f"{c.supply_margin:g}, or --heap-height)")
        out["warning"] = msg
        warnings.warn(msg, RuntimeWarning, stacklevel=3)
    return out


def run_spread_case(params: dict, out_dir: str) -> dict:
    """The study layer's simulate function: paper-unit params -> metrics dict (see metrics.json)."""
    c = SpreadConfig.from_dict(dict(params))
    return run_spread(c, out_dir, resume=True, progress=False)
