"""``taichi-dem calibrate``: one free parameter (the cohesion scale) against the experiment, one hold-out speed.

Procedure (every number in the paper's units):

1. **Calibrate.** At the calibration speed (default 100 mm/s, D50 50 µm, V_r/V_s 0.5, roller 40 mm, the
   default spreading case otherwise) run each cohesion scale of ``--scales`` (``hamaker_scale``, the
   asperity factor on Table 1's Hamaker constants) over ``--seeds`` seeds. The bulk density's seed mean
   is interpolated linearly in log(scale) between the two scales that bracket the target (the
   experiment's 579.8 kg/m³); the crossing is the calibrated scale. If no scale reaches the target, the
   closest is reported, with the reason (cohesionless powder packing below it, say).
2. **Hold out.** At the calibrated scale (nothing else retuned), run the calibration speed and the
   hold-out speed (default 140 mm/s; experiment 543.1 kg/m³) on the same seeds: each mean with its 95 %
   interval, and the paired difference rho(140) - rho(100) with its interval (experiment -6.3 %).

Every run is one row of a CSV (default ``studies/data/calibration.csv``): stage, speed, scale, seed,
indices, wall time and the hash of the case's config. A row already there (same stage, speed, scale, seed
and hash) is not run again, so an interrupted ensemble continues where it stopped, and the CSV can be
committed so that anyone can refit without rerunning the DEM. Nothing in the fit imports Taichi.
"""
from __future__ import annotations

import csv
import dataclasses
import hashlib
import json
import math
import os
import time

import numpy as np

COLUMNS = ("stage", "vs_mm_s", "hamaker_scale", "seed", "bulk_density_kg_m3", "bed_density_kg_m3",
           "apparent_density_kg_m3", "density_std_kg_m3", "roughness_um", "coverage", "supply_left_fraction",
           "n_particles", "wall_time_s", "config_hash")
EXPERIMENT = {100.0: (579.8, 70.3), 140.0: (543.1, 66.1)}  # §4: bulk density and its std, kg/m³


def config_hash(c) -> str:
    """Hash of a SpreadConfig without its seed, speed, cohesion scale and output knobs."""
    d = dataclasses.asdict(c)
    for k in ("seed", "vs_mm_s", "hamaker_scale", "frames", "checkpoint_interval", "cache_dir"):
        d.pop(k, None)
    return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:12]


def read_rows(path) -> list[dict]:
    if not os.path.exists(path):
        return []
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    for r in rows:
        for k in COLUMNS:
            if k in ("stage", "config_hash"):
                continue
            v = r.get(k, "")
            r[k] = float(v) if v not in ("", "None", "nan") else float("nan")
    return rows


def append_row(path, row: dict):
    new = not os.path.exists(path)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path, "a", newline="") as f:
        w = csv.writer(f)
        if new:
            w.writerow(COLUMNS)
        w.writerow([_fmt(row.get(k)) for k in COLUMNS])


def _fmt(v):
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def mean_ci(x, level=0.95):
    """Mean and the half-width of its Student-t interval."""
    from scipy import stats

    x = np.asarray([v for v in x if math.isfinite(v)], dtype=float)
    if x.size == 0:
        return float("nan"), float("nan"), 0
    if x.size == 1:
        return float(x[0]), float("nan"), 1
    h = stats.t.ppf(0.5 + level / 2, x.size - 1) * x.std(ddof=1) / math.sqrt(x.size)
    return float(x.mean()), float(h), int(x.size)


def crossing(scales, means, target):
    """Cohesion scale where the mean bulk density crosses ``target``, linear in log(scale) between the
    bracketing scales; (scale, True) or (the closest scale, False) when no pair brackets it."""
    s = np.asarray(scales, float)
    m = np.asarray(means, float)
    order = np.argsort(s)
    s, m = s[order], m[order]
    for i in range(len(s) - 1):
        a, b = m[i] - target, m[i + 1] - target
        if a == 0:
            return float(s[i]), True
        if a * b < 0:
            f = a / (a - b)
            return float(math.exp(math.log(s[i]) + f * (math.log(s[i + 1]) - math.log(s[i])))), True
    if len(s) and m[-1] == target:
        return float(s[-1]), True
    k = int(np.argmin(np.abs(m - target))) if len(s) else 0
    return (float(s[k]) if len(s) else float("nan")), False


