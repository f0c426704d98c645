"""``python -m benchmarks sleep``: does sleeping change the bed-quality indices? (issue 4)

The default spreading case (``taichi_dem.scenes.spreading.SpreadConfig``, overrides with ``--set``) run for
``--seeds`` powder packings, each once with sleeping (the default thresholds: ``sleep_speed_mm_s`` 0.2 for
``sleep_steps`` 2000, wake distance 1 D50) and once without (``sleep_speed_mm_s = 0``). Cases run through the
study layer's case runner (``taichi_dem.study.runner``: a local pool of one-thread workers, results stored
per case under ``--out``/sleep_cases, so an interrupted benchmark resumes).

A DEM pass is chaotic: one run with and one without sleeping differ as much as two packings of the same
powder, so a single pair of runs says nothing about a 1 % effect. Reported per index:

* the mean and standard deviation over the seeds, with and without sleeping;
* the paired difference (sleep - no sleep, same seed) in % of the no-sleep mean, its mean and a 95 %
  confidence interval (Student t over the seeds);
* the seed-to-seed spread (standard deviation over seeds without sleeping, in % of the mean) — the scale
  of the run-to-run noise that any comparison has to beat;
* the pass wall time with and without sleeping (mean ratio = the speed-up).

The verdict for each index is one of: "within 1 %" (the whole 95 % interval inside ±1 %), "differs" (the
interval excludes 0 and leaves ±1 %), or "not resolved" (the interval still straddles ±1 %: more seeds).
"""
from __future__ import annotations

import argparse
import math
import os
import time

import numpy as np

from benchmarks import common

NAME = "sleep"
INDICES = (("apparent_density_kg_m3", "density"), ("density_std_kg_m3", "density std"),
           ("roughness_um", "Ra"), ("coverage", "coverage"))
CASE_S = 300.0  # one default case on one thread of this machine (s), for the duration estimate


def add_arguments(p: argparse.ArgumentParser):
    p.add_argument("--seeds", type=int, default=6, help="powder packings (seeds 0..N-1)")
    p.add_argument("--workers", type=int, default=None, help="local pool size (default: CPU count)")
    p.add_argument("--set", default="", help="SpreadConfig overrides, key=value,... (e.g. length_mm=0.6)")
    p.add_argument("--out", default=None, help="output folder (default benchmarks/out)")
    p.add_argument("--record", action="store_true", help="update this benchmark's section of RESULTS.md")
    p.add_argument("--results", default=None, help="RESULTS.md to update (default benchmarks/RESULTS.md)")
    p.add_argument("--section", default=None, help="RESULTS.md section name (default: sleep)")
    p.add_argument("--dry-run", action="store_true", help="print the cases and the expected duration only")


def parse_overrides(text: str) -> dict:
    """``key=value,...`` -> SpreadConfig overrides (unknown keys refused)."""
    from benchmarks.accuracy import parse_overrides as parse
    from taichi_dem.scenes.spreading import SpreadConfig

    out = parse(text)
    bad = sorted(set(out) - set(SpreadConfig.__dataclass_fields__))
    if bad:
        raise ValueError(f"--set: unknown SpreadConfig field(s) {bad}")
    return out


def case_params(seeds: int, overrides: dict) -> list[dict]:
    """[(seed 0, sleep), (seed 0, no sleep), (seed 1, sleep), ...] as SpreadConfig dicts."""
    from taichi_dem.scenes.spreading import SpreadConfig

    base = SpreadConfig(**{"frames": 0, **overrides})
    sleep_speed = base.sleep_speed_mm_s if base.sleep_speed_mm_s > 0 else SpreadConfig().sleep_speed_mm_s
    out = []
    for s in range(seeds):
        for speed in (sleep_speed, 0.0):
            d = base.to_dict()
            d.update(seed=s, sleep_speed_mm_s=speed)
            out.append({k: v for k, v in d.items() if v is not None})
    return out


def t95(dof: int) -> float:
    from scipy import stats

    return float(stats.t.ppf(0.975, dof)) if dof >= 1 else math.inf


