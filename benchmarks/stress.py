"""``python -m benchmarks stress``: stability stress tests; each case prints PASS/FAIL with its figure.

Cases (``--cases``, default all):

* ``dt``        Simulation refuses dt above ``critical_dt()`` (the Rayleigh time t_R) and accepts dt = t_R; the
                settled bed (``--n`` spheres of ``bed_scene``) run at dt = ``--dt-sweep`` × t_R must stay stable
                with no energy gain (KE + rotational KE + m g z may not rise above its start by more than
                1e-3 N m g d) or stop with a SimulationError, never gain energy silently.  Past the limit
                (``--dt-past``, set behind the guard) the same is reported as INFO.
* ``overlap``   the settled bed with every radius inflated so touching spheres overlap by 1 % and 5 % of r, in
                a closed box (steel floor, steel lid 40 d above the bed): the run survives and no sphere
                moves faster than sqrt(2 E_i / m), E_i the Hertz elastic energy of all initial contacts of
                sphere i (max over spheres).
* ``roller``    a tiny spreading case at V_s = 320 mm/s (Table 2's maximum) and at V_r/V_s = 2.63: the pass
                survives, no sphere faster than 2 (V_s + V_r) + sqrt(2 g H_box), roller/floor penetration < 5 % r.
* ``cohesion``  the settled bed with Table 1 Hamaker constants at vdw_scale = 1 (smooth spheres, pull-off
                ~1500 weights): survives, no sphere faster than sqrt(v_g^2 + 2 (12 W_pp + W_pw) / m), W = the
                work of one vdW contact (A R*/(6 Z0) + F0 δ_eq), v_g = sqrt(2 g z_max).
* ``ratio``     a bidisperse bed with a size ratio of 5 (r = 10 and 50 µm, equal volumes) thrown down and settled:
                survives (no neighbour-list overflow), final sphere overlaps < 5 % of the smaller radius.
* ``gas``       an elastic gas (e = 1, friction 0, rolling none) in a fully periodic box, zero gravity,
                ``--gas-steps`` steps: |E(t) / E(0) - 1| <= 1e-3 for the whole run, E = kinetic + Hertz elastic.
* ``rest``      the settled bed at rest for ``--rest-steps`` (default 1e6) steps. Creep is a steady drift, so it
                is measured over the second half of the run: from mid-run to the end the 99th percentile of
                the displacement of the spheres in contact stays below 0.01 r, their mean vertical drift
                below 0.001 r, and the kinetic energy does not grow. The displacement over the whole run
                after the first 10 % (relaxation), and the last step at which it still grew, are reported.
"""
from __future__ import annotations

import argparse
import math
import time
import traceback

import numpy as np

from benchmarks import bed, common
from benchmarks.peers import bed_scene as scene

NAME = "stress"
ALL = ("dt", "overlap", "roller", "cohesion", "ratio", "gas", "rest")
R = scene.RADIUS
ENERGY_GAIN_TOL = 1e-3   # × N m g d
GAS_TOL = 1e-3
CREEP_P99 = 0.01         # × r
CREEP_MEAN_Z = 0.001     # × r


def add_arguments(p: argparse.ArgumentParser):
    p.add_argument("--cases", default=",".join(ALL), help=f"comma separated, from {','.join(ALL)}")
    p.add_argument("--n", type=int, default=2000, help="spheres of the settled bed (dt, overlap, cohesion, rest)")
    p.add_argument("--steps", type=int, default=20000, help="steps of the dt, overlap and cohesion cases")
    p.add_argument("--chunk", type=int, default=1000, help="steps between samples")
    p.add_argument("--dt-sweep", default="0.15,0.3,0.5,0.75,1.0", help="dt / t_R below and at the limit")
    p.add_argument("--dt-past", default="1.5,2,3", help="dt / t_R past the limit (behind the guard), INFO only")
    p.add_argument("--overlaps", default="0.01,0.05", help="initial overlaps as fractions of r")
    p.add_argument("--roller-set", default="", help="SpreadConfig overrides for the roller cases, key=value,...")
    p.add_argument("--roller-max-steps", type=int, default=0,
                   help="cut the roller pass after this many steps (0: the whole pass)")
    p.add_argument("--ratio-n", type=int, default=3000)
    p.add_argument("--ratio-steps", type=int, default=30000)
    p.add_argument("--gas-n", type=int, default=2000)
    p.add_argument("--gas-steps", type=int, default=200000)
    p.add_argument("--rest-steps", type=int, default=1000000)
    p.add_argument("--precision", choices=["f32", "f64"], default="f64")
    p.add_argument("--arch", choices=["cpu", "gpu"], default="cpu")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--settler", choices=["taichi", "liggghts"], default="taichi")
    p.add_argument("--settle-scale", type=float, default=1.0, help="(tests only) quick settle, cached apart")
    p.add_argument("--out", default=None)
    p.add_argument("--record", action="store_true")
    p.add_argument("--results", default=None)
    p.add_argument("--section", default=None,
                   help="name of the RESULTS.md section to replace (default: stress)")
    p.add_argument("--dry-run", action="store_true")


