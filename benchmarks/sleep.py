"""``python -m benchmarks sleep``: does sleeping change the bed-quality indices?

The default spreading case (``taichi_dem.scenes.spreading.SpreadConfig``, overrides with ``--set``) run for
``--seeds`` powder packings, each once without sleeping (``sleep_speed_mm_s = 0``) and once with sleeping
at each threshold of ``--thresholds`` (mm/s; default ``SLEEP_SPEED_MM_S`` = 0.2, the default, for
``sleep_steps`` 2000, wake distance 1 D50). Every arm of a seed runs in this one invocation and pairs
with that seed's run without sleeping. Cases run through the study layer's case runner
(``taichi_dem.study.runner``: a local pool of one-thread workers, results stored per case under
``--out``/sleep_cases, so an interrupted benchmark resumes; ``--collect`` analyses the finished cases
without running any).

A DEM pass is chaotic: one run with and one without sleeping differ as much as two packings of the same
powder, so a single pair of runs says nothing about a 1 % effect. Reported per threshold and index:

* the mean and standard deviation over the seeds, with and without sleeping;
* the paired difference (sleep - no sleep, same seed) in % of the no-sleep mean, its mean and a 95 %
  confidence interval (Student t over the seeds), and the mean of its absolute value;
* the seed-to-seed spread (standard deviation over seeds without sleeping, in % of the mean): the scale
  of the run-to-run noise that any comparison has to beat;
* the pass wall time with and without sleeping (mean ratio = the speed-up);
* "seeds for ±1 %": how many seeds would narrow the 95 % interval to ±1 % at the scatter measured
  (it fits inside ±1 % then only if the mean difference is near 0); "seeds to fit ±1 % at this mean":
  how many would fit it inside ±1 % if the mean difference stayed where it is (the planning figure);
* with ``--chaos NM``: one more run per seed, without sleeping, in which the highest particle is shifted by
  NM nm at the start of the pass (``SpreadConfig.chaos_shift_nm``). The mean |difference| between it and
  the unshifted run is the chaos floor: how far two runs drift apart from a change far below any physical
  scale. If sleeping moves the indices no more than that, its effect is lost in the run's own chaos.

A higher threshold freezes more particles, earlier and faster, so its effect is larger and stands out of
the chaos with fewer seeds. With more than one threshold a second table scales each threshold's
difference linearly to the default threshold: a bound on the default's effect if the effect grows at
least linearly with the threshold, which the scaled rows of two thresholds check.

The verdict for each index is one of: "within 1 %" (the whole 95 % interval inside ±1 %), "differs" (the
interval excludes 0 and leaves ±1 %), or "not resolved" (the interval still straddles ±1 %: more seeds).
A 1 % effect needs of the order of 200 seeds (the seed spread is ~5 % for the density).
"""
from __future__ import annotations

import argparse
import math
import os
import time

import numpy as np

from benchmarks import common

NAME = "sleep"
INDICES = (("bulk_density_kg_m3", "bulk density"), ("apparent_density_kg_m3", "density"),
           ("density_std_kg_m3", "density std"), ("roughness_um", "Ra"), ("coverage", "coverage"))
CASE_S = 300.0  # one default case on one thread of a 2-core machine (s), for the duration estimate


def add_arguments(p: argparse.ArgumentParser):
    p.add_argument("--seeds", type=int, default=6, help="powder packings (seeds K..K+N-1, K = --first-seed)")
    p.add_argument("--first-seed", type=int, default=0, help="first seed K")
    p.add_argument("--thresholds", default=None, metavar="MM_S,...",
                   help="sleeping thresholds in mm/s, each an arm paired with the same no-sleep runs (default: "
                        "sleep_speed_mm_s from --set, else the default 0.2)")
    p.add_argument("--collect", action="store_true",
                   help="run nothing: analyse the cases already finished under --out")
    p.add_argument("--workers", type=int, default=None, help="local pool size (default: CPU count)")
    p.add_argument("--chaos", type=float, default=0.0, metavar="NM",
                   help="also run each seed without sleeping with the highest particle shifted by NM nm at the "
                        "pass start (the chaos floor: how far two runs drift apart from a negligible change)")
    p.add_argument("--chaos-seeds", type=int, default=None, help="shifted runs for the first N seeds only")
    p.add_argument("--set", default="", help="SpreadConfig overrides, key=value,... (e.g. length_mm=0.6)")
    p.add_argument("--out", default=None, help="output folder (default benchmarks/out)")
    p.add_argument("--case-dir", default=None,
                   help="case store (default OUT/sleep_cases): cases are keyed by their whole config, so two "
                        "benchmarks given one store share the runs they have in common (knobs' default "
                        "arm is sleep's default threshold)")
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
        raise common.ArgumentError(f"--set: unknown SpreadConfig field(s) {bad}")
    return out


