"""``python -m benchmarks knobs``: run time against error of the default spreading case's speed knobs, over seeds.

One run of the default spreading case cannot show the error a speed knob costs: shifting one particle by
1 pm at the start of the pass moves the indices by 1-62 % (``python -m benchmarks sleep --chaos``), so a
knob's effect is measured as a difference of ensemble means. For each of ``--seeds`` powder packings this
runs the default case with sleeping off and, beside it, every setting of ``--knobs`` (for example
``dt_fraction=0.35`` or ``precision=f32``; settings separated by ``;``; ``shear_modulus_scale=0.1`` is the
stiffness scaling of common DEM practice: the powder's G x 0.1, and so a dt 3.2 times longer at the same
fraction of the Rayleigh time). Each setting's run pairs by seed with the default's run of this
invocation. Reported per setting and index:

* the paired difference (setting - default, same seed) in % of the default's mean, with its 95 %
  confidence interval (Student t over the seeds) and the verdict ("within 1 %", "differs", "not resolved");
* the cost: the setting's median pass wall time over the default's (medians, so that a run slowed by
  other work on the machine does not set the ratio);
* for a dt setting (only ``dt_fraction`` changed, f != f0 = the default's), a bound on the error that the
  default's own dt carries against dt -> 0: if the error grows as C dt^p with p >= 1, then
  |E(f0)| <= f0 / |f - f0| x |E(f) - E(f0)|, and "bound" takes the far end of the 95 % interval.
  Two dt settings whose bounds agree are the check of that assumption. A coarse dt gives the tighter
  bound at a lower cost: at f = 0.35 the factor is 0.75, at f = 0.1 it is 3.

The whole case runs at the setting: the supply is settled at it as well (the supply cache is keyed by dt
and precision). Cases run through the study layer's case runner (a local pool of one-thread workers;
finished cases are kept under ``--out``/knob_cases, so an interrupted benchmark resumes; ``--collect``
analyses what it finished without running anything).
"""
from __future__ import annotations

import argparse
import math
import os
import time

import numpy as np

from benchmarks import common, sleep

NAME = "knobs"
INDICES = sleep.INDICES
CASE_S = 300.0  # one default case without sleeping on one thread of a 2-core machine (s), for the estimate
DEFAULT = "default"


def add_arguments(p: argparse.ArgumentParser):
    p.add_argument("--knobs", default="dt_fraction=0.35;dt_fraction=0.25;precision=f32;shear_modulus_scale=0.1;"
                   "shear_modulus_scale=0.01",
                   help="settings, ';' between settings, each key=value,... of SpreadConfig")
    p.add_argument("--seeds", type=int, default=6, help="powder packings (seeds K..K+N-1), each run at the "
                   "default and at every setting")
    p.add_argument("--first-seed", type=int, default=0, help="first seed K")
    p.add_argument("--set", default="", help="SpreadConfig overrides of the default case, key=value,...")
    p.add_argument("--workers", type=int, default=None, help="local pool size (default: CPU count)")
    p.add_argument("--collect", action="store_true", help="analyse the finished cases only, run nothing")
    p.add_argument("--out", default=None, help="output folder (default benchmarks/out)")
    p.add_argument("--case-dir", default=None,
                   help="case store (default OUT/knob_cases): cases are keyed by their whole config, so two "
                        "benchmarks given one store share the runs they have in common (knobs' default "
                        "arm is sleep's default threshold)")
    p.add_argument("--record", action="store_true", help="update this benchmark's section of RESULTS.md")
    p.add_argument("--results", default=None, help="RESULTS.md to update (default benchmarks/RESULTS.md)")
    p.add_argument("--section", default=None, help="RESULTS.md section name (default: knobs)")
    p.add_argument("--dry-run", action="store_true", help="print the cases and the expected duration only")


def plan(overrides: dict, knobs: list[dict], seeds: range) -> tuple[list[dict], list[str]]:
    """The cases in run order and each one's setting ("default" for the default's runs): seed by seed, the
    default first, so that an interrupted run leaves whole seeds and both arms are timed throughout."""
    params, settings = [], []
    for s in seeds:
        params += [default_params(overrides, s)] + [knob_params(overrides, k, s) for k in knobs]
        settings += [DEFAULT] + [label(k) for k in knobs]
    return params, settings


def parse_knobs(text: str) -> list[dict]:
    """``"dt_fraction=0.35;precision=f32"`` -> [{dt_fraction: 0.35}, {precision: 'f32'}] (unknown keys refused)."""
    out = [sleep.parse_overrides(part) for part in text.split(";") if part.strip()]
    if not out:
        raise common.ArgumentError("--knobs: no setting; allowed: key=value,... of SpreadConfig, ';' between")
    return out


def label(knob: dict) -> str:
    return ", ".join(f"{k}={v}" for k, v in knob.items())


def default_params(overrides: dict, seed: int) -> dict:
    """The default case without sleeping for ``seed``."""
    return sleep.no_sleep_params(overrides, seed)


