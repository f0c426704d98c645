"""The settled-bed scene (``benchmarks/peers/bed_scene.py``) on the Taichi engine: model, Simulation, settler.

``bed_scene`` defines the scene once for every code (material, box, dt, initial lattice, settling stages); this
module builds the matching ``taichi_dem.Simulation`` and settles the bed with it when no cached bed exists, so
that LIGGGHTS and taichi_dem time the very same bed (``settled_bed``).

Settling with Taichi: one Simulation per ``(steps, gravity factor)`` stage (gravity is compiled into the
kernels); the state, contact history included, is carried from stage to stage with ``checkpoint()`` /
``restore()``, and Taichi is re-initialised between stages so the memory of the finished stage is freed.
``scale != 1`` is a quick, test-only settle (three stages 100 g, 10 g, 1 g with the step counts scaled),
cached in its own folder so it never stands in for the real bed.
"""
from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from benchmarks import common
from benchmarks.peers import bed_scene as scene

ROLLING_ALIASES = {"none": "none", "ct": "constant_torque", "cdt": "constant_torque",
                   "constant_torque": "constant_torque", "epsd": "epsd", "epsd2": "epsd"}
#: our rolling model -> the LIGGGHTS model of the same law
LIGGGHTS_ROLLING = {"epsd": "epsd2", "constant_torque": "cdt"}


TERMS = ("vdw", "charges", "sleep", "half", "colored", "full", "noteam", "serial")


def parse_variant(text: str) -> dict:
    """'epsd', 'constant_torque+vdw', 'epsd+vdw+charges+half', 'none' ... -> dict(rolling, vdw, charges, sleep,
    half, colored).

    ``half``: ``Simulation(pair_list="half")`` (half Verlet list with atomic adds); ``colored``:
    ``pair_list="colored"`` (half list, slab colouring, no atomics); ``full``: ``pair_list="full"``
    (the gather), where the library has them. Without one of them the library's default list.
    ``noteam``: ``Simulation(cpu_team=False)`` (one launch per parallel loop); ``serial``:
    ``cpu_serial=True`` (one thread, many steps per launch). Every term is a keyword of
    :func:`simulation`."""
    parts = [p.strip().lower() for p in text.split("+") if p.strip()]
    if not parts or parts[0] not in ROLLING_ALIASES:
        raise common.ArgumentError(f"variant {text!r}: must start with a rolling model {sorted(ROLLING_ALIASES)}")
    terms = TERMS
    v = {"rolling": ROLLING_ALIASES[parts[0]], **{k: False for k in terms}}
    for p in parts[1:]:
        if p not in terms:
            raise common.ArgumentError(f"variant {text!r}: unknown term {p!r} ({', '.join(terms)})")
        v[p] = True
    v["name"] = "+".join([v["rolling"]] + [k for k in terms if v[k]])
    return v


def model(rolling="epsd", vdw=False, vdw_scale=1.0, g_scale=1.0, **kw):
    """(powder, steel, ContactModel) of the scene: bed_scene's pair parameters, Table 1 Hamaker constants if vdw."""
    import taichi_dem as td

    powder, steel = common.table1(g_scale)
    m = td.ContactModel(rolling=rolling, vdw_scale=vdw_scale, **kw)
    pp, pw = scene.PAIRS[("PA3200", "PA3200")], scene.PAIRS[("PA3200", "steel")]
    m.set_pair(powder, powder, restitution=pp["restitution"], friction=pp["friction"],
               rolling_friction=pp["rolling_friction"], hamaker=common.HAMAKER_PP if vdw else 0.0)
    m.set_pair(powder, steel, restitution=pw["restitution"], friction=pw["friction"],
               rolling_friction=pw["rolling_friction"], hamaker=common.HAMAKER_PW if vdw else 0.0)
    return powder, steel, m