def _floats(text):
    return [float(s) for s in str(text).split(",") if s.strip()]


def result(case, setting, ok, figure, criterion, detail="", info=False):
    return dict(case=case, setting=setting, result="INFO" if info else ("PASS" if ok else "FAIL"),
                figure=figure, criterion=criterion, detail=detail)


def _err(exc):
    return common.exc_line(exc, 160)


def _bed(args):
    pos, _ = bed.settled_bed(args.n, out=args.out, seed=args.seed, settler=args.settler, arch=args.arch,
                             scale=args.settle_scale)
    return pos


def _fail(args) -> str:
    """Where a case that blows up leaves its last good state: the benchmark's output folder."""
    return str(common.out_dir(args.out))


def _vmax(sim):
    return sim.step, bed.energy(sim, elastic=False)["v_max"]


def run_chunks(sim, steps, chunk, probe):
    """Run ``steps`` in chunks calling ``probe(sim)`` after each; returns (samples, error or None)."""
    samples = [probe(sim)]
    done = 0
    try:
        while done < steps:
            k = min(chunk, steps - done)
            sim.run(steps=k)
            done += k
            samples.append(probe(sim))
    except Exception as exc:  # SimulationError and anything else: the report says what happened
        return samples, exc
    return samples, None


# --------------------------------------------------------------------------------------------- dt
def case_dt(args, traces):
    import taichi_dem as td
    from taichi_dem.errors import SimulationError

    out = []
    pos = _bed(args)
    common.init_taichi(args.arch, keep=True)
    sim = bed.simulation(pos, failure_dir=_fail(args), precision=args.precision, dt=None)
    t_r = sim.critical_dt()
    for f, must_refuse in ((1.01, True), (1.0, False)):
        powder, steel, model = bed.model()
        try:
            s2 = td.Simulation(failure_dir=_fail(args),
                               domain=td.Box(lo=(0, 0, 0), hi=(8 * R, 8 * R, 8 * R), periodic=(True, True, False)),
                               model=model, dt=f * t_r)
            s2.add_particles(position=[[4 * R, 4 * R, 2 * R]], radius=R, material=powder)
            refused, msg = False, "accepted"
        except ValueError as exc:
            refused, msg = True, str(exc).splitlines()[0][:120]
        ok = refused == must_refuse
        out.append(result("dt", f"dt = {f:g} t_R", ok, "refused" if refused else "accepted",
                          "refused" if must_refuse else "accepted", msg))
    unit = args.n * bed.mgd()
    for f, past in [(x, False) for x in _floats(args.dt_sweep)] + [(x, True) for x in _floats(args.dt_past)]:
        setting = f"bed N={args.n}, dt = {f:g} t_R" + (" (past the limit)" if past else "")
        try:
            common.init_taichi(args.arch, keep=True)
            if past:
                sim = bed.simulation(pos, failure_dir=_fail(args), precision=args.precision, dt=None, backup_interval=0)
                sim._dt_user = f * sim.critical_dt()  # behind the guard, as the spreading scene sets dt
            else:
                sim = bed.simulation(pos, failure_dir=_fail(args),
                                     precision=args.precision, dt=f * t_r, backup_interval=0)
            e0 = bed.energy(sim)["total"]
            samples, err = run_chunks(sim, args.steps, args.chunk, lambda s: (s.step, bed.energy(s)))
            gain = max((e["total"] - e0) for _, e in samples[1:]) / unit if len(samples) > 1 else 0.0
            vmax = max(e["v_max"] for _, e in samples)
            traces.setdefault("dt", []).append((f, [s for s, _ in samples],
                                                [(e["total"] - e0) / unit for _, e in samples]))
            if err is not None:
                stopped = isinstance(err, SimulationError)
                detail = f"stopped at step {getattr(err, 'step', '?')}: {_err(err)}"
                ok = stopped and gain <= ENERGY_GAIN_TOL
                out.append(result("dt", setting, ok, f"max (E - E0) {gain:+.2e} N m g d before stopping",
                                  "stable without gain, or SimulationError", detail, info=past))
            else:
                ok = gain <= ENERGY_GAIN_TOL and math.isfinite(gain)
                out.append(result("dt", setting, ok, f"max (E - E0) {gain:+.2e} N m g d, v_max {vmax:.3g} m/s",
                                  f"gain <= {ENERGY_GAIN_TOL:g} N m g d", "ran to the end", info=past))
        except Exception as exc:
            out.append(result("dt", setting, False, "crashed", "stable without gain, or SimulationError", _err(exc),
                              info=past))
    return out


