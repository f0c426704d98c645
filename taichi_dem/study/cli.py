"""``taichi-dem fit | optimize | study``: the study layer's subcommands (a contract: outside
scripts use exactly these names and flags).

    taichi-dem fit TABLE.csv --factors vs,d50 --responses density,density_std,roughness --out DIR [--reduce P]
        -> DIR/rsm.json ({response: {"terms": {"1", "vs", "d50", "vs^2", "d50^2", "vs*d50"}, "r2",
           "adj_r2", "pred_r2", "anova": [...], ...}}, natural units), DIR/anova.md, DIR/*.png
    taichi-dem optimize DIR/rsm.json --bounds vs=100:300,d50=50:100 --maximize density
                        --minimize density_std,roughness --pop 100 --gen 200 --seed 1 --out DIR
        -> DIR/pareto.csv (factors, then predicted responses), DIR/choices.csv, DIR/pareto_*.png
    taichi-dem study [--config FILE.toml] [--scheduler ADDRESS] [--workers N] [--simulate module:function] --out DIR
        -> design, cases, fit, optimisation, verification and DIR/report.md

Bad flag values raise :class:`taichi_dem.errors.UsageError` (one line naming the flag and its valid
range; ``taichi-dem`` exits with status 2).  Units are those of the table / the surfaces (the
paper's mm/s and µm for the default study).  Never imports Taichi.
"""
from __future__ import annotations

import importlib.util
import json
import os

__all__ = ["register", "parse_list", "parse_bounds"]


def _usage(msg: str):
    from taichi_dem.errors import UsageError

    return UsageError(msg)


def parse_list(text: str | None, flag: str) -> list[str]:
    items = [s.strip() for s in (text or "").split(",") if s.strip()]
    if text is not None and not items:
        raise _usage(f"{flag}: expected a comma-separated list of names, got {text!r}")
    return items


def parse_bounds(text: str, flag: str = "--bounds") -> dict[str, tuple[float, float]]:
    """``"vs=100:300,d50=50:100"`` -> ``{"vs": (100, 300), "d50": (50, 100)}``."""
    out = {}
    for item in parse_list(text, flag):
        name, eq, rng = item.partition("=")
        lo, colon, hi = rng.partition(":")
        try:
            if not (eq and colon and name.strip()):
                raise ValueError
            a, b = float(lo), float(hi)
        except ValueError:
            raise _usage(f"{flag}: expected NAME=LOW:HIGH[,NAME=LOW:HIGH...], got {item!r}") from None
        if not b > a:
            raise _usage(f"{flag}: {name.strip()}: need LOW < HIGH, got {lo}:{hi}")
        out[name.strip()] = (a, b)
    return out


def _int(text, flag, lo, hi=None):
    try:
        v = int(text)
    except (TypeError, ValueError):
        v = None
    if v is None or v < lo or (hi is not None and v > hi):
        rng = f">= {lo}" if hi is None else f"in {lo}..{hi}"
        raise _usage(f"{flag}: must be an integer {rng}, got {text!r}")
    return v


def _float_open01(text, flag):
    try:
        v = float(text)
    except (TypeError, ValueError):
        v = None
    if v is None or not (0.0 < v < 1.0):
        raise _usage(f"{flag}: must be a p-value threshold in (0, 1), got {text!r}")
    return v


# --------------------------------------------------------------------------------------------
def _cmd_fit(args) -> int:
    import pandas as pd

    from . import report, rsm

    if not os.path.isfile(args.table):
        raise _usage(f"TABLE: no such file: {args.table}")
    try:
        table = pd.read_csv(args.table)
    except Exception as exc:  # noqa: BLE001
        raise _usage(f"TABLE: cannot read {args.table} as CSV: {exc}") from None
    factors = parse_list(args.factors, "--factors")
    responses = parse_list(args.responses, "--responses")
    for flag, names in (("--factors", factors), ("--responses", responses)):
        missing = [n for n in names if n not in table.columns]
        if missing:
            raise _usage(
                f"{flag}: {', '.join(missing)} not in the table's columns ({', '.join(map(str, table.columns))})"
            )
        bad = [n for n in names if any(c in n for c in "*^ ")]
        if bad:
            raise _usage(f"{flag}: names may not contain '*', '^' or spaces: {', '.join(bad)}")
    reduce = None if args.reduce is None else _float_open01(args.reduce, "--reduce")
    boot = _int(args.bootstrap, "--bootstrap", 0)
    os.makedirs(args.out, exist_ok=True)
    try:
        fits = rsm.fit_all(table, factors, responses, reduce=reduce, snap=not args.no_snap)
    except ValueError as exc:
        raise _usage(f"TABLE: {exc}") from None
    path = rsm.save_rsm_json(fits, os.path.join(args.out, "rsm.json"))
    report.write_text(os.path.join(args.out, "anova.md"), report.anova_markdown(fits))
    if not args.no_figures:
        rsm.plot_normal_residuals(list(fits.values()), os.path.join(args.out, "residuals_normal.png"))
        if len(factors) >= 2:
            for i, (name, res) in enumerate(fits.items()):
                band = rsm.bootstrap_band(res, n_boot=boot, seed=i) if boot else None
                rsm.plot_surface(res, os.path.join(args.out, f"surface_{name}.png"), band=band)
    for res in fits.values():
        print(res.summary())
        print()
    print(f"wrote {path} and {os.path.join(args.out, 'anova.md')}")
    return 0