def parse_thresholds(text, overrides: dict) -> list[float]:
    """``"0.2,2"`` -> [0.2, 2.0]; None -> the one threshold of ``overrides`` (else the default)."""
    from taichi_dem.scenes.spreading import SLEEP_SPEED_MM_S

    if text is None or not str(text).strip():
        v = float(overrides.get("sleep_speed_mm_s") or 0.0)
        return [v if v > 0 else SLEEP_SPEED_MM_S]
    try:
        out = [float(s) for s in str(text).split(",") if s.strip()]
    except ValueError:
        out = []
    if not out or any(not (v > 0 and math.isfinite(v)) for v in out) or len(set(out)) != len(out):
        raise common.ArgumentError(f"--thresholds: {text!r}; allowed: distinct speeds > 0 in mm/s, comma-separated")
    return out


def case_params(seeds: int, overrides: dict, chaos_nm: float = 0.0, chaos_seeds: int | None = None,
                first_seed: int = 0, thresholds=None) -> list[dict]:
    """Seed by seed: a sleeping run per threshold, the run without sleeping, and (``chaos_nm``) the shifted
    run without sleeping: [(K, sleep), (K, no sleep), (K, no sleep, shifted), (K+1, sleep), ...]."""
    from taichi_dem.scenes.spreading import SpreadConfig

    base = SpreadConfig(**{"frames": 0, **overrides})
    speeds = parse_thresholds(None, overrides) if thresholds is None else list(thresholds)
    arms = [dict(sleep_speed_mm_s=float(v)) for v in speeds] + [dict(sleep_speed_mm_s=0.0)]
    shifted = dict(sleep_speed_mm_s=0.0, chaos_shift_nm=float(chaos_nm))
    out = []
    for s in range(first_seed, first_seed + seeds):
        with_chaos = chaos_nm > 0 and (chaos_seeds is None or s < first_seed + chaos_seeds)
        for arm in arms + ([shifted] if with_chaos else []):
            d = base.to_dict()
            d.update(seed=s, **arm)
            out.append({k: v for k, v in d.items() if v is not None})
    return out


def no_sleep_params(overrides: dict, seed: int) -> dict:
    """The case of ``seed`` without sleeping (the reference arm of this benchmark and of ``knobs``)."""
    return next(p for p in case_params(1, overrides, first_seed=seed) if p["sleep_speed_mm_s"] == 0)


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
                mean_abs_pct=float(np.abs(diff).mean()), verdict=verdict,
                seeds_for_1pct=seeds_for(diff, 1.0), seeds_to_fit_1pct=seeds_for(diff, 1.0, at_mean=True))


def seeds_for(diff: np.ndarray, tol: float, at_mean: bool = False) -> float:
    """Seeds at which the 95 % interval of mean(diff) would be ±tol wide, at the scatter measured
    (normal approximation): (1.96 sd / tol)². Whether it then fits inside ±tol depends on the mean.
    ``at_mean``: seeds at which the interval would fit inside ±tol if the mean stayed where it is,
    (1.96 sd / (tol - |mean|))², infinite when |mean| >= tol."""
    if len(diff) < 2:
        return math.nan
    room = tol - abs(float(diff.mean())) if at_mean else tol
    if room <= 0:
        return math.inf
    return math.ceil((1.96 * float(diff.std(ddof=1)) / room) ** 2)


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
                       verdict=p["verdict"], seeds_for_1pct=p["seeds_for_1pct"],
                       seeds_to_fit_1pct=p["seeds_to_fit_1pct"])
        if chaos:
            row["chaos_abs_pct"] = _paired(chaos, key)["mean_abs_pct"]
        rows.append(row)
    t_on = np.array([p[0]["pass_wall_time_s"] for p in pairs], float)
    t_off = np.array([p[1]["pass_wall_time_s"] for p in pairs], float)
    timing = dict(pairs=len(pairs), pass_s_sleep=float(t_on.mean()) if len(pairs) else math.nan,
                  pass_s_nosleep=float(t_off.mean()) if len(pairs) else math.nan, chaos_pairs=len(chaos))
    timing["speedup"] = timing["pass_s_nosleep"] / timing["pass_s_sleep"] if len(pairs) else math.nan
    return rows, timing