# --------------------------------------------------------------------------------------------- overlap
def case_overlap(args, traces):
    from taichi_dem.materials import effective_moduli

    pos = _bed(args)
    n = len(pos)
    L = scene.box_length(n)
    out = []
    for frac in _floats(args.overlaps):
        setting = f"bed N={n}, overlap {100 * frac:g} % of r"
        try:
            r = R * (1.0 + 0.5 * frac)  # touching spheres (centre distance 2 R) now overlap by frac * R
            p = pos.copy()
            pairs, d = bed.pairs_xy(p, L, 2 * r)
            ov = 2 * r - np.linalg.norm(d, axis=1)
            ov_floor = np.clip(r - p[:, 2], 0, None)
            powder, steel = common.table1()
            e_pp, _ = effective_moduli(powder, powder)
            e_pw, _ = effective_moduli(powder, steel)
            per = np.zeros(n)
            ep = 8.0 / 15.0 * e_pp * math.sqrt(r / 2) * np.clip(ov, 0, None) ** 2.5
            np.add.at(per, pairs[:, 0], ep)
            np.add.at(per, pairs[:, 1], ep)
            per += 8.0 / 15.0 * e_pw * math.sqrt(r) * ov_floor**2.5
            m = scene.particle_mass(r)
            v_bound = float(np.sqrt(2 * per.max() / m))
            common.init_taichi(args.arch, keep=True)
            import taichi_dem as td

            z_hi = float(p[:, 2].max() + r + 40 * scene.DIAMETER)
            sim = bed.simulation(p, failure_dir=_fail(args),
                                 precision=args.precision, radius=r, backup_interval=0, z_hi=z_hi)
            # a closed container: a steel lid just below the top of the box sends the launched spheres back
            floor_steel = sim.walls[0].material  # the model's own steel (the floor's)
            sim.add_wall(td.Plane(point=(0.0, 0.0, z_hi - 0.5 * r), normal=(0.0, 0.0, -1.0), material=floor_steel))
            samples, err = run_chunks(sim, args.steps, args.chunk, _vmax)
            vmax = max(v for _, v in samples)
            traces.setdefault("overlap", []).append((frac, [s for s, _ in samples], [v for _, v in samples]))
            fig = (f"v_max {vmax:.3g} m/s (bound {v_bound:.3g}); initial max overlap {ov.max() / r * 100:.2f} % r, "
                   f"{int((ov > 0).sum())} overlapping pairs")
            ok = err is None and vmax <= v_bound
            out.append(result("overlap", setting, ok, fig, "survives, v_max <= sqrt(2 E_i / m)",
                              "ran to the end" if err is None else _err(err)))
        except Exception as exc:
            out.append(result("overlap", setting, False, "crashed", "survives", _err(exc)))
            traceback.print_exc(limit=3)
    return out


# --------------------------------------------------------------------------------------------- roller
ROLLER_BASE = dict(roller_diameter_mm=4.0, psd="normal", layers=1, layer_thickness_um=100.0, width_mm=0.3,
                   length_mm=0.4, settle_steps=10000, frames=0, checkpoint_interval=0)


