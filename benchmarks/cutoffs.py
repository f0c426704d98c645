"""``python -m benchmarks cutoffs``: run time against error of the Coulomb and van der Waals cutoffs.

Scene: the settled bed of ``benchmarks/peers/bed_scene.py`` (N spheres of 25 µm, periodic x/y, steel floor,
which is a conducting wall). Table 1's Hamaker constants for vdW. For the charges, every sphere carries Table
1's tribo-charge (generation factor 0.03), either all of one sign (``same``: the library's default) or of
random sign (``random``).

Force of a term: the force on every sphere with the term on, minus the force with it off. Both come from
step 0 of the same bed with empty history, so the contact forces cancel to round-off. Error of a cutoff: the
mean of |F - F_ref| over the spheres. It is given relative to the mean |F_ref| and in units of one
sphere's weight m g.

* Coulomb (eq. 13, pairs closer than the cutoff, minimum image; eq. 14, each sphere's own image in the
  floor while its height is under the cutoff). There are two references, both summed on the host:
  - ``model``: the same two equations with no cutoff. Every periodic image pair within ``R0`` is summed
    directly. The rest is added as a layer uniform in x and y: beyond a sphere of radius R0 it gives
    E_z(z_i) = (2 pi k / L^2) sum_j q_j g(z_i - z_j), where g(u) = u / R0 for |u| < R0 and sign(u)
    otherwise; the x and y parts cancel.
  - ``grounded``: the floor as a grounded conductor. Every sphere j has an image -q_j at -z_j that acts
    on every sphere, not only on j. It is summed the same way.
  The reference's own uncertainty is the change of its mean |F| when R0 drops to 0.75 R0. The host also
  repeats the kernel's truncated sum; the column ``kernel/host`` gives the largest relative difference.
  ``err with layer term``: the kernel's sum plus the same uniform layer beyond the cutoff (the
  reference's formula with R0 = the cutoff), against the ``model`` reference: what a mean-field term
  would leave.
* Long range (``ContactModel(long_range=SlabEwald())``, :mod:`taichi_dem.longrange`), with the floor a
  grounded platform (against ``grounded``) and with the floor not conducting (against eq. 13 alone, no
  image: the same host sum without eq. 14). That reference is exact for like charges (the layer beyond
  R0 is nearly uniform) but not for random signs, whose lateral fluctuations beyond R0 it drops (its
  per-sphere change from 0.75 R0 is printed); ``err vs converged`` compares with the same split sum on
  the host at tight settings (4 d_max or just under half the box, mesh 0.35, gap 2). ``held``: the
  force the engine holds ``refresh_steps - 1`` steps after its last refresh, against a fresh evaluation
  at the same positions (after the timed steps).
* vdW (eq. 11-12), with the spreading case's asperity factor (``--vdw-scale`` 0.007): the reference is the
  kernel itself at ``--vdw-ref`` µm (the force falls as 1/h^2). ``auto`` is the library's default cutoff,
  where the force falls to 1 % of the smallest sphere's weight.

Cost: wall time per step over ``--steps`` steps, after a warm-up, next to the same bed without the term, and
the list builds in those steps (forces that move the bed make the lists rebuild more often).
"""
from __future__ import annotations

import argparse
import math
import time

import numpy as np

from benchmarks import bed, common
from benchmarks.peers import bed_scene as scene
from taichi_dem.longrange import K_COULOMB  # 1/(4 pi eps0); imports no Taichi

NAME = "cutoffs"

COLUMNS = [("term", "term", "s"), ("charges", "charges", "s"), ("cutoff", "cutoff", "s"),
           ("us_per_step", "us/step", ".0f"), ("cost", "time / no term", ".2f"),
           ("rebuilds", "list builds", "d"),
           ("ref_mean_mg", "mean abs F_ref / mg", ".3g"), ("err_rel", "err / mean abs F_ref", ".3g"),
           ("err_mg", "err / mg", ".3g"),
           ("err_max_mg", "max err / mg", ".3g"), ("err_layer_mg", "err with layer term / mg", ".3g"),
           ("err_grounded_mg", "err vs grounded / mg", ".3g"),
           ("kernel_vs_host", "kernel/host", ".1e"), ("err_conv_rel", "err vs converged / mean", ".2g"),
           ("err_held_rel", "held / fresh - 1", ".2g"),
           ("status", "status", "s")]