def knob_params(overrides: dict, knob: dict, seed: int) -> dict:
    from taichi_dem.scenes.spreading import SpreadConfig

    d = {**default_params(overrides, seed), **knob}
    return {k: v for k, v in SpreadConfig(**d).validate().to_dict().items() if v is not None}


def pairs_for(runs: list[tuple[str, int, dict]], setting: str) -> list[tuple[dict, dict]]:
    """``runs``: (setting, seed, metrics) of the finished cases -> (setting's run, default's run) for every
    seed that has both, in seed order."""
    by = {(name, seed): m for name, seed, m in runs}
    seeds = sorted({seed for name, seed, _ in runs if name == setting})
    return [(by[(setting, s)], by[(DEFAULT, s)]) for s in seeds if (DEFAULT, s) in by]


def cost_ratio(runs: list[tuple[str, int, dict]], setting: str) -> tuple[float, int, int]:
    """Median pass time of the setting's runs over that of the default's runs (medians, so that a run slowed
    by other work on the machine does not set the ratio). Returns (ratio, setting runs, default runs)."""
    ta = [m["pass_wall_time_s"] for name, _, m in runs if name == setting]
    tb = [m["pass_wall_time_s"] for name, _, m in runs if name == DEFAULT]
    if not ta or not tb:
        return math.nan, len(ta), len(tb)
    return float(np.median(ta) / np.median(tb)), len(ta), len(tb)


def dt_bound_factor(knob: dict, f0: float) -> float:
    """f0 / |f - f0| for a setting that changes dt_fraction only, else nan."""
    if set(knob) != {"dt_fraction"} or float(knob["dt_fraction"]) == f0:
        return math.nan
    return f0 / abs(float(knob["dt_fraction"]) - f0)


def analyse(runs: list[tuple[str, int, dict]], knobs: list[dict], overrides: dict) -> list[dict]:
    """One row per (setting, index): the paired difference against the default, its interval, verdict,
    cost and (dt settings) the bound on the default's dt error."""
    from taichi_dem.scenes.spreading import SpreadConfig

    f0 = SpreadConfig(**overrides).dt_fraction
    out = []
    for knob in knobs:
        pairs = pairs_for(runs, label(knob))
        ratio, n_a, n_b = cost_ratio(runs, label(knob))
        fac = dt_bound_factor(knob, f0)
        for key, name in INDICES:
            row = dict(setting=label(knob), index=name, seeds=len(pairs), cost=ratio, timed=f"{n_a}/{n_b}")
            if len(pairs) >= 2:
                p = sleep._paired(pairs, key)
                row.update(mean_knob=p["mean_a"], mean_default=p["mean_b"], diff_pct=p["diff_pct"],
                           ci_lo_pct=p["ci_lo_pct"], ci_hi_pct=p["ci_hi_pct"], verdict=p["verdict"],
                           bound_pct=fac * max(abs(p["ci_lo_pct"]), abs(p["ci_hi_pct"])))
            out.append(row)
    return out


def layer_rows(cases: list, settings: list[str], knobs: list[dict]) -> list[dict]:
    """Per setting (the default first): the built bed's bulk density, the top layer's eq. 15 density and
    its mean surface height (``metrics.json`` of each run); means and standard deviations over the runs."""
    groups: dict[str, list[dict]] = {DEFAULT: []}
    groups.update({label(k): [] for k in knobs})
    for name, c in zip(settings, cases):
        if c.result is not None:
            groups[name].append(c.result)
    out = []
    for name, ms in groups.items():
        row = dict(setting=name, runs=len(ms))
        for key in ("bulk_density_kg_m3", "apparent_density_kg_m3", "layer_height_um"):
            v = np.array([m.get(key, math.nan) for m in ms], float)
            row[key] = float(v.mean()) if len(v) else math.nan
            row[key + "_sd"] = float(v.std(ddof=1)) if len(v) > 1 else math.nan
        out.append(row)
    return out


LAYER_COLUMNS = [("setting", "setting", "s"), ("runs", "runs", "d"),
                 ("bulk_density_kg_m3", "bulk density", ".1f"), ("bulk_density_kg_m3_sd", "sd", ".1f"),
                 ("apparent_density_kg_m3", "top layer eq. 15", ".1f"),
                 ("apparent_density_kg_m3_sd", "sd", ".1f"), ("layer_height_um", "top layer height µm", ".1f"),
                 ("layer_height_um_sd", "sd", ".1f")]

COLUMNS = [("setting", "setting", "s"), ("index", "index", "s"), ("seeds", "seeds", "d"),
           ("mean_knob", "mean, setting", ".4g"), ("mean_default", "mean, default", ".4g"),
           ("diff_pct", "paired diff %", "+.2f"), ("ci_lo_pct", "95% CI lo %", "+.2f"),
           ("ci_hi_pct", "95% CI hi %", "+.2f"), ("verdict", "verdict", "s"), ("cost", "pass time / default", ".2f"),
           ("timed", "runs timed", "s"), ("bound_pct", "bound on default's dt error %", ".2f")]