def analyse(results: list[tuple[int, bool, dict]]) -> tuple[list[dict], dict]:
    """``results``: (seed, sleeping, metrics) for finished cases -> (rows per index, timing summary)."""
    by_seed: dict[int, dict[bool, dict]] = {}
    for seed, sleeping, m in results:
        by_seed.setdefault(seed, {})[sleeping] = m
    pairs = [(v[True], v[False]) for _, v in sorted(by_seed.items()) if True in v and False in v]
    rows = []
    for key, label in INDICES:
        on = np.array([p[0][key] for p in pairs], float)
        off = np.array([p[1][key] for p in pairs], float)
        n = len(pairs)
        row = dict(index=label, seeds=n)
        if n == 0:
            rows.append(row)
            continue
        ref = float(off.mean())
        diff = 100.0 * (on - off) / ref
        half = t95(n - 1) * diff.std(ddof=1) / math.sqrt(n) if n > 1 else math.inf
        lo, hi = float(diff.mean() - half), float(diff.mean() + half)
        if -1.0 <= lo and hi <= 1.0:
            verdict = "within 1 %"
        elif (lo > 0 or hi < 0) and (lo > 1.0 or hi < -1.0):
            verdict = "differs"
        else:
            verdict = "not resolved"
        row.update(mean_sleep=float(on.mean()), mean_nosleep=ref,
                   sd_sleep=float(on.std(ddof=1)) if n > 1 else math.nan,
                   sd_nosleep=float(off.std(ddof=1)) if n > 1 else math.nan,
                   seed_spread_pct=100.0 * float(off.std(ddof=1)) / ref if n > 1 else math.nan,
                   diff_pct=float(diff.mean()), ci_lo_pct=lo, ci_hi_pct=hi, verdict=verdict)
        rows.append(row)
    t_on = np.array([p[0]["pass_wall_time_s"] for p in pairs], float)
    t_off = np.array([p[1]["pass_wall_time_s"] for p in pairs], float)
    timing = dict(pairs=len(pairs), pass_s_sleep=float(t_on.mean()) if len(pairs) else math.nan,
                  pass_s_nosleep=float(t_off.mean()) if len(pairs) else math.nan)
    timing["speedup"] = timing["pass_s_nosleep"] / timing["pass_s_sleep"] if len(pairs) else math.nan
    return rows, timing


COLUMNS = [("index", "index", "s"), ("seeds", "seeds", "d"), ("mean_sleep", "mean, sleeping", ".4g"),
           ("mean_nosleep", "mean, no sleeping", ".4g"), ("seed_spread_pct", "seed spread %", ".2f"),
           ("diff_pct", "paired diff %", "+.2f"), ("ci_lo_pct", "95% CI lo %", "+.2f"),
           ("ci_hi_pct", "95% CI hi %", "+.2f"), ("verdict", "verdict", "s")]


def run(args, argv=None) -> int:
    from taichi_dem.study import runner

    overrides = parse_overrides(args.set)
    params = case_params(args.seeds, overrides)
    workers = args.workers or max(1, os.cpu_count() or 1)
    est = CASE_S * math.ceil(len(params) / workers)
    print(f"sleep: {len(params)} spreading cases ({args.seeds} seeds x sleeping on/off), {workers} workers; "
          f"expected duration ~{common.hms(est)}")
    if args.dry_run:
        return 0
    out = common.out_dir(args.out)
    info = common.machine_info("cpu")
    t0 = time.perf_counter()
    rep = runner.run_cases(params, out / "sleep_cases", runner.SPREAD_CASE, workers=workers,
                           progress=True, description="sleep on/off")
    done = [(int(c.params["seed"]), c.params["sleep_speed_mm_s"] > 0, c.result) for c in rep.cases
            if c.result is not None]
    for c in rep.cases:
        if c.result is None:
            print(f"  case seed {c.params['seed']} sleep {c.params['sleep_speed_mm_s']}: {c.status}: {c.error}")
    rows, timing = analyse(done)
    common.print_table(rows, COLUMNS, "Sleeping on/off, paired by seed")
    print(f"pass wall time: sleeping {timing['pass_s_sleep']:.1f} s, without {timing['pass_s_nosleep']:.1f} s "
          f"(speed-up {timing['speedup']:.2f}x over {timing['pairs']} seeds)")
    csv_rows = [dict(seed=s, sleeping=int(on), **{k: m.get(k) for k, _ in INDICES},
                     pass_wall_time_s=m.get("pass_wall_time_s"), n_particles=m.get("n_particles")) for s, on, m in done]
    print(f"CSV: {common.write_csv(out / 'sleep_cases.csv', csv_rows)}")
    print(f"done in {common.hms(time.perf_counter() - t0)}")
    if args.record:
        body = [__doc__.split("\n\n")[1].replace("``", "`"), "", common.markdown_table(rows, COLUMNS), "",
                f"Pass wall time (one thread per case): {timing['pass_s_sleep']:.1f} s with sleeping, "
                f"{timing['pass_s_nosleep']:.1f} s without, speed-up {timing['speedup']:.2f}x "
                f"(mean over {timing['pairs']} seeds). Per-case values: `benchmarks/out/sleep_cases.csv`."]
        p = common.update_results(args.section or NAME, "Sleeping on and off (default spreading case)",
                                  "\n".join(body), info, common.command_line(NAME, argv), args.results)
        print(f"recorded in {p}")
    return 0 if all(c.result is not None for c in rep.cases) else 1
