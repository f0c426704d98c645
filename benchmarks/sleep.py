"""``python -m benchmarks sleep``: does sleeping change the bed-quality indices? (issue 4)

The default spreading case (``taichi_dem.scenes.spreading.SpreadConfig``, overrides with ``--set``) run for
``--seeds`` powder packings, each once with sleeping (``sleep_speed_mm_s`` from ``--set``, else
``SLEEP_SPEED_MM_S`` = 0.2, the default, for ``sleep_steps`` 2000, wake distance 1 D50) and once
without (``sleep_speed_mm_s = 0``). Cases run through the
study layer's case runner (``taichi_dem.study.runner``: a local pool of one-thread workers, results stored
per case under ``--out``/sleep_cases, so an interrupted benchmark resumes).

A DEM pass is chaotic: one run with and one without sleeping differ as much as two packings of the same
powder, so a single pair of runs says nothing about a 1 % effect. Reported per index:

* the mean and standard deviation over the seeds, with and without sleeping;
* the paired difference (sleep - no sleep, same seed) in % of the no-sleep mean, its mean and a 95 %
  confidence interval (Student t over the seeds), and the mean of its absolute value;
* the seed-to-seed spread (standard deviation over seeds without sleeping, in % of the mean) — the scale
  of the run-to-run noise that any comparison has to beat;
* the pass wall time with and without sleeping (mean ratio = the speed-up);
* with ``--chaos NM``: a third run per seed, without sleeping, in which the highest particle is shifted by
  NM nm at the start of the pass (``SpreadConfig.chaos_shift_nm``). The mean |difference| between it and
  the unshifted run is the chaos floor: how far two runs drift apart from a change far below any physical
  scale. If sleeping moves the indices no more than that, its effect is lost in the run's own chaos.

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
    p.add_argument("--chaos", type=float, default=0.0, metavar="NM",
                   help="also run each seed without sleeping with the highest particle shifted by NM nm at the "
                        "pass start (the chaos floor: how far two runs drift apart from a negligible change)")
    p.add_argument("--chaos-seeds", type=int, default=None, help="shifted runs for the first N seeds only")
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


def case_params(seeds: int, overrides: dict, chaos_nm: float = 0.0, chaos_seeds: int | None = None) -> list[dict]:
    """[(seed 0, sleep), (seed 0, no sleep), (seed 0, no sleep, shifted) if chaos_nm, (seed 1, sleep), ...]."""
    from taichi_dem.scenes.spreading import SLEEP_SPEED_MM_S, SpreadConfig

    base = SpreadConfig(**{"frames": 0, **overrides})
    sleep_speed = base.sleep_speed_mm_s if base.sleep_speed_mm_s > 0 else SLEEP_SPEED_MM_S
    arms = [dict(sleep_speed_mm_s=sleep_speed), dict(sleep_speed_mm_s=0.0)]
    shifted = dict(sleep_speed_mm_s=0.0, chaos_shift_nm=float(chaos_nm))
    out = []
    for s in range(seeds):
        with_chaos = chaos_nm > 0 and (chaos_seeds is None or s < chaos_seeds)
        for arm in arms + ([shifted] if with_chaos else []):
            d = base.to_dict()
            d.update(seed=s, **arm)
            out.append({k: v for k, v in d.items() if v is not None})
    return out


def t95(dof: int) -> float:
    from scipy import stats

    return float(stats.t.ppf(0.975, dof)) if dof >= 1 else math.inf


def _paired(pairs, key):
    """Paired differences (a - b) in % of mean(b), their mean, 95 % CI, mean |diff| and a verdict."""
    a = np.array([p[0][key] for p in pairs], float)
    b = np.array([p[1][key] for p in pairs], float)
    n = len(pairs)
    ref = float(b.mean())
    diff = 100.0 * (a - b) / ref
    half = t95(n - 1) * diff.std(ddof=1) / math.sqrt(n) if n > 1 else math.inf
    lo, hi = float(diff.mean() - half), float(diff.mean() + half)
    if -1.0 <= lo and hi <= 1.0:
        verdict = "within 1 %"
    elif (lo > 0 or hi < 0) and (lo > 1.0 or hi < -1.0):
        verdict = "differs"
    else:
        verdict = "not resolved"
    return dict(mean_a=float(a.mean()), mean_b=ref, sd_b=float(b.std(ddof=1)) if n > 1 else math.nan,
                diff_pct=float(diff.mean()), ci_lo_pct=lo, ci_hi_pct=hi,
                mean_abs_pct=float(np.abs(diff).mean()), verdict=verdict)


def analyse(results: list[tuple]) -> tuple[list[dict], dict]:
    """``results``: (seed, sleeping, metrics) or (seed, sleeping, metrics, shifted) for finished cases ->
    (rows per index, timing summary). Rows compare sleeping with not sleeping, paired by seed; with shifted
    runs also the chaos floor (shifted vs unshifted, both without sleeping)."""
    by_seed: dict[int, dict[str, dict]] = {}
    for r in results:
        seed, sleeping, m = r[:3]
        arm = "shift" if len(r) > 3 and r[3] else ("on" if sleeping else "off")
        by_seed.setdefault(seed, {})[arm] = m
    pairs = [(v["on"], v["off"]) for _, v in sorted(by_seed.items()) if "on" in v and "off" in v]
    chaos = [(v["shift"], v["off"]) for _, v in sorted(by_seed.items()) if "shift" in v and "off" in v]
    rows = []
    for key, label in INDICES:
        row = dict(index=label, seeds=len(pairs))
        if pairs:
            p = _paired(pairs, key)
            row.update(mean_sleep=p["mean_a"], mean_nosleep=p["mean_b"],
                       seed_spread_pct=100.0 * p["sd_b"] / p["mean_b"], diff_pct=p["diff_pct"],
                       ci_lo_pct=p["ci_lo_pct"], ci_hi_pct=p["ci_hi_pct"], abs_diff_pct=p["mean_abs_pct"],
                       verdict=p["verdict"])
        if chaos:
            row["chaos_abs_pct"] = _paired(chaos, key)["mean_abs_pct"]
        rows.append(row)
    t_on = np.array([p[0]["pass_wall_time_s"] for p in pairs], float)
    t_off = np.array([p[1]["pass_wall_time_s"] for p in pairs], float)
    timing = dict(pairs=len(pairs), pass_s_sleep=float(t_on.mean()) if len(pairs) else math.nan,
                  pass_s_nosleep=float(t_off.mean()) if len(pairs) else math.nan, chaos_pairs=len(chaos))
    timing["speedup"] = timing["pass_s_nosleep"] / timing["pass_s_sleep"] if len(pairs) else math.nan
    return rows, timing


COLUMNS = [("index", "index", "s"), ("seeds", "seeds", "d"), ("mean_sleep", "mean, sleeping", ".4g"),
           ("mean_nosleep", "mean, no sleeping", ".4g"), ("seed_spread_pct", "seed spread %", ".2f"),
           ("diff_pct", "paired diff %", "+.2f"), ("ci_lo_pct", "95% CI lo %", "+.2f"),
           ("ci_hi_pct", "95% CI hi %", "+.2f"), ("abs_diff_pct", "mean abs diff %", ".2f"),
           ("chaos_abs_pct", "chaos floor abs diff %", ".2f"), ("verdict", "verdict", "s")]


def run(args, argv=None) -> int:
    from taichi_dem.study import runner

    overrides = parse_overrides(args.set)
    params = case_params(args.seeds, overrides, args.chaos, args.chaos_seeds)
    workers = args.workers or max(1, os.cpu_count() or 1)
    est = CASE_S * math.ceil(len(params) / workers)
    print(f"sleep: {len(params)} spreading cases ({args.seeds} seeds x sleeping on/off"
          f"{' / shifted' if args.chaos > 0 else ''}), {workers} workers; "
          f"expected duration ~{common.hms(est)}")
    if args.dry_run:
        return 0
    out = common.out_dir(args.out)
    info = common.machine_info("cpu")
    t0 = time.perf_counter()
    rep = runner.run_cases(params, out / "sleep_cases", runner.SPREAD_CASE, workers=workers,
                           progress=True, description="sleep on/off")
    done = [(int(c.params["seed"]), c.params["sleep_speed_mm_s"] > 0, c.result, bool(c.params.get("chaos_shift_nm")))
            for c in rep.cases if c.result is not None]
    for c in rep.cases:
        if c.result is None:
            print(f"  case seed {c.params['seed']} sleep {c.params['sleep_speed_mm_s']}: {c.status}: {c.error}")
    rows, timing = analyse(done)
    common.print_table(rows, COLUMNS, "Sleeping on/off, paired by seed")
    print(f"pass wall time: sleeping {timing['pass_s_sleep']:.1f} s, without {timing['pass_s_nosleep']:.1f} s "
          f"(speed-up {timing['speedup']:.2f}x over {timing['pairs']} seeds)")
    csv_rows = [dict(seed=s, sleeping=int(on), shifted=int(sh), **{k: m.get(k) for k, _ in INDICES},
                     pass_wall_time_s=m.get("pass_wall_time_s"), n_particles=m.get("n_particles"))
                for s, on, m, sh in done]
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