def figure(rows: list[dict], out):
    """One panel per index: paired difference (95 % interval) against the cost, each knob a curve."""
    have = [r for r in rows if math.isfinite(r.get("diff_pct", math.nan)) and math.isfinite(r.get("cost", math.nan))]
    if not have:
        return []
    plt = common.plt()
    fig, axes = plt.subplots(1, len(INDICES), figsize=(4 * len(INDICES), 3.6))
    for ax, (_, name) in zip(axes, INDICES):
        pts = [r for r in have if r["index"] == name]
        for knob in sorted({r["setting"].split("=")[0] for r in pts}):
            c = [(r["cost"], r["diff_pct"], r["ci_lo_pct"], r["ci_hi_pct"], r["setting"]) for r in pts
                 if r["setting"].split("=")[0] == knob]
            c = sorted(c + [(1.0, 0.0, 0.0, 0.0, "")])  # the default
            ax.errorbar([t[0] for t in c], [t[1] for t in c], yerr=[[t[1] - t[2] for t in c], [t[3] - t[1] for t in c]],
                        fmt="o-", capsize=3, label=knob)
            for t in c:
                ax.annotate(t[4].split("=", 1)[-1], (t[0], t[1]), fontsize=6, textcoords="offset points",
                            xytext=(4, 3))
        ax.axhline(0.0, color="k", lw=0.5)
        ax.axhspan(-1.0, 1.0, color="g", alpha=0.08)
        ax.set_xscale("log")
        ax.set_xlabel("pass wall time / default")
        ax.set_ylabel(f"{name}: setting - default (%)")
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle("default spreading case: paired difference (95 % interval) against cost; default at (1, 0)")
    return [common.save_figure(fig, out / "knobs_spread.png")]


def run(args, argv=None) -> int:
    overrides = sleep.parse_overrides(args.set)
    knobs = parse_knobs(args.knobs)
    if args.seeds < 1 or args.first_seed < 0:
        raise common.ArgumentError("--seeds >= 1 and --first-seed >= 0")
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    params, settings = plan(overrides, knobs, seeds)
    workers = args.workers or max(1, os.cpu_count() or 1)
    steps = sum(0.15 / p["dt_fraction"] * math.sqrt(p.get("shear_modulus_scale") or 1.0) for p in params)  # dt ~ G^-1/2
    cost = steps * CASE_S / workers
    print(f"knobs: {len(params)} spreading cases (the default and {len(knobs)} settings x seeds "
          f"{seeds.start}..{seeds.stop - 1}), {workers} workers; "
          f"{'collecting finished cases only' if args.collect else f'expected duration ~{common.hms(cost)}'}")
    if args.dry_run:
        return 0
    out = common.out_dir(args.out)
    info = common.machine_info("cpu")
    t0 = time.perf_counter()
    cases = sleep.run_cases(params, args.case_dir or out / "knob_cases", args.collect, workers, "spreading knobs")
    for c in cases:
        if c.result is None and not args.collect:
            print(f"  case {c.params.get('seed')} {c.params.get('dt_fraction')} {c.params.get('precision')}: "
                  f"{c.status}: {c.error}")
    runs = [(name, int(c.params["seed"]), c.result) for name, c in zip(settings, cases) if c.result is not None]
    rows = analyse(runs, knobs, overrides)
    common.print_table(rows, COLUMNS, "Each setting against the default (no sleeping), paired by seed")
    layers = layer_rows(cases, settings, knobs)
    common.print_table(layers, LAYER_COLUMNS, "The layer's height and own density (final states)")
    case_rows = [dict(setting=name, seed=seed, **{k: m.get(k) for k, _ in INDICES},
                      pass_wall_time_s=m.get("pass_wall_time_s"), n_particles=m.get("n_particles"))
                 for name, seed, m in runs]
    paths = [common.write_csv(out / "knobs_cases.csv", case_rows), common.write_csv(out / "knobs_spread.csv", rows),
             common.write_csv(out / "knobs_layers.csv", layers), *figure(rows, out)]
    print("".join(f"\nwrote {p}" for p in paths))
    print(f"done in {common.hms(time.perf_counter() - t0)}")
    if args.record:
        body = [__doc__.split("\n\n")[1].replace("``", "`"), "", common.markdown_table(rows, COLUMNS), "",
                layer_rows.__doc__.split("\n\n")[0].replace("``", "`").replace("\n    ", " "), "",
                common.markdown_table(layers, LAYER_COLUMNS), "",
                "Per-case values: `benchmarks/out/knobs_cases.csv`. Figure `benchmarks/out/knobs_spread.png`."]
        p = common.update_results(args.section or NAME, "Run time against error: the default spreading case, "
                                  "over seeds", "\n".join(body), info, common.command_line(NAME, argv), args.results)
        print(f"recorded in {p}")
    return 0 if args.collect or all(c.result is not None for c in cases) else 1