def _cmd_optimize(args) -> int:
    from . import optimize as opt
    from . import rsm

    if not os.path.isfile(args.rsm):
        raise _usage(f"RSM: no such file: {args.rsm}")
    try:
        surfaces = rsm.load_surfaces(args.rsm)
    except (ValueError, KeyError, json.JSONDecodeError) as exc:
        raise _usage(f"RSM: {args.rsm} is not an rsm.json written by 'taichi-dem fit': {exc}") from None
    if not surfaces:
        raise _usage(f"RSM: {args.rsm} holds no response")
    maximize = parse_list(args.maximize, "--maximize") if args.maximize else []
    minimize = parse_list(args.minimize, "--minimize") if args.minimize else []
    if not (maximize or minimize):
        raise _usage(f"--maximize/--minimize: name at least one response ({', '.join(surfaces)})")
    for flag, names in (("--maximize", maximize), ("--minimize", minimize)):
        missing = [n for n in names if n not in surfaces]
        if missing:
            raise _usage(f"{flag}: {', '.join(missing)} not in {args.rsm} (responses: {', '.join(surfaces)})")
    both = set(maximize) & set(minimize)
    if both:
        raise _usage(f"--maximize/--minimize: {', '.join(sorted(both))} given in both")
    objectives = maximize + minimize
    factors = surfaces[objectives[0]].factors
    if args.bounds is None:
        if not all(f in opt.PAPER_BOUNDS for f in factors):
            raise _usage(f"--bounds: required for factors {', '.join(factors)} (NAME=LOW:HIGH,...)")
        bounds = {f: opt.PAPER_BOUNDS[f] for f in factors}
    else:
        bounds = parse_bounds(args.bounds)
    missing = [f for f in factors if f not in bounds]
    extra = [f for f in bounds if f not in factors]
    if missing or extra:
        raise _usage(
            f"--bounds: need exactly the factors {', '.join(factors)}"
            + (f"; missing {', '.join(missing)}" if missing else "")
            + (f"; unknown {', '.join(extra)}" if extra else "")
        )
    pop = _int(args.pop, "--pop", 4)
    gen = _int(args.gen, "--gen", 1)
    seed = _int(args.seed, "--seed", 0)
    try:
        cx = float(args.crossover_prob)
    except ValueError:
        cx = -1.0
    if not 0.0 <= cx <= 1.0:
        raise _usage(f"--crossover-prob: must be in [0, 1], got {args.crossover_prob!r}")
    weights = None
    if args.weights is not None:
        try:
            weights = [float(w) for w in parse_list(args.weights, "--weights")]
        except ValueError:
            weights = []
        if len(weights) != len(objectives) or any(w <= 0 for w in weights):
            raise _usage(
                f"--weights: need {len(objectives)} positive numbers (one per objective: "
                f"{', '.join(objectives)}), got {args.weights!r}"
            )
    os.makedirs(args.out, exist_ok=True)
    pareto = opt.optimize(
        surfaces, bounds, maximize=maximize, minimize=minimize, pop=pop, gen=gen, seed=seed, crossover_prob=cx
    )
    choices = opt.choose(pareto, weights=weights, method=args.compromise)
    pareto.to_frame().to_csv(os.path.join(args.out, "pareto.csv"), index=False)
    opt.choices_frame(choices).to_csv(os.path.join(args.out, "choices.csv"), index=False)
    figs = [] if args.no_figures else opt.plot_pareto(pareto, args.out, choices)
    print(pareto.summary())
    print()
    print(opt.choices_frame(choices).to_string(index=False, float_format=lambda v: f"{v:.3f}"))
    print(
        f"wrote {os.path.join(args.out, 'pareto.csv')}, {os.path.join(args.out, 'choices.csv')}"
        + (f" and {len(figs)} figures" if figs else "")
    )
    return 0


def _cmd_study(args) -> int:
    from .pipeline import ConfigError, StudyConfig, run_study

    workers = None if args.workers is None else _int(args.workers, "--workers", 1)
    if args.scheduler is not None and "://" not in args.scheduler and ":" not in args.scheduler:
        raise _usage(f"--scheduler: expected an address like tcp://HOST:PORT, got {args.scheduler!r}")
    try:
        cfg = StudyConfig.from_toml(args.config) if args.config else StudyConfig()
    except ConfigError as exc:
        raise _usage(f"--config: {exc}") from None
    if args.replicates is not None:
        try:
            cfg = cfg.with_(replicates=_int(args.replicates, "--replicates", 1))
        except ConfigError as exc:
            raise _usage(f"--replicates: {exc}") from None
    if args.simulate is not None:
        if ":" not in args.simulate:
            raise _usage(f"--simulate: expected module:function, got {args.simulate!r}")
        try:
            cfg = cfg.with_(simulate=args.simulate)
        except ConfigError as exc:
            raise _usage(f"--simulate: {exc}") from None
    # Fail early, in one line, if the module cannot be found -- without importing it here (the
    # DEM case imports Taichi, which belongs in the workers only).
    mod_name = cfg.simulate.partition(":")[0]
    try:
        found = importlib.util.find_spec(mod_name) is not None
    except (ImportError, ValueError):
        found = False
    if not found:
        raise _usage(
            f"--simulate: cannot find module {mod_name!r} (from {cfg.simulate}); "
            "is the package installed / on PYTHONPATH?"
        )
    res = run_study(cfg, args.out, scheduler=args.scheduler, workers=workers, progress=not args.no_progress,
                    data_csv=args.data)
    print(res.summary())
    return 0 if res.run.n_failed == 0 and not res.fit_error else 1