class _StopPass(Exception):
    """Raised by the probe once --roller-max-steps pass steps have run."""


def case_roller(args, traces):
    import dataclasses

    from benchmarks.accuracy import parse_overrides
    from taichi_dem.scenes import spreading as sp
    from taichi_dem.scenes.spread_run import run_spread

    out = []
    for vs, ratio in ((320.0, 0.5), (100.0, 2.63)):
        setting = f"tiny spreading case, V_s = {vs:g} mm/s, V_r/V_s = {ratio:g}"
        try:
            kw = dict(ROLLER_BASE, **parse_overrides(args.roller_set), vs_mm_s=vs, ratio=ratio,
                      precision=args.precision, arch=args.arch,
                      cache_dir=str(common.out_dir(args.out) / "stress_supply_cache"))
            names = {f.name for f in dataclasses.fields(sp.SpreadConfig)}
            c = sp.SpreadConfig(**{k: v for k, v in kw.items() if k in names}).validate()
            lay = sp.Layout.of(c)
            common.init_taichi(args.arch, keep=True)
            u = vs * 1e-3 * (1.0 + ratio)
            v_bound = 2.0 * u + math.sqrt(2 * 9.81 * lay.z_hi)
            samples, first = [], {}

            def probe(s, roller, layer, samples=samples, first=first):
                st = s.state()
                v = float(np.sqrt(np.einsum("ij,ij->i", st["velocity"], st["velocity"]).max()))
                x = st["position"]
                rr = st["radius"]
                dxz = np.hypot(x[:, 0] - roller.axis_x(s.time), x[:, 2] - roller.axis_z)
                samples.append((v, float(np.max((rr - (dxz - roller.radius)) / rr)),
                                float(np.max((rr - x[:, 2]) / rr))))
                first.setdefault("step", s.step)
                first["n"] = s.n_particles
                if args.roller_max_steps and s.step - first["step"] >= args.roller_max_steps:
                    raise _StopPass

            m, note, err = {}, "", None
            try:
                m = run_spread(c, str(common.out_dir(args.out) / f"stress_roller_{vs:g}_{ratio:g}"),
                               progress=False, init_taichi=False, on_chunk=probe)
            except _StopPass:
                note = f"; pass cut at {args.roller_max_steps} steps, layer not measured"
            except Exception as exc:  # SimulationError and anything else: the report says what happened
                err = exc
            vmax = max((s[0] for s in samples), default=float("nan"))
            pen = max((max(s[1], s[2]) for s in samples), default=float("nan"))
            fig = (f"v_max {vmax:.3g} m/s (bound {v_bound:.3g}), max penetration {100 * pen:.2f} % r, "
                   f"{first.get('n', 0)} spheres"
                   + (f", {m['pass_steps']} pass steps, bulk density {m['bulk_density_kg_m3']:.0f} kg/m3" if m else ""))
            ok = err is None and vmax <= v_bound and pen < 0.05
            out.append(result("roller", setting, ok, fig,
                              "survives, v_max <= 2 (V_s+V_r) + sqrt(2 g H), penetration < 5 % r",
                              ("ran to the end" + note) if err is None else _err(err)))
        except Exception as exc:
            out.append(result("roller", setting, False, "crashed", "survives", _err(exc)))
            traceback.print_exc(limit=3)
    return out