def simulation(positions, *, precision="f64", rolling="epsd", vdw=False, charges=False, sleep=False, half=False,
               colored=False, full=False, noteam=False, serial=False,
               vdw_scale=1.0, dt=scene.DT, gravity_factor=1.0, velocities=None, z_hi=None, radius=scene.RADIUS,
               g_scale=1.0, model_kw=None, charge_sign=1, floor_conducting=True, **sim_kw):
    """The bed scene as a Simulation: periodic x/y box of side ``box_length(N)``, steel floor z = 0, closed top
    ``z_hi`` (default: highest sphere + r + 10 d, as the LIGGGHTS input), Table 1 powder, ``dt`` (s).

    ``charges``: every sphere carries the Table 1 tribo-charge (charge generation factor 0.03), of sign
    ``charge_sign`` (+1, -1 or "random", seeded); ``floor_conducting``: the floor's images (eq. 14; with
    ``long_range`` the grounded platform). ``model_kw``: more ``ContactModel`` options (e.g. the cutoffs).
    ``sleep``: ``taichi_dem.simulation.Sleep()`` defaults; ``half``: ``pair_list="half"`` (where the library has
    them)."""
    import taichi_dem as td

    p = np.asarray(positions, dtype=np.float64)
    n = len(p)
    L = scene.box_length(n)
    if z_hi is None:
        z_hi = float(p[:, 2].max() + radius + 10.0 * scene.DIAMETER)
    p = p.copy()
    p[:, :2] = np.mod(p[:, :2], L)
    p[:, :2] = np.where(p[:, :2] >= L, 0.0, p[:, :2])
    powder, steel, m = model(rolling, vdw, vdw_scale, g_scale, **(model_kw or {}))
    if sleep:
        from taichi_dem.simulation import Sleep  # noqa: F401 -- ImportError where the library has no sleeping

        sim_kw["sleep"] = Sleep()
    if half:
        sim_kw["pair_list"] = "half"
    if colored:
        sim_kw["pair_list"] = "colored"
    if full:
        sim_kw["pair_list"] = "full"
    if noteam:
        sim_kw["cpu_team"] = False
    if serial:
        sim_kw["cpu_serial"] = True
    g = tuple(gravity_factor * c for c in scene.GRAVITY)
    sim = td.Simulation(domain=td.Box(lo=(0.0, 0.0, 0.0), hi=(L, L, z_hi), periodic=(True, True, False)),
                        model=m, gravity=g, dt=dt, precision=precision, **sim_kw)
    sim.add_wall(td.Plane(point=(0, 0, 0), normal=(0, 0, 1), material=steel, conducting=floor_conducting))
    q = None
    if charges:
        from taichi_dem.insertion import charge_from_generation_factor

        q = charge_from_generation_factor(np.full(n, radius), factor=0.03, sign=charge_sign,
                                          rng=np.random.default_rng(0))
    sim.add_particles(position=p, radius=radius, material=powder, velocity=velocities, charge=q)
    return sim


# --------------------------------------------------------------------------------------------- settling
def quick_stages(scale: float):
    """Test-only settle: 100 g, 10 g, 1 g with the step counts of SETTLE_STAGES (jam, ramp, rest) × scale."""
    st = scene.SETTLE_STAGES
    jam, rest = st[0][0], st[-1][0]
    ramp = sum(s for s, _ in st[1:-1])
    return tuple((max(1, int(round(s * scale))), f) for s, f in ((jam, 100.0), (ramp, 10.0), (rest, 1.0)))


def taichi_settler(arch="cpu", scale=1.0, precision="f64", log=print):
    """A ``bed_scene.settled_positions`` settler running the Taichi engine (EPSD rolling, as LIGGGHTS settles;
    coloured half list)."""

    def settle(x0, v0, stages):
        stages = tuple(stages) if scale == 1.0 else quick_stages(scale)
        n = len(x0)
        z_hi = scene.initial_box_height(n) + 10.0 * scene.DIAMETER
        ck = None
        t0 = time.perf_counter()
        done = 0
        total = sum(s for s, _ in stages)
        for steps, factor in stages:
            common.init_taichi(arch)
            sim = simulation(x0, precision=precision, rolling="epsd", gravity_factor=factor, velocities=v0,
                             colored=arch == "cpu",  # the fastest CPU pair list (same physics)
                             z_hi=z_hi, backup_interval=0)
            if ck is not None:
                sim.restore(ck)
            sim.run(steps=steps)
            ck = sim.checkpoint()
            done += steps
            if log and (factor in (100.0, 1.0) or done == total):
                log(f"    settle N={n}: {done}/{total} steps (gravity x{factor:g}), {time.perf_counter() - t0:.0f} s")
        return ck["position"]

    settle.__qualname__ = f"taichi_dem (Taichi {arch}, {precision}{'' if scale == 1.0 else f', quick x{scale:g}'})"
    return settle