def summarize(rows, target=579.8, calib_speed=100.0, hold_speed=140.0) -> dict:
    """The calibration's result from its CSV rows (plain numpy: refit without rerunning the DEM)."""
    cal = [r for r in rows if r["stage"] == "calibrate" and r["vs_mm_s"] == calib_speed]
    scales = sorted({r["hamaker_scale"] for r in cal})
    per_scale = []
    for s in scales:
        m, h, n = mean_ci([r["bulk_density_kg_m3"] for r in cal if r["hamaker_scale"] == s])
        per_scale.append(dict(hamaker_scale=s, bulk_density_kg_m3=m, ci95=h, seeds=n))
    scale, bracketed = crossing([p["hamaker_scale"] for p in per_scale],
                                [p["bulk_density_kg_m3"] for p in per_scale], target)
    out = dict(target_kg_m3=target, scales=per_scale, calibrated_scale=scale, bracketed=bracketed)
    hold = [r for r in rows if r["stage"] == "holdout"]
    if hold:
        s_h = hold[0]["hamaker_scale"]
        by_speed = {}
        for v in sorted({r["vs_mm_s"] for r in hold}):
            rs = [r for r in hold if r["vs_mm_s"] == v]
            res = {}
            for key in ("bulk_density_kg_m3", "bed_density_kg_m3", "apparent_density_kg_m3", "density_std_kg_m3",
                        "roughness_um", "coverage", "supply_left_fraction"):
                m, h, n = mean_ci([r[key] for r in rs])
                res[key] = dict(mean=m, ci95=h, seeds=n)
            exp = EXPERIMENT.get(float(v))
            if exp:
                res["experiment_kg_m3"] = exp[0]
                res["error_pct"] = 100.0 * (res["bulk_density_kg_m3"]["mean"] / exp[0] - 1.0)
            by_speed[v] = res
        out["holdout"] = dict(hamaker_scale=s_h, by_speed=by_speed)
        a = {int(r["seed"]): r["bulk_density_kg_m3"] for r in hold if r["vs_mm_s"] == calib_speed}
        b = {int(r["seed"]): r["bulk_density_kg_m3"] for r in hold if r["vs_mm_s"] == hold_speed}
        pairs = [100.0 * (b[k] / a[k] - 1.0) for k in sorted(set(a) & set(b))]
        if pairs:
            m, h, n = mean_ci(pairs)
            out["holdout"]["paired_change_pct"] = dict(mean=m, ci95=h, pairs=n, experiment=-6.3)
    return out


def run(args) -> dict:
    """Run what is missing from the CSV, then summarize it (writes ``calibration.json`` beside the CSV)."""
    from .spread_run import run_spread
    from .spreading import SpreadConfig

    base = dict(args.set or {})
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    rows = read_rows(args.csv)
    todo = [("calibrate", args.speed, s, seed) for s in args.scales for seed in seeds]
    plan_done = set()

    def key(stage, vs, s, seed, h):
        return (stage, float(vs), float(f"{s:.6g}"), int(seed), h)

    def have(stage, vs, s, seed, h):
        return any(key(r["stage"], r["vs_mm_s"], r["hamaker_scale"], r["seed"], r["config_hash"])
                   == key(stage, vs, s, seed, h) for r in rows)

    def one(stage, vs, s, seed):
        c = SpreadConfig.from_dict(base | dict(vs_mm_s=float(vs), hamaker_scale=float(f"{s:.6g}"), seed=seed,
                                               frames=0, checkpoint_interval=0))
        h = config_hash(c)
        if have(stage, vs, s, seed, h) or (stage, vs, s, seed) in plan_done:
            return
        out = os.path.join(args.out, f"{stage}_v{vs:g}_A{s:.4g}_s{seed}")
        t0 = time.perf_counter()
        m = run_spread(c, out, resume=True, progress=False)
        row = dict(stage=stage, vs_mm_s=float(vs), hamaker_scale=float(f"{s:.6g}"), seed=seed,
                   wall_time_s=time.perf_counter() - t0, config_hash=h) | {k: m.get(k) for k in COLUMNS
                                                                          if k in m}
        append_row(args.csv, row)
        rows.append(read_rows_row(row))
        plan_done.add((stage, vs, s, seed))
        print(f"  {stage} V_s {vs:g} mm/s, scale {s:.4g}, seed {seed}: bulk {m['bulk_density_kg_m3']:.1f} kg/m³ "
              f"({row['wall_time_s']:.0f} s)", flush=True)

    for stage, vs, s, seed in todo:
        one(stage, vs, s, seed)
    res = summarize(rows, args.target, args.speed, args.holdout_speed)
    if not args.no_holdout and math.isfinite(res["calibrated_scale"]):
        s = res["calibrated_scale"]
        for seed in seeds:
            for vs in (args.speed, args.holdout_speed):
                one("holdout", vs, s, seed)
        res = summarize(rows, args.target, args.speed, args.holdout_speed)
    with open(os.path.splitext(args.csv)[0] + ".json", "w") as f:
        json.dump(res, f, indent=2)
    return res