# --------------------------------------------------------------------------------------------- cohesion
def case_cohesion(args, traces):
    from taichi_dem.materials import effective_moduli

    pos = _bed(args)
    setting = f"bed N={len(pos)}, Table 1 Hamaker constants, vdw_scale = 1"
    try:
        powder, steel = common.table1()
        z0 = 4e-10
        m = scene.particle_mass()
        works = []
        for a, r_eff, (ma, mb) in ((common.HAMAKER_PP, R / 2, (powder, powder)),
                                   (common.HAMAKER_PW, R, (powder, steel))):
            e_star, _ = effective_moduli(ma, mb)
            f0 = a * r_eff / (6 * z0 * z0)
            d_eq = (f0 / (4.0 / 3.0 * e_star * math.sqrt(r_eff))) ** (2.0 / 3.0)
            works.append(a * r_eff / (6 * z0) + f0 * d_eq)
        v_coh = math.sqrt(2 * (12 * works[0] + works[1]) / m)
        v_g = math.sqrt(2 * 9.81 * float(pos[:, 2].max()))
        v_bound = math.hypot(v_coh, v_g)
        common.init_taichi(args.arch, keep=True)
        sim = bed.simulation(pos, failure_dir=_fail(args),
                             precision=args.precision, vdw=True, vdw_scale=1.0, backup_interval=0)
        samples, err = run_chunks(sim, args.steps, args.chunk, lambda s: (s.step, bed.energy(s)))
        vmax = max(e["v_max"] for _, e in samples)
        ke_end, ke_peak = samples[-1][1]["ke"], max(e["ke"] for _, e in samples)
        summ = scene.bed_summary(sim.state()["position"], n=len(pos)) if err is None else {}
        fig = (f"v_max {vmax:.3g} m/s (bound {v_bound:.3g}), KE end/peak {ke_end / max(ke_peak, 1e-300):.2g}, "
               f"vdW cutoff {sim.vdw_cutoff() * 1e9:.0f} nm" + (f", Z {summ['Z']:.2f}" if summ else ""))
        ok = err is None and vmax <= v_bound
        return [result("cohesion", setting, ok, fig, "survives, v_max <= sqrt(v_g^2 + 2 (12 W_pp + W_pw)/m)",
                       "ran to the end" if err is None else _err(err))]
    except Exception as exc:
        traceback.print_exc(limit=3)
        return [result("cohesion", setting, False, "crashed", "survives", _err(exc))]


# --------------------------------------------------------------------------------------------- size ratio
def case_ratio(args, traces):
    import taichi_dem as td
    from taichi_dem.insertion import random_packing

    r_s, r_l = 10e-6, 50e-6
    n = args.ratio_n
    n_l = max(2, int(round(n / 126.0)))  # equal volumes: 125 small per large
    n_s = n - n_l
    setting = f"bidisperse r = 10/50 µm (ratio 5), {n_s} + {n_l} spheres, thrown down at 0.3 m/s"
    try:
        radii = np.concatenate([np.full(n_l, r_l), np.full(n_s, r_s)])
        vol = float(np.sum(4 / 3 * np.pi * radii**3))
        side = max(8 * r_l, (vol / 0.5 / (12 * r_l)) ** 0.5)  # a bed ~12 r_l deep at phi 0.5
        height = max(vol / (0.18 * side * side), 8 * r_l)
        rng = np.random.default_rng(args.seed)
        pos, rad = random_packing((0, 0, 0), (side, side, height), radii, rng, periodic=(True, True, False),
                                  allow_fewer=True)
        powder, steel, model = bed.model(rolling="epsd")
        common.init_taichi(args.arch, keep=True)
        box = td.Box(lo=(0, 0, 0), hi=(side, side, height + 4 * r_l), periodic=(True, True, False))
        sim = td.Simulation(failure_dir=_fail(args),
                            domain=box, model=model, precision=args.precision, backup_interval=0)
        sim.add_wall(td.Plane(point=(0, 0, 0), normal=(0, 0, 1), material=steel))
        vel = np.zeros_like(pos)
        vel[:, 2] = -0.3
        sim.add_particles(position=pos, radius=rad, material=powder, velocity=vel)
        samples, err = run_chunks(sim, args.ratio_steps, args.chunk, _vmax)
        vmax = max(v for _, v in samples)
        st = sim.state()
        x = st["position"]
        pairs, d = bed.pairs_xy(x, side, 2 * r_l)
        worst = 0.0
        if len(pairs):
            ri, rj = st["radius"][pairs[:, 0]], st["radius"][pairs[:, 1]]
            worst = float(np.max((ri + rj - np.linalg.norm(d, axis=1)) / np.minimum(ri, rj)))
        fig = (f"max overlap {100 * worst:.2f} % of the smaller r, v_max {vmax:.3g} m/s, dt {sim.dt:.3g} s, "
               f"K = {getattr(sim._engine, 'K', '?')} list slots")
        ok = err is None and worst < 0.05
        return [result("ratio", setting, ok, fig, "survives, overlaps < 5 % of the smaller r",
                       "ran to the end" if err is None else _err(err))]
    except Exception as exc:
        traceback.print_exc(limit=3)
        return [result("ratio", setting, False, "crashed", "survives", _err(exc))]