def cache_dir(out, scale: float) -> Path:
    base = common.out_dir(out)
    return base if scale == 1.0 else base / f"quick_settle_x{scale:g}"


def tile_bed(positions, n0: int, m: int) -> np.ndarray:
    """The settled bed of ``n0`` spheres repeated m × m times over the periodic x/y footprint: a bed of
    m² n0 spheres in the footprint of side m · box_length(n0) = box_length(m² n0). Every sphere sees
    the neighbours it saw across the small bed's periodic sides, so the tiled bed is settled too."""
    p = np.asarray(positions, dtype=np.float64)
    L0 = scene.box_length(n0)
    L = scene.box_length(n0 * m * m)
    tiles = [p + np.array([a * L0, b * L0, 0.0]) for a in range(m) for b in range(m)]
    out = np.concatenate(tiles)
    out[:, :2] = np.mod(out[:, :2], L)
    return out


def settled_bed(n: int, *, out=None, seed=0, settler="taichi", arch="cpu", scale=1.0, log=print,
                tile_from: int | None = None):
    """Positions of the settled bed of N spheres, from the cache or settled now; returns (positions, settled_by).

    ``tile_from`` = n0: if N = m² n0 (m ≥ 2), tile the settled n0 bed m × m instead (:func:`tile_bed`): a
    1M bed in seconds instead of hours of settling."""
    if tile_from and n > tile_from:
        m = int(round(math.sqrt(n / tile_from)))
        if m >= 2 and m * m * tile_from == n:
            p0, by = settled_bed(tile_from, out=out, seed=seed, settler=settler, arch=arch, scale=scale, log=log)
            return tile_bed(p0, tile_from, m), f"{by}, N={tile_from} tiled {m}x{m}"
    d = cache_dir(out, scale)
    path = scene.settled_cache_path(n, seed, d)
    fn = None
    if not path.exists():
        if settler == "liggghts" and scale == 1.0:
            from benchmarks.peers.liggghts import liggghts_settler

            fn = liggghts_settler(workdir=d / f"liggghts_settle_N{n}_seed{seed}")
        else:
            fn = taichi_settler(arch, scale, log=log)
        if log:
            log(f"  N={n}: no settled bed cached at {path.name}; settling with "
                f"{getattr(fn, 'label', fn.__qualname__)} ({expected_settle_s(n, scale):.0f} s expected)")
    pos = scene.settled_positions(n, seed, cache_dir=d, settler=fn)
    with np.load(path, allow_pickle=False) as z:
        by = str(z["settled_by"]) if "settled_by" in z.files else "?"
    return pos, by


def expected_settle_s(n: int, scale: float = 1.0, rate: float = 4e6) -> float:
    stages = scene.SETTLE_STAGES if scale == 1.0 else quick_stages(scale)
    return n * sum(s for s, _ in stages) / rate + 2.0 * len(stages)


# --------------------------------------------------------------------------------------------- measures
def pairs_xy(positions, L, cutoff):
    """All pairs (i < j) closer than ``cutoff`` with minimum image in x and y (z not periodic); (pairs, d_ij)."""
    from scipy.spatial import cKDTree

    p = np.asarray(positions, dtype=np.float64)
    q = p.copy()
    q[:, :2] = np.mod(q[:, :2], L)
    q[:, :2] = np.where(q[:, :2] >= L, 0.0, q[:, :2])
    q[:, 2] -= q[:, 2].min()
    tree = cKDTree(q, boxsize=[L, L, q[:, 2].max() + 4.0 * cutoff + 1.0])
    pairs = tree.query_pairs(cutoff, output_type="ndarray")
    d = min_image_xy(p[pairs[:, 1]] - p[pairs[:, 0]], L) if len(pairs) else np.zeros((0, 3))
    return pairs, d