def add_arguments(p: argparse.ArgumentParser):
    p.add_argument("--n", type=int, default=5000, help="spheres in the settled bed")
    p.add_argument("--coulomb", default="1.5,2,3,5,8",
                   help="Coulomb cutoffs, centre distance in largest diameters (the default is 3)")
    p.add_argument("--vdw", default="auto,0.1,0.26,1",
                   help="vdW cutoffs, surface gap in µm; auto = the library's default (1 %% of the weight)")
    p.add_argument("--vdw-ref", type=float, default=5.0, help="vdW reference cutoff, µm")
    p.add_argument("--vdw-scale", type=float, default=0.007,
                   help="Hamaker force factor (the spreading case's asperity reduction; 1 = smooth spheres)")
    p.add_argument("--signs", default="same,random", help="charge signs: same (+1 each), random")
    p.add_argument("--long-range", default="grounded,open",
                   help="long-range rows: grounded (the floor a grounded platform), open (no images); '' for none")
    p.add_argument("--refresh", type=int, default=None, help="SlabEwald.refresh_steps (default: the library's)")
    p.add_argument("--r0", type=float, default=None,
                   help="host reference radius, diameters (default: just under half the box side)")
    p.add_argument("--steps", type=int, default=1000, help="timed steps per setting")
    p.add_argument("--settle-scale", type=float, default=1.0, help="test-only quick settle (x step counts)")
    p.add_argument("--out", default=None)
    p.add_argument("--record", action="store_true")
    p.add_argument("--results", default=None)
    p.add_argument("--section", default=None, help=f"RESULTS.md section name (default: {NAME})")
    p.add_argument("--dry-run", action="store_true")


def _list(text, kind=float):
    try:
        return [v if v == "auto" else kind(v) for v in (t.strip() for t in text.split(",")) if v]
    except ValueError as exc:
        raise common.ArgumentError(f"cutoffs: cannot read {text!r}: {exc}") from None


# --------------------------------------------------------------------------------------------- host sums
def coulomb_host(pos, q, radius, L, r0, *, grounded=False, cutoff=None, own_image=True, chunk=400):
    """Coulomb + floor-image force on every sphere (N, 3), summed on the host.

    ``cutoff``: the kernel's truncation (pairs and own image closer than it); otherwise every pair
    (and, ``grounded``, every image) within ``r0`` plus the uniform-layer far field beyond r0.
    ``own_image=False``: no eq. 14 (a floor that does not conduct)."""
    from scipy.spatial import cKDTree

    n = len(pos)
    p = pos.copy()
    p[:, :2] = np.mod(p[:, :2], L)
    p[:, :2] = np.where(p[:, :2] >= L, 0.0, p[:, :2])
    src, qs = p, q
    if grounded:  # every sphere's image -q at -z, felt by all
        src = np.vstack([p, p * (1.0, 1.0, -1.0)])
        qs = np.concatenate([q, -q])
    reach = cutoff if cutoff is not None else r0
    zspan = 4.0 * (np.abs(src[:, 2]).max() + reach) + 1.0
    shift = np.array([0.0, 0.0, zspan / 2.0])
    tree = cKDTree(src + shift, boxsize=[L, L, zspan])
    f = np.zeros((n, 3))
    for a in range(0, n, chunk):
        sub = cKDTree(p[a:a + chunk] + shift, boxsize=[L, L, zspan])
        m = sub.sparse_distance_matrix(tree, reach, output_type="ndarray")
        i, j = m["i"] + a, m["j"]
        keep = j != i  # no self pair (in ``grounded``, a sphere's own image j = i + n is one)
        i, j = i[keep], j[keep]
        d = bed.min_image_xy(src[j] - p[i], L)
        dist = np.linalg.norm(d, axis=1)
        rs = radius[i] + radius[j % n]
        mag = -K_COULOMB * q[i] * qs[j] / np.maximum(dist, rs) ** 2  # eq. 13 (clamped inside contact)
        for c in range(3):
            f[:, c] += np.bincount(i, weights=mag * d[:, c] / dist, minlength=n)
    h = p[:, 2]
    if not grounded and own_image:  # eq. 14, own image only (in ``grounded`` it is one of the pairs)
        img = K_COULOMB * q * q / (2.0 * np.maximum(h, radius)) ** 2
        f[:, 2] -= img * (h < cutoff) if cutoff is not None else img
    if cutoff is None:  # the layer beyond r0, uniform in x and y
        for a in range(0, n, chunk):
            u = h[a:a + chunk, None] - src[None, :, 2]
            g = np.where(np.abs(u) < r0, u / r0, np.sign(u))
            f[a:a + chunk, 2] += 2.0 * math.pi * K_COULOMB * q[a:a + chunk] * (g @ qs) / (L * L)
    return f