def read_rows_row(row: dict) -> dict:
    r = dict(row)
    for k in COLUMNS:
        if k in ("stage", "config_hash"):
            continue
        v = r.get(k)
        r[k] = float(v) if v is not None else float("nan")
    return r


def report(res: dict) -> str:
    lines = [f"target bulk density {res['target_kg_m3']:.1f} kg/m³ at the calibration speed"]
    for p in res["scales"]:
        lines.append(f"  scale {p['hamaker_scale']:.4g}: {p['bulk_density_kg_m3']:.1f} ± {p['ci95']:.1f} kg/m³ "
                     f"({p['seeds']} seeds)")
    word = "calibrated" if res["bracketed"] else "closest (no scale brackets the target)"
    lines.append(f"{word} hamaker_scale = {res['calibrated_scale']:.4g}")
    h = res.get("holdout")
    if h:
        for v, r in h["by_speed"].items():
            b = r["bulk_density_kg_m3"]
            e = f", experiment {r['experiment_kg_m3']:.1f} ({r['error_pct']:+.1f} %)" if "experiment_kg_m3" in r else ""
            lines.append(f"  V_s {v:g} mm/s: bulk {b['mean']:.1f} ± {b['ci95']:.1f} kg/m³ ({b['seeds']} seeds){e}")
        if "paired_change_pct" in h:
            p = h["paired_change_pct"]
            lines.append(f"  paired change {p['mean']:+.2f} ± {p['ci95']:.2f} % ({p['pairs']} pairs; experiment "
                         f"{p['experiment']:+.1f} %)")
    return "\n".join(lines)


def register(sub):
    p = sub.add_parser(
        "calibrate",
        help="calibrate the cohesion scale against the experiment's bulk density; predict a held-out speed",
        description="Runs the default spreading case at --speed (mm/s) for each cohesion scale of --scales over "
        "--seeds seeds, interpolates the scale whose mean bulk density is --target (kg/m³; the experiment's "
        "579.8 at 100 mm/s), then runs that scale at --speed and --holdout-speed (experiment 543.1 kg/m³ at "
        "140 mm/s) on the same seeds. Every run is a row of --csv; rows already there are not rerun.")
    p.add_argument("--speed", type=float, default=100.0, help="calibration speed V_s in mm/s (default 100)")
    p.add_argument("--holdout-speed", type=float, default=140.0, help="held-out speed in mm/s (default 140)")
    p.add_argument("--target", type=float, default=579.8, help="target bulk density in kg/m³ (default 579.8)")
    p.add_argument("--scales", type=lambda s: [float(x) for x in s.split(",")], default=[0.002, 0.007, 0.02],
                   help="comma-separated cohesion scales to bracket the target (default 0.002,0.007,0.02)")
    p.add_argument("--seeds", type=int, default=8, help="seeds per point (default 8)")
    p.add_argument("--first-seed", type=int, default=0)
    p.add_argument("--csv", default=os.path.join("studies", "data", "calibration.csv"),
                   help="per-run results (appended; default studies/data/calibration.csv)")
    p.add_argument("--out", default=os.path.join("runs", "calibrate"), help="run folders (default runs/calibrate)")
    p.add_argument("--no-holdout", action="store_true", help="stop after the calibration stage")
    p.add_argument("--set", type=_kv, default=None, help="SpreadConfig overrides, key=value,key=value")
    p.set_defaults(func=_main)


def _kv(s: str) -> dict:
    from .spreading import SpreadConfig

    types = {f.name: f.type for f in dataclasses.fields(SpreadConfig)}
    out = {}
    for part in filter(None, s.split(",")):
        k, _, v = part.partition("=")
        k = k.strip()
        if k not in types:
            raise ValueError(f"--set: unknown key {k!r}")
        v = v.strip()
        try:
            out[k] = int(v) if v.lstrip("-").isdigit() else float(v)
        except ValueError:
            out[k] = {"true": True, "false": False}.get(v.lower(), v)
    return out


def _main(args):
    res = run(args)
    print(report(res))
    return 0