# --------------------------------------------------------------------------------------------- elastic gas
def gas_energy(sim, e_star, side) -> dict:
    from scipy.spatial import cKDTree

    s = sim.state()
    x = np.mod(s["position"], side)
    x = np.where(x >= side, 0.0, x)
    ke = 0.5 * float(np.sum(s["mass"] * np.einsum("ij,ij->i", s["velocity"], s["velocity"])))
    kr = 0.5 * float(np.sum(0.4 * s["mass"] * s["radius"] ** 2 *
                            np.einsum("ij,ij->i", s["angular_velocity"], s["angular_velocity"])))
    pairs = cKDTree(x, boxsize=side).query_pairs(2 * R, output_type="ndarray")
    el = 0.0
    if len(pairs):
        d = x[pairs[:, 1]] - x[pairs[:, 0]]
        d -= side * np.round(d / side)
        el = bed.hertz_elastic_energy(e_star, R / 2, 2 * R - np.linalg.norm(d, axis=1))
    return {"ke": ke, "ke_rot": kr, "elastic": el, "total": ke + kr + el}


def case_gas(args, traces):
    import taichi_dem as td
    from taichi_dem.insertion import random_packing
    from taichi_dem.materials import effective_moduli

    n = args.gas_n
    setting = f"elastic gas, {n} spheres, phi 0.2, fully periodic, {args.gas_steps} steps"
    try:
        powder, _ = common.table1()
        side = (n * 4 / 3 * math.pi * R**3 / 0.2) ** (1 / 3)
        rng = np.random.default_rng(args.seed)
        pos, rad = random_packing((0, 0, 0), (side,) * 3, np.full(n, R), rng, periodic=(True, True, True))
        vel = rng.normal(0.0, 0.5, size=(n, 3))
        vel -= vel.mean(axis=0)
        model = td.ContactModel(rolling="none")
        model.set_pair(powder, powder, restitution=1.0, friction=0.0)
        common.init_taichi(args.arch, keep=True)
        sim = td.Simulation(failure_dir=_fail(args),
                            domain=td.Box(lo=(0, 0, 0), hi=(side,) * 3, periodic=(True, True, True)), model=model,
                            gravity=(0, 0, 0), precision=args.precision, backup_interval=0)
        sim.add_particles(position=pos, radius=rad, material=powder, velocity=vel)
        e_star, _ = effective_moduli(powder, powder)
        chunk = max(args.chunk, args.gas_steps // 200)
        samples, err = run_chunks(sim, args.gas_steps, chunk, lambda s: (s.step, gas_energy(s, e_star, side)))
        e0 = samples[0][1]["total"]
        dev = [e["total"] / e0 - 1.0 for _, e in samples]
        traces["gas"] = ([s for s, _ in samples], dev)
        t_sim = args.gas_steps * sim.dt
        v_rms = math.sqrt(np.mean(np.sum(vel**2, axis=1)))
        coll = n * 0.5 * 4 * math.sqrt(math.pi) * 0.2 / (4 / 3 * math.pi) / (2 * R) * v_rms * t_sim  # rough count
        fig = (f"max |E/E0 - 1| {max(abs(d) for d in dev):.2e}, end {dev[-1]:+.2e}; ~{coll:.0f} collisions, "
               f"rotational KE {samples[-1][1]['ke_rot'] / e0:.1e} E0")
        ok = err is None and max(abs(d) for d in dev) <= GAS_TOL
        return [result("gas", setting, ok, fig, f"|E/E0 - 1| <= {GAS_TOL:g}",
                       "ran to the end" if err is None else _err(err))]
    except Exception as exc:
        traceback.print_exc(limit=3)
        return [result("gas", setting, False, "crashed", "energy conserved", _err(exc))]


# --------------------------------------------------------------------------------------------- bed at rest
def case_rest(args, traces):
    pos = _bed(args)
    n = len(pos)
    steps = args.rest_steps
    setting = f"bed N={n} at rest, {steps} steps ({steps * scene.DT * 1e3:g} ms)"
    try:
        common.init_taichi(args.arch, keep=True)
        sim = bed.simulation(pos, failure_dir=_fail(args), precision=args.precision)
        relax = max(1, steps // 10)
        chunk = max(args.chunk, steps // 100)
        sim.run(steps=relax)
        s0 = sim.state()
        x0 = s0["position"]
        moving = ~bed.rattlers(x0)
        e_start = bed.energy(sim)
        L = scene.box_length(n)
        curve = []

        def probe(s):
            x = s.state()["position"]
            d = bed.min_image_xy(x - x0, L)
            dist = np.linalg.norm(d[moving], axis=1)
            curve.append((s.step, float(np.quantile(dist, 0.99)) / R if len(dist) else 0.0))
            return s.step, dist, float(np.mean(d[moving, 2])) if moving.any() else 0.0, bed.energy(s)

        mid = {}

        def probe_mid(s):
            out = probe(s)
            if not mid and s.step >= steps // 2:
                mid["x"], mid["step"] = s.state()["position"], s.step
            return out

        samples, err = run_chunks(sim, steps - relax, chunk, probe_mid)
        _, dist, dz, e_end = samples[-1]
        traces["rest"] = curve
        p99_all = float(np.quantile(dist, 0.99)) / R if len(dist) else 0.0
        grew = [st for (st, a), (_, b_) in zip(curve[:-1], curve[1:]) if b_ - a > 1e-3]
        x_end = sim.state()["position"]
        x_mid = mid.get("x", x0)
        d2 = bed.min_image_xy(x_end - x_mid, L)
        dist2 = np.linalg.norm(d2[moving], axis=1)
        p99 = float(np.quantile(dist2, 0.99)) / R if len(dist2) else 0.0
        dz2 = float(np.mean(d2[moving, 2])) if moving.any() else 0.0
        ke_grew = e_end["ke"] + e_end["ke_rot"] > max(e_start["ke"] + e_start["ke_rot"], 1e-6 * n * bed.mgd())
        fig = (f"second half (steps {mid.get('step', relax)}-{sim.step}): p99 displacement {p99:.2e} r, "
               f"max {float(dist2.max()) / R:.2e} r, mean dz {dz2 / R:+.2e} r; whole run after relaxation: p99 "
               f"{p99_all:.2e} r, mean dz {dz / R:+.2e} r, still growing until step {grew[-1] if grew else relax}; "
               f"KE/particle {(e_end['ke'] + e_end['ke_rot']) / n / bed.mgd():.2e} m g d "
               f"({int((~moving).sum())} rattlers excluded)")
        ok = err is None and p99 <= CREEP_P99 and abs(dz2) / R <= CREEP_MEAN_Z and not ke_grew
        return [result("rest", setting, ok, fig,
                       f"second half: p99 displacement <= {CREEP_P99:g} r, |mean dz| <= {CREEP_MEAN_Z:g} r; "
                       "KE not growing", "ran to the end" if err is None else _err(err))]
    except Exception as exc:
        traceback.print_exc(limit=3)
        return [result("rest", setting, False, "crashed", "no creep", _err(exc))]


CASE_FN = {"dt": case_dt, "overlap": case_overlap, "roller": case_roller, "cohesion": case_cohesion,
           "ratio": case_ratio, "gas": case_gas, "rest": case_rest}
COLUMNS = [("result", "result", ""), ("case", "case", ""), ("setting", "setting", ""), ("figure", "figure", ""),
           ("criterion", "criterion", ""), ("detail", "detail", "")]


def expected_seconds(args, cases) -> float:
    step_bed = 3e-4 * max(args.n, 500) / 2000  # s per step of the bed on 2 CPU cores
    t = 0.0
    if any(c in cases for c in ("dt", "overlap", "cohesion", "rest")):
        path = scene.settled_cache_path(args.n, args.seed, bed.cache_dir(args.out, args.settle_scale))
        if not path.exists():
            t += bed.expected_settle_s(args.n, args.settle_scale)
    per = {"dt": (len(_floats(args.dt_sweep)) + len(_floats(args.dt_past))) * (args.steps * step_bed + 3),
           "overlap": len(_floats(args.overlaps)) * (args.steps * step_bed + 3),
           "roller": 2 * ((ROLLER_BASE["settle_steps"] + (args.roller_max_steps or 120000)) * 1.2e-4 + 5),
           "cohesion": args.steps * step_bed * 1.3 + 3,
           "ratio": args.ratio_steps * 3e-4 * args.ratio_n / 2000 + 5,
           "gas": args.gas_steps * 2.5e-4 * args.gas_n / 2000 + 5,
           "rest": args.rest_steps * step_bed + 5}
    return t + sum(per[c] for c in cases)


def figures(traces, out):
    plt = common.plt()
    paths = []
    panels = [k for k in ("dt", "overlap", "gas", "rest") if traces.get(k)]
    if not panels:
        return paths
    fig, axes = plt.subplots(1, len(panels), figsize=(4.5 * len(panels), 3.8), squeeze=False)
    for ax, k in zip(axes[0], panels):
        if k == "dt":
            for f, s, y in traces["dt"]:
                ax.plot(s, y, label=f"{f:g} t_R")
            ax.set_ylabel("(E - E0) / (N m g d)")
            ax.set_title("dense bed: energy vs dt")
            ax.set_yscale("symlog", linthresh=1e-4)
        elif k == "overlap":
            for f, s, y in traces["overlap"]:
                ax.plot(s, y, label=f"{100 * f:g} % r")
            ax.set_ylabel("max speed (m/s)")
            ax.set_title("initial overlaps")
        elif k == "gas":
            s, y = traces["gas"]
            ax.plot(s, y)
            ax.set_ylabel("E/E0 - 1")
            ax.set_title("elastic gas: energy drift")
        else:
            s, y = zip(*traces["rest"])
            ax.plot(s, y)
            ax.set_ylabel("p99 displacement / r")
            ax.set_title("bed at rest: creep")
        ax.set_xlabel("step")
        ax.grid(True, alpha=0.3)
        if k in ("dt", "overlap"):
            ax.legend(fontsize=7)
    return [common.save_figure(fig, out / "stress.png")]


def run(args, argv=None) -> int:
    out = common.out_dir(args.out)
    cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    bad = [c for c in cases if c not in CASE_FN]
    if bad:
        print(f"stress: unknown case(s) {bad}; choose from {','.join(ALL)}")
        return 2
    print(f"stress: cases {','.join(cases)}; expected duration ~{common.hms(expected_seconds(args, cases))}")
    if args.dry_run:
        return 0
    common.init_taichi(args.arch, keep=True)
    info = common.machine_info()
    t_start = time.perf_counter()
    rows, traces = [], {}
    for c in cases:
        t0 = time.perf_counter()
        try:
            rs = CASE_FN[c](args, traces)
        except Exception as exc:  # e.g. no settled bed
            traceback.print_exc(limit=3)
            rs = [result(c, "-", False, "crashed", "-", _err(exc))]
        for r in rs:
            r["wall_s"] = time.perf_counter() - t0
            print(f"  {r['result']:4s}  {c:8s}  {r['setting']}: {r['figure']}  [{r['criterion']}; {r['detail']}]",
                  flush=True)
        rows += rs
    common.print_table(rows, COLUMNS, "Stability stress tests")
    n_fail = sum(r["result"] == "FAIL" for r in rows)
    n_pass, n_info = (sum(r["result"] == k for r in rows) for k in ("PASS", "INFO"))
    print(f"\n{n_pass} PASS, {n_fail} FAIL, {n_info} INFO")
    csv = common.write_csv(out / "stress.csv", rows)
    figs = figures(traces, out)
    print(f"CSV: {csv}" + "".join(f"\nfigure: {p}" for p in figs))
    print(f"done in {common.hms(time.perf_counter() - t_start)}")
    if args.record:
        body = [__doc__.split("Cases (``--cases``, default all):")[1].strip().replace("``", "`"), "",
                common.markdown_table(rows, COLUMNS[:5]), "", "Figure: `benchmarks/out/stress.png`."]
        p = common.update_results(args.section or NAME, "Stability stress tests", "\n".join(body), info,
                                  common.command_line(NAME, argv), args.results)
        print(f"recorded in {p}")
    return 0