# --------------------------------------------------------------------------------------------- runs
def _term_force(pos, *, steps, **kw):
    """(force at step 0, wall time per step, list rebuilds in the timed steps, the Simulation) of the bed
    with these ``bed.simulation`` options."""
    from benchmarks.throughput import until_path_chosen

    common.init_taichi("cpu")
    sim = bed.simulation(pos, backup_interval=0, **kw)
    sim.run(steps=0)
    f = sim.state()["force"].copy()
    sim.run(steps=max(1, steps // 10))  # compile and warm
    until_path_chosen(sim)  # no path probe in the timed steps
    n0 = sim.n_rebuilds
    with common.Stopwatch() as t:
        sim.run(steps=steps)
    return f, t.s / steps, sim.n_rebuilds - n0, sim


def _mean(f):
    """Mean length of the per-sphere force vectors (N, 3)."""
    return np.linalg.norm(f, axis=1).mean()


def _weight():
    return scene.particle_mass() * (-scene.GRAVITY[2])


def _errors(f, ref, mg):
    e = np.linalg.norm(f - ref, axis=1)
    return dict(err_rel=e.mean() / _mean(ref), err_mg=e.mean() / mg, err_max_mg=e.max() / mg)


def coulomb_rows(pos, args, log=print):
    n = len(pos)
    L = scene.box_length(n)
    d = scene.DIAMETER
    rad = np.full(n, scene.RADIUS)
    mg = _weight()
    r0 = (args.r0 or math.floor(0.49 * L / d)) * d
    if r0 >= 0.5 * L:
        raise common.ArgumentError(f"cutoffs: --r0 must be under half the box side ({0.5 * L / d:.1f} diameters)")
    base, t0, nr0, _ = _term_force(pos, steps=args.steps)
    from taichi_dem.insertion import charge_from_generation_factor

    rows = []
    for sign in _list(args.signs, str):
        if sign not in ("same", "random"):
            raise common.ArgumentError(f"cutoffs: --signs must be same or random, got {sign!r}")
        s = 1 if sign == "same" else "random"
        q = charge_from_generation_factor(rad, factor=0.03, sign=s, rng=np.random.default_rng(0))
        ref = coulomb_host(pos, q, rad, L, r0)
        ref_small = coulomb_host(pos, q, rad, L, 0.75 * r0)
        grd = coulomb_host(pos, q, rad, L, r0, grounded=True)
        unc = abs(_mean(ref) / _mean(ref_small) - 1.0)
        unc_each = _mean(ref - ref_small) / _mean(ref)
        ref_mg, grd_mg = _mean(ref) / mg, _mean(grd) / mg
        log(f"  charges {sign}: reference mean |F| = {ref_mg:.3g} mg (R0 = {r0 / d:.0f} d; {unc:.2%} from "
            f"R0 x 0.75, per sphere {unc_each:.2%}), grounded {grd_mg:.3g} mg")
        rows.append(dict(term="coulomb", charges=sign, cutoff="reference", ref_change=unc, ref_change_each=unc_each,
                         ref_mean_mg=ref_mg,
                         grounded_mean_mg=grd_mg, err_grounded_mg=_mean(ref - grd) / mg, status="ok"))
        for c in _list(args.coulomb):
            row = dict(term="coulomb", charges=sign, cutoff=f"{c:g} d_max", ref_mean_mg=ref_mg)
            try:
                cut = c * d
                fq, tq, nr, _ = _term_force(pos, steps=args.steps, charges=True, charge_sign=s,
                                            model_kw=dict(coulomb_cutoff=cut))
                fq -= base
                host = coulomb_host(pos, q, rad, L, r0, cutoff=cut)
                layer = coulomb_host(pos, q, rad, L, cut)  # the pairs within the cutoff + the layer beyond it
                row.update(us_per_step=tq * 1e6, cost=tq / t0, rebuilds=nr, **_errors(fq, ref, mg),
                           err_layer_mg=_mean(layer - ref) / mg, err_grounded_mg=_mean(fq - grd) / mg,
                           kernel_vs_host=float(np.abs(fq - host).max() / np.abs(host).max()), status="ok")
            except Exception as exc:  # a benchmark reports, never stops
                row["status"] = f"error: {common.exc_line(exc, 160)}"
            log(f"    {sign} {row['cutoff']}: " + ", ".join(f"{k} {common.fmt(row.get(k))}" for k in
                                                          ("us_per_step", "err_mg", "err_grounded_mg", "status")))
            rows.append(row)
        refs = dict(grounded=lambda g=grd: g, open=lambda c=q: coulomb_host(pos, c, rad, L, r0, own_image=False))
        rows += long_range_rows(pos, q, s, sign, refs, args, base, t0, mg, log)
    return rows, base, t0, nr0


def long_range_rows(pos, q, s, sign, refs, args, base, t0, mg, log=print):
    """One row per platform kind of ``--long-range``: error against its reference (``refs[kind]()``, summed
    only for the kinds asked for), cost, held-force drift. ``base``: the bed's force without charges (the
    floor's conduction does not change it)."""
    from taichi_dem.longrange import SlabEwald, slab_forces

    lr = SlabEwald() if args.refresh is None else SlabEwald(refresh_steps=args.refresh)
    L = scene.box_length(len(pos))
    p = pos.copy()
    p[:, :2] = np.mod(p[:, :2], L)
    tight = SlabEwald(cutoff_diameters=min(4.0, 0.49 * L / scene.DIAMETER), mesh=0.35, gap=2.0).parameters(
        scene.DIAMETER)
    rows = []
    for kind in _list(args.long_range, str):
        if kind not in refs:
            raise common.ArgumentError(f"cutoffs: --long-range takes grounded and open, got {kind!r}")
        ref = refs[kind]()
        row = dict(term="long range", charges=sign, cutoff=f"{kind}, {lr.cutoff_diameters:g} d + mesh, "
                   f"every {lr.refresh_steps}", ref_mean_mg=_mean(ref) / mg)
        try:
            f, tq, nr, sim = _term_force(pos, steps=args.steps, charges=True, charge_sign=s,
                                         floor_conducting=kind == "grounded", model_kw=dict(long_range=lr))
            sim.run(steps=lr.refresh_steps - sim.step % lr.refresh_steps - 1)  # the longest-held force
            held = sim._far_force.copy()
            sim._refresh_far()
            fresh = sim._far_force
            conv = slab_forces(p, q, np.full(len(p), scene.RADIUS), (0.0, 0.0, 0.0), (L, L, 1.0),
                               floor=0.0 if kind == "grounded" else None, **tight)
            row.update(us_per_step=tq * 1e6, cost=tq / t0, rebuilds=nr, **_errors(f - base, ref, mg),
                       err_conv_rel=_mean(f - base - conv) / _mean(conv),
                       err_held_rel=_mean(held - fresh) / _mean(fresh), status="ok")
        except Exception as exc:  # a benchmark reports, never stops
            row["status"] = f"error: {common.exc_line(exc, 160)}"
        log(f"    {sign} long range {kind}: " + ", ".join(f"{k} {common.fmt(row.get(k))}" for k in
                                                       ("us_per_step", "cost", "err_rel", "err_held_rel", "status")))
        rows.append(row)
    return rows


def vdw_rows(pos, args, base, t0, log=print):
    """``base``: the force without either term (from :func:`coulomb_rows`), ``t0`` its step time."""
    mg = _weight()
    ref, _, _, _ = _term_force(pos, steps=1, vdw=True, vdw_scale=args.vdw_scale,
                               model_kw=dict(vdw_cutoff=args.vdw_ref * 1e-6))
    ref -= base
    rows = []
    for c in _list(args.vdw):
        row = dict(term="vdw", charges="-", cutoff="auto" if c == "auto" else f"{c:g} µm",
                   ref_mean_mg=_mean(ref) / mg)
        try:
            kw = {} if c == "auto" else dict(vdw_cutoff=c * 1e-6)
            fv, tv, nr, sim = _term_force(pos, steps=args.steps, vdw=True, vdw_scale=args.vdw_scale, model_kw=kw)
            fv -= base
            if c == "auto":
                row["cutoff"] = f"auto ({sim.vdw_cutoff() * 1e6:.3g} µm)"
            row.update(us_per_step=tv * 1e6, cost=tv / t0, rebuilds=nr, **_errors(fv, ref, mg), status="ok")
        except Exception as exc:
            row["status"] = f"error: {common.exc_line(exc, 160)}"
        log(f"    vdW {row['cutoff']}: " + ", ".join(f"{k} {common.fmt(row.get(k))}" for k in
                                                 ("us_per_step", "err_mg", "status")))
        rows.append(row)
    return rows


def figure(rows: list[dict], out):
    """Error (in m g) against the step time over the step without the term, one curve per term and sign."""
    have = [r for r in rows if r.get("status") == "ok" and r.get("cost") and r.get("err_mg") is not None]
    if not have:
        return []
    plt = common.plt()
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    curves = [("coulomb", "same", "err_mg", "Coulomb, like charges"),
              ("coulomb", "same", "err_layer_mg", "Coulomb, like charges + layer term (host)"),
              ("coulomb", "random", "err_mg", "Coulomb, random signs"), ("vdw", "-", "err_mg", "vdW")]
    for term, sign, key, label in curves:
        pts = [(r["cost"], r[key], r["cutoff"]) for r in have  # in the order of the cutoffs
               if r["term"] == term and r["charges"] == sign and (r.get(key) or 0.0) > 0.0]
        if not pts:
            continue
        ax.plot([p[0] for p in pts], [p[1] for p in pts], "o-", label=label)
        for x, y, c in pts:
            ax.annotate(c, (x, y), fontsize=6, textcoords="offset points", xytext=(4, 3))
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("wall time per step / step without the term")
    ax.set_ylabel("mean force error / particle weight")
    ax.grid(True, alpha=0.3, which="both")
    ax.legend(fontsize=7)
    ax.set_title("settled bed: cutoff error against cost", fontsize=9)
    return [common.save_figure(fig, out / "cutoffs.png")]


def expected_seconds(args) -> float:
    per = 3.0 + args.n * args.steps * 1.1 * 2e-7
    settle = bed.expected_settle_s(args.n, args.settle_scale)
    per_sign = len(_list(args.coulomb)) * 3 + len(_list(args.long_range, str)) * 2
    return settle + per * (2 + len(_list(args.vdw)) + len(_list(args.signs, str)) * per_sign)


def run(args, argv=None) -> int:
    out = common.out_dir(args.out)
    print(f"cutoffs: settled bed N={args.n}; expected duration ~{common.hms(expected_seconds(args))} "
          "(the Coulomb settings cost several times the plain step)")
    if args.dry_run:
        return 0
    common.init_taichi("cpu")
    info = common.machine_info()
    t_start = time.perf_counter()
    pos, by = bed.settled_bed(args.n, out=args.out, scale=args.settle_scale)
    rows, base, t0, nb0 = coulomb_rows(pos, args)
    rows = [dict(term="none", charges="-", cutoff="-", us_per_step=t0 * 1e6, cost=1.0, rebuilds=nb0,
                 status="ok")] + rows
    rows += vdw_rows(pos, args, base, t0)
    common.print_table(rows, COLUMNS, f"Cutoffs, settled bed N={args.n} (settled by {by})")
    paths = [common.write_csv(out / "cutoffs.csv", rows), *figure(rows, out)]
    print("".join(f"\nwrote {p}" for p in paths))
    print(f"done in {common.hms(time.perf_counter() - t_start)}")
    if args.record:
        refs = [r for r in rows if r["cutoff"] == "reference"]
        lines = [f"Settled bed of `benchmarks/peers/bed_scene.py`, N = {args.n} (settled by {by}), f64, EPSD "
                 f"rolling; Table 1 charges (factor 0.03) and Hamaker constants (vdW x {args.vdw_scale:g}); "
                 f"{args.steps} timed steps per "
                 "setting. Force of a term = force with it minus without, at step 0; error = mean |F - F_ref| "
                 "over the spheres. Coulomb reference: eq. 13-14 with no cutoff (host sum, far layer as a "
                 "continuum); `err vs grounded`: against the floor as a grounded conductor (every sphere's "
                 "image acts on all). Long range: `ContactModel(long_range=SlabEwald())` against the grounded "
                 "reference (floor conducting) or eq. 13 alone (`open`: floor not conducting), and against the "
                 "same split sum at tight settings (`err vs converged`); `held`: the force held refresh_steps - 1 "
                 f"steps against a fresh one. vdW reference: the kernel at {args.vdw_ref:g} µm. Figure "
                 "`benchmarks/out/cutoffs.png`.", ""]
        for r in refs:
            lines.append(f"* charges {r['charges']}: reference mean |F| {r['ref_mean_mg']:.3g} mg "
                         f"(changes {r['ref_change']:.2%} at 0.75 R0, per sphere {r['ref_change_each']:.2%}); "
                         "grounded-floor mean |F| "
                         f"{r['grounded_mean_mg']:.3g} mg, the two differ by {r['err_grounded_mg']:.3g} mg")
        lines += ["", common.markdown_table([r for r in rows if r["cutoff"] != "reference"], COLUMNS)]
        p = common.update_results(args.section or NAME, "Run time against error: the long-range cutoffs",
                                  "\n".join(lines), info, common.command_line(NAME, argv), args.results)
        print(f"recorded in {p}")
    return 0