def arm_results(done: list[tuple], threshold: float) -> list[tuple]:
    """``done``: (seed, threshold mm/s (0: no sleeping), metrics, shifted) -> the ``analyse`` input of one
    threshold: its sleeping runs, and every run without sleeping (shifted or not)."""
    return [(s, v > 0, m, sh) for s, v, m, sh in done if v == 0 or v == threshold]


COLUMNS = [("threshold", "threshold mm/s", ".3g"), ("index", "index", "s"), ("seeds", "seeds", "d"),
           ("mean_sleep", "mean, sleeping", ".4g"), ("mean_nosleep", "mean, no sleeping", ".4g"),
           ("seed_spread_pct", "seed spread %", ".2f"), ("diff_pct", "paired diff %", "+.2f"),
           ("ci_lo_pct", "95% CI lo %", "+.2f"), ("ci_hi_pct", "95% CI hi %", "+.2f"),
           ("abs_diff_pct", "mean abs diff %", ".2f"), ("chaos_abs_pct", "chaos floor abs diff %", ".2f"),
           ("verdict", "verdict", "s"), ("seeds_for_1pct", "seeds for ±1 %", ".0f"),
           ("seeds_to_fit_1pct", "seeds to fit ±1 % at this mean", ".0f"), ("speedup", "pass speed-up", ".2f")]

DOSE_COLUMNS = [("threshold", "threshold mm/s", ".3g"), ("index", "index", "s"), ("seeds", "seeds", "d"),
                ("diff_pct", "paired diff %", "+.2f"), ("ci_lo_pct", "95% CI lo %", "+.2f"),
                ("ci_hi_pct", "95% CI hi %", "+.2f"), ("scaled_pct", "scaled diff %", "+.3f"),
                ("scaled_lo_pct", "scaled CI lo %", "+.3f"), ("scaled_hi_pct", "scaled CI hi %", "+.3f"),
                ("bound_pct", "bound %", ".3f")]

DOSE_TEXT = """Every threshold against the same runs without sleeping (paired by seed). "Scaled" multiplies the
difference and its interval by (default threshold / threshold): what the effect at the default would be if
it grew linearly with the threshold. It is a bound on the default's effect only if |effect| / threshold does
not fall as the threshold grows (the effect grows at least linearly): then |effect at the default| <=
(default / threshold) x |effect at the threshold|, and "bound" is that with the far end of the 95 %
interval. Two thresholds whose scaled rows agree (or where the lower one's is smaller) are the check."""


def threshold_rows(done: list[tuple], thresholds) -> list[dict]:
    """``analyse`` of every threshold, one row per (threshold, index), with the threshold's pass speed-up."""
    out = []
    for v in thresholds:
        rows, timing = analyse(arm_results(done, v))
        out += [dict(threshold=v, speedup=timing["speedup"], **r) for r in rows]
    return out


def dose_table(rows: list[dict], v_ref: float) -> list[dict]:
    """``threshold_rows`` rows (at least 2 seeds) with the difference and its 95 % interval scaled by
    v_ref / threshold, and the bound (the scaled interval's far end)."""
    out = []
    for r in rows:
        if r["seeds"] < 2:
            continue
        f = v_ref / r["threshold"]
        out.append(dict(threshold=r["threshold"], index=r["index"], seeds=r["seeds"], diff_pct=r["diff_pct"],
                        ci_lo_pct=r["ci_lo_pct"], ci_hi_pct=r["ci_hi_pct"], scaled_pct=f * r["diff_pct"],
                        scaled_lo_pct=f * r["ci_lo_pct"], scaled_hi_pct=f * r["ci_hi_pct"],
                        bound_pct=f * max(abs(r["ci_lo_pct"]), abs(r["ci_hi_pct"]))))
    return out


def _collect(params: list[dict], store_dir) -> list:
    """Finished cases of ``params`` in the case store, without running anything (as run_cases' cases)."""
    from taichi_dem.study import runner

    store = runner.CaseStore(store_dir)
    out = []
    for p in params:
        key = runner.case_key(p, runner.SPREAD_CASE)
        rec = store.load_result(key)
        out.append(runner.CaseResult(key, p, "cached" if rec else "missing", rec["result"] if rec else None,
                                     out_dir=store.case_dir(key)))
    return out