# --------------------------------------------------------------------------------------------
def register(subparsers) -> None:
    """Add ``fit``, ``optimize`` and ``study`` to an argparse subparsers object."""
    p = subparsers.add_parser(
        "fit",
        help="fit quadratic response surfaces (statsmodels OLS) to a results table",
        description="Fit the second-order model (paper eq. 20) of each response to the factors of a CSV table "
        "and write DIR/rsm.json (natural-unit coefficients, R², adj R², pred R², ANOVA), DIR/anova.md and figures.",
    )
    p.add_argument("table", metavar="TABLE.csv", help="CSV with one column per factor and per response")
    p.add_argument("--factors", required=True, help="comma-separated factor columns, e.g. vs,d50")
    p.add_argument("--responses", required=True, help="comma-separated response columns")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument(
        "--reduce", metavar="P", default=None, help="hierarchical backward elimination at p > P, P in (0, 1)"
    )
    p.add_argument("--no-snap", action="store_true", help="do not snap near-design values to the exact coded levels")
    p.add_argument(
        "--bootstrap",
        default="0",
        metavar="N",
        help="bootstrap resamples for a confidence band in the surface plots (0: none)",
    )
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.set_defaults(func=_cmd_fit)

    p = subparsers.add_parser(
        "optimize",
        help="NSGA-II (pymoo) Pareto set of fitted response surfaces",
        description="Multi-objective optimisation of the surfaces in an rsm.json with NSGA-II (paper section 3.3); "
        "writes DIR/pareto.csv, DIR/choices.csv and Pareto figures.",
    )
    p.add_argument("rsm", metavar="RSM.json", help="rsm.json written by 'taichi-dem fit'")
    p.add_argument(
        "--bounds", default=None, help="NAME=LOW:HIGH,... for every factor (default for vs,d50: vs=100:300,d50=50:100)"
    )
    p.add_argument("--maximize", default=None, help="comma-separated responses to maximise")
    p.add_argument("--minimize", default=None, help="comma-separated responses to minimise")
    p.add_argument("--pop", default="100", help="population size (>= 4; paper: 100)")
    p.add_argument("--gen", default="200", help="generations (>= 1; paper: 200)")
    p.add_argument("--seed", default="1", help="random seed (>= 0)")
    p.add_argument("--crossover-prob", default="0.8", help="SBX crossover probability in [0, 1] (paper: 0.8)")
    p.add_argument(
        "--compromise",
        choices=["pseudo-weights", "asf"],
        default="pseudo-weights",
        help="rule for the compromise choice",
    )
    p.add_argument(
        "--weights",
        default=None,
        help="comma-separated positive weights of the objectives (maximize first), default equal",
    )
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.set_defaults(func=_cmd_optimize)

    p = subparsers.add_parser(
        "study",
        help="design -> simulations -> surfaces -> NSGA-II -> verification, with report.md",
        description="Run the whole response-surface study (default: the paper's two-factor rotatable CCD with 5 centre "
        "points on the spreading case) into DIR; rerunning resumes, skipping finished cases.",
    )
    p.add_argument(
        "--config", metavar="FILE.toml", default=None, help="study configuration (see taichi_dem.study.pipeline)"
    )
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        default=None,
        help="Dask scheduler address (tcp://HOST:PORT); default: local process pool",
    )
    p.add_argument("--workers", metavar="N", default=None, help="local pool size (>= 1; default: CPU count)")
    p.add_argument(
        "--simulate",
        metavar="module:function",
        default=None,
        help="simulate(params, out_dir) -> dict (default taichi_dem.scenes.spread_run:run_spread_case)",
    )
    p.add_argument("--out", required=True, metavar="DIR", help="study folder")
    p.add_argument(
        "--replicates",
        metavar="K",
        default=None,
        help="runs per design point, each with its own seed (>= 1; default: the config's, 1)",
    )
    p.add_argument(
        "--data",
        metavar="FILE.csv",
        default=None,
        help="also write every case (factors, replicate, seed, responses, status, key, wall time) to FILE.csv, "
        "e.g. studies/data/NAME.csv; 'taichi-dem fit FILE.csv' refits it",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar (on a terminal) or lines (otherwise)")
    p.set_defaults(func=_cmd_study)