def elastic_energy(sim) -> float:
    """Hertz elastic energy (J) stored in the sphere-sphere and sphere-floor (z = 0) overlaps of a bed scene."""
    from taichi_dem.materials import effective_moduli

    s = sim.state()
    x, r = s["position"], s["radius"]
    mats = sim.model.materials
    m_id = s["material"]
    floor = next((w.material for w in sim.walls if getattr(w, "kind", None) == 0
                  and np.allclose(w.normal, (0, 0, 1)) and abs(float(w.point[2])) == 0.0), None)
    L = sim.domain.size[0]
    pairs, d = pairs_xy(x, L, 2.0 * float(r.max()))
    e = 0.0
    if len(pairs):
        i, j = pairs[:, 0], pairs[:, 1]
        ov = r[i] + r[j] - np.linalg.norm(d, axis=1)
        hit = ov > 0
        for a, b in {(int(m_id[p]), int(m_id[q])) for p, q in zip(i[hit], j[hit])}:
            e_star, _ = effective_moduli(mats[a], mats[b])
            sel = hit & (m_id[i] == a) & (m_id[j] == b)
            r_eff = r[i][sel] * r[j][sel] / (r[i][sel] + r[j][sel])
            e += float(np.sum(8.0 / 15.0 * e_star * np.sqrt(r_eff) * ov[sel] ** 2.5))
    if floor is not None:
        ov = r - x[:, 2]
        for a in np.unique(m_id[ov > 0]):
            e_star, _ = effective_moduli(mats[int(a)], floor)
            sel = (ov > 0) & (m_id == a)
            e += float(np.sum(8.0 / 15.0 * e_star * np.sqrt(r[sel]) * ov[sel] ** 2.5))
    return e


def energy(sim, gravity_factor: float = 1.0, elastic: bool = True) -> dict:
    """Kinetic (translation, rotation), gravitational potential (z from the floor) and, with ``elastic``, the
    Hertz elastic energy (J) of a bed.  Tangential and rolling springs are not counted (small in a bed)."""
    s = sim.state()
    m, r = s["mass"], s["radius"]
    ke = 0.5 * float(np.sum(m * np.einsum("ij,ij->i", s["velocity"], s["velocity"])))
    inertia = 0.4 * m * r * r
    kr = 0.5 * float(np.sum(inertia * np.einsum("ij,ij->i", s["angular_velocity"], s["angular_velocity"])))
    g = -scene.GRAVITY[2] * gravity_factor
    pe = float(np.sum(m * g * s["position"][:, 2]))
    el = elastic_energy(sim) if elastic else 0.0
    return {"ke": ke, "ke_rot": kr, "pe": pe, "elastic": el, "total": ke + kr + pe + el,
            "v_max": float(np.sqrt(np.einsum("ij,ij->i", s["velocity"], s["velocity"]).max()))}


def contacts(sim) -> tuple[int, int]:
    """(particle-particle contacts, particle-floor contacts) with overlap > 0."""
    s = sim.state()
    return int(sim.contacts()), int(np.sum(s["position"][:, 2] < s["radius"]))


def mgd(radius=scene.RADIUS) -> float:
    """m g d of one sphere (J): the energy unit of the bed."""
    return scene.particle_mass(radius) * (-scene.GRAVITY[2]) * 2.0 * radius


def rattlers(positions, radius=scene.RADIUS) -> np.ndarray:
    """Mask of spheres without a sphere contact (``coordination_number`` counts) and off the floor."""
    p = np.asarray(positions)
    counts = scene.coordination_number(p, radius, scene.box_length(len(p)), return_counts=True)
    return (counts == 0) & (p[:, 2] > radius * (1 + 1e-4))


def min_image_xy(d: np.ndarray, L: float) -> np.ndarray:
    d = d.copy()
    d[:, :2] -= L * np.round(d[:, :2] / L)
    return d


def hertz_elastic_energy(e_star: float, r_eff: float, overlap: np.ndarray) -> float:
    """Σ 8/15 E* sqrt(R*) δ^{5/2} over the given overlaps (J): the energy stored in Hertz springs."""
    d = np.clip(np.asarray(overlap, dtype=float), 0.0, None)
    return float(8.0 / 15.0 * e_star * math.sqrt(r_eff) * np.sum(d**2.5))