def run_cases(params: list[dict], store_dir, collect: bool, workers: int, description: str) -> list:
    """The cases of ``params`` through the study layer's case runner, or (``collect``) only those
    already finished in the case store."""
    from taichi_dem.study import runner

    if collect:
        return _collect(params, store_dir)
    return runner.run_cases(params, store_dir, runner.SPREAD_CASE, workers=workers, progress=True,
                            description=description).cases


def run(args, argv=None) -> int:
    from taichi_dem.scenes.spreading import SLEEP_SPEED_MM_S

    overrides = parse_overrides(args.set)
    thresholds = parse_thresholds(args.thresholds, overrides)
    if args.seeds < 1 or args.first_seed < 0:
        raise common.ArgumentError("--seeds >= 1 and --first-seed >= 0")
    params = case_params(args.seeds, overrides, args.chaos, args.chaos_seeds, first_seed=args.first_seed,
                         thresholds=thresholds)
    workers = args.workers or max(1, os.cpu_count() or 1)
    est = CASE_S * math.ceil(len(params) / workers)
    print(f"sleep: {len(params)} spreading cases (seeds {args.first_seed}..{args.first_seed + args.seeds - 1} x "
          f"sleeping at {', '.join(f'{v:g}' for v in thresholds)} mm/s and off"
          f"{' / shifted' if args.chaos > 0 else ''}), {workers} workers; "
          f"{'collecting finished cases only' if args.collect else f'expected duration ~{common.hms(est)}'}")
    if args.dry_run:
        return 0
    out = common.out_dir(args.out)
    info = common.machine_info("cpu")
    t0 = time.perf_counter()
    cases = run_cases(params, args.case_dir or out / "sleep_cases", args.collect, workers, "sleep on/off")
    done = [(int(c.params["seed"]), float(c.params["sleep_speed_mm_s"]), c.result,
             bool(c.params.get("chaos_shift_nm"))) for c in cases if c.result is not None]
    for c in cases:
        if c.result is None and not args.collect:
            print(f"  case seed {c.params['seed']} sleep {c.params['sleep_speed_mm_s']}: {c.status}: {c.error}")
    case_rows = [dict(seed=s, sleep_speed_mm_s=v, shifted=int(sh), **{k: m.get(k) for k, _ in INDICES},
                      pass_wall_time_s=m.get("pass_wall_time_s"), n_particles=m.get("n_particles"))
                 for s, v, m, sh in done]
    rows = threshold_rows(done, thresholds)
    dose = dose_table(rows, SLEEP_SPEED_MM_S) if len(thresholds) > 1 else []
    common.print_table(rows, COLUMNS, "Sleeping on/off, paired by seed")
    if dose:
        common.print_table(dose, DOSE_COLUMNS, f"Every threshold, scaled to {SLEEP_SPEED_MM_S} mm/s")
    paths = [common.write_csv(out / "sleep_cases.csv", case_rows), common.write_csv(out / "sleep.csv", rows)]
    if dose:
        paths.append(common.write_csv(out / "sleep_dose.csv", dose))
    print("".join(f"\nwrote {p}" for p in paths))
    for v in thresholds:
        _, timing = analyse(arm_results(done, v))
        print(f"pass wall time at {v:g} mm/s: sleeping {timing['pass_s_sleep']:.1f} s, without "
              f"{timing['pass_s_nosleep']:.1f} s (speed-up {timing['speedup']:.2f}x over {timing['pairs']} seeds)")
    print(f"done in {common.hms(time.perf_counter() - t0)}")
    if args.record:
        body = [__doc__.split("\n\n")[1].replace("``", "`"), "", common.markdown_table(rows, COLUMNS), "",
                f"Pass wall times: {workers} one-thread workers on {os.cpu_count()} cores; the speed-up is the "
                "mean pass time without sleeping over the mean with, over the paired seeds. Per-case values: "
                "`benchmarks/out/sleep_cases.csv`."]
        if dose:
            body += ["", DOSE_TEXT, "", common.markdown_table(dose, DOSE_COLUMNS)]
        p = common.update_results(args.section or NAME, "Sleeping on and off (default spreading case)",
                                  "\n".join(body), info, common.command_line(NAME, argv), args.results)
        print(f"recorded in {p}")
    return 0 if args.collect or all(c.result is not None for c in cases) else 1
