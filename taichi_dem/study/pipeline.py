"""The end-to-end study: design -> cases -> response surfaces -> NSGA-II -> verification -> report.

Role
    :class:`StudyConfig` (immutable; from a TOML file or a dict, defaults = the paper's study)
    and :func:`run_study`, which returns an immutable :class:`StudyResults` and writes the study
    folder::

        DIR/study.toml        the resolved configuration
        DIR/design.csv        the design (natural units, point type, seed)
        DIR/cases/<key>/      one folder per case (see runner)
        DIR/results.csv       design + responses + case status, key and wall time (one row per case:
                              what ``taichi-dem fit`` refits, and what ``data_csv`` copies)
        DIR/rsm.json          the fitted surfaces (natural-unit terms; same format as `fit`)
        DIR/anova.md          ANOVA per response
        DIR/pareto.csv, DIR/choices.csv, DIR/verification.csv
        DIR/figures/*.png     residual normal plots, surfaces with bootstrap band, Pareto plots
        DIR/report.md

Conventions
    * Default study = the paper: rotatable CCD on ``vs`` (``vs_mm_s``, -1/+1 = 100/250 mm/s) and
      ``d50`` (``d50_um``, 50/100 µm), 5 centre points (13 runs), fixed ``ratio = 0.5`` and
      ``roller_diameter_mm = 40`` (§4's drum; Table 4's "Rg = 20 mm" is its radius), responses ``density``,
      ``density_std``, ``roughness`` read from the simulate function's
      ``apparent_density_kg_m3``, ``density_std_kg_m3``, ``roughness_um``; full quadratic
      (Table 5 was computed with it); NSGA-II with the section 3.1 settings; the compromise by
      pymoo pseudo-weights with equal weights.
    * ``replicates = k`` runs every design point k times with its own seeds
      (:meth:`Design.replicated`; replicate 0 is the unreplicated design, so its cases are reused);
      the replicates give the fit's pure error and lack-of-fit test. :func:`replicates_for`
      gives the k at which a response's standard error per point reaches a target.
    * Verification runs use seeds ``verify_seed + i`` (different from every design seed) and go
      through the same runner, so they are cached like design cases.

TOML layout (every key optional)::

    simulate = "taichi_dem.scenes.spread_run:run_spread_case"
    design = "ccd-rotatable"          # or "ccd-face", "box-behnken"
    center_points = 5
    replicates = 1                    # runs per design point, each with its own seed
    seed = 1
    randomize = false
    [base]                            # fixed parameters of every case
    ratio = 0.5
    [[factors]]
    name = "vs"; param = "vs_mm_s"; low = 100.0; high = 250.0; units = "mm/s"
    [responses]                       # response name = key in the simulate result
    density = "apparent_density_kg_m3"
    [fit]
    reduce = 0.05                     # omit for the full quadratic
    bootstrap = 200                   # resamples of the confidence band (0: none)
    [optimize]
    maximize = ["density"]; minimize = ["density_std", "roughness"]
    bounds = { vs = [100.0, 300.0], d50 = [50.0, 100.0] }
    pop = 100; gen = 200; seed = 1; crossover_prob = 0.8
    compromise = "pseudo-weights"     # or "asf";   weights = [1, 1, 1]
    [verify]
    enabled = true; seed = 100001

Never imports Taichi (the simulate function is imported by name in the workers).
"""
from __future__ import annotations

import os
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, replace
from types import MappingProxyType

from .design import DESIGN_KINDS, Factor, make_design, replicates_for
from .runner import SPREAD_CASE

__all__ = ["ConfigError", "StudyConfig", "StudyResults", "run_study", "replicates_for", "PAPER_FACTORS",
           "PAPER_RESPONSES"]


class ConfigError(ValueError):
    """An invalid study configuration value (the message names the key)."""


PAPER_FACTORS = (
    Factor("vs", 100.0, 250.0, units="mm/s", param="vs_mm_s"),
    Factor("d50", 50.0, 100.0, units="µm", param="d50_um"),
)
PAPER_RESPONSES = MappingProxyType(
    {"density": "apparent_density_kg_m3", "density_std": "density_std_kg_m3", "roughness": "roughness_um"}
)


def _frozen(d):
    return MappingProxyType(dict(d))


@dataclass(frozen=True)
class StudyConfig:
    simulate: str = SPREAD_CASE
    factors: tuple[Factor, ...] = PAPER_FACTORS
    design: str = "ccd-rotatable"
    center_points: int = 5
    replicates: int = 1
    seed: int = 1
    randomize: bool = False
    base: Mapping = field(default_factory=lambda: _frozen({"ratio": 0.5, "roller_diameter_mm": 40.0}))
    responses: Mapping = field(default_factory=lambda: PAPER_RESPONSES)
    reduce: float | None = None
    bootstrap: int = 200
    maximize: tuple[str, ...] = ("density",)
    minimize: tuple[str, ...] = ("density_std", "roughness")
    bounds: Mapping = field(default_factory=lambda: _frozen({"vs": (100.0, 300.0), "d50": (50.0, 100.0)}))
    pop: int = 100
    gen: int = 200
    opt_seed: int = 1
    crossover_prob: float = 0.8
    compromise: str = "pseudo-weights"
    weights: tuple[float, ...] | None = None
    verify: bool = True
    verify_seed: int = 100001

    def __post_init__(self):
        self.validate()

    # -- validation ---------------------------------------------------------------------------
    def validate(self) -> None:
        def bad(key, msg):
            raise ConfigError(f"{key}: {msg}")

        if not isinstance(self.simulate, str) or ":" not in self.simulate:
            bad("simulate", f"must be 'module:function', got {self.simulate!r}")
        if self.design not in DESIGN_KINDS:
            bad("design", f"must be one of {', '.join(DESIGN_KINDS)}, got {self.design!r}")
        if not isinstance(self.center_points, int) or self.center_points < 0:
            bad("center_points", f"must be an integer >= 0, got {self.center_points!r}")
        if not isinstance(self.replicates, int) or isinstance(self.replicates, bool) or self.replicates < 1:
            bad("replicates", f"must be an integer >= 1, got {self.replicates!r}")
        if len(self.factors) < 1:
            bad("factors", "need at least one factor")
        if self.design == "box-behnken" and len(self.factors) < 3:
            bad("design", "box-behnken needs at least 3 factors")
        names = [f.name for f in self.factors]
        if not self.responses:
            bad("responses", "need at least one response")
        for o in (*self.maximize, *self.minimize):
            if o not in self.responses:
                bad("optimize", f"{o!r} is not a response (responses: {', '.join(self.responses)})")
        if not (self.maximize or self.minimize):
            bad("optimize", "need at least one response to maximize or minimize")
        for f in names:
            if f not in self.bounds:
                bad("optimize.bounds", f"missing bounds for factor {f!r}")
            lo, hi = self.bounds[f]
            if not float(hi) > float(lo):
                bad("optimize.bounds", f"{f}: need low < high, got {lo}:{hi}")
        if self.reduce is not None and not (0.0 < self.reduce < 1.0):
            bad("fit.reduce", f"must be a p-value in (0, 1), got {self.reduce}")
        if self.pop < 4:
            bad("optimize.pop", f"must be >= 4, got {self.pop}")
        if self.gen < 1:
            bad("optimize.gen", f"must be >= 1, got {self.gen}")
        if not (0.0 <= self.crossover_prob <= 1.0):
            bad("optimize.crossover_prob", f"must be in [0, 1], got {self.crossover_prob}")
        if self.compromise not in ("pseudo-weights", "asf"):
            bad("optimize.compromise", f"must be 'pseudo-weights' or 'asf', got {self.compromise!r}")
        n_obj = len(self.maximize) + len(self.minimize)
        if self.weights is not None and (len(self.weights) != n_obj or any(w <= 0 for w in self.weights)):
            bad("optimize.weights", f"need {n_obj} positive numbers, got {list(self.weights)}")
        if self.bootstrap < 0:
            bad("fit.bootstrap", f"must be >= 0, got {self.bootstrap}")

    # -- TOML ---------------------------------------------------------------------------------
    @classmethod
    def from_dict(cls, d: Mapping) -> StudyConfig:
        known_top = {
            "simulate",
            "design",
            "center_points",
            "replicates",
            "seed",
            "randomize",
            "base",
            "factors",
            "responses",
            "fit",
            "optimize",
            "verify",
        }
        unknown = set(d) - known_top
        if unknown:
            raise ConfigError(f"unknown key(s): {', '.join(sorted(unknown))} (known: {', '.join(sorted(known_top))})")
        kw: dict = {}
        for k in ("simulate", "design", "center_points", "replicates", "seed", "randomize"):
            if k in d:
                kw[k] = d[k]
        if "base" in d:
            kw["base"] = _frozen(d["base"])
        if "factors" in d:
            try:
                kw["factors"] = tuple(
                    Factor(
                        str(f["name"]),
                        float(f["low"]),
                        float(f["high"]),
                        units=str(f.get("units", "")),
                        param=f.get("param"),
                    )
                    for f in d["factors"]
                )
            except (KeyError, TypeError, ValueError) as exc:
                raise ConfigError(f"factors: each needs name, low, high (and optional param, units): {exc}") from None
        if "responses" in d:
            kw["responses"] = _frozen(d["responses"])
        fit = dict(d.get("fit", {}))
        if "reduce" in fit:
            kw["reduce"] = None if fit["reduce"] in (False, None) else float(fit["reduce"])
        if "bootstrap" in fit:
            kw["bootstrap"] = int(fit["bootstrap"])
        opt = dict(d.get("optimize", {}))
        for k in ("maximize", "minimize"):
            if k in opt:
                kw[k] = tuple(opt[k])
        if "bounds" in opt:
            try:
                kw["bounds"] = _frozen({k: (float(v[0]), float(v[1])) for k, v in opt["bounds"].items()})
            except (TypeError, ValueError, IndexError) as exc:
                raise ConfigError(f"optimize.bounds: each factor needs [low, high]: {exc}") from None
        elif "factors" in kw:
            # default bounds for custom factors: their -1/+1 range (no extrapolation)
            kw["bounds"] = _frozen({f.name: (f.low, f.high) for f in kw["factors"]})
        for k, name in (
            ("pop", "pop"),
            ("gen", "gen"),
            ("seed", "opt_seed"),
            ("crossover_prob", "crossover_prob"),
            ("compromise", "compromise"),
        ):
            if k in opt:
                kw[name] = opt[k]
        if "weights" in opt:
            kw["weights"] = tuple(float(w) for w in opt["weights"])
        ver = dict(d.get("verify", {}))
        if "enabled" in ver:
            kw["verify"] = bool(ver["enabled"])
        if "seed" in ver:
            kw["verify_seed"] = int(ver["seed"])
        try:
            return cls(**kw)
        except TypeError as exc:
            raise ConfigError(str(exc)) from None

    @classmethod
    def from_toml(cls, path) -> StudyConfig:
        try:
            import tomllib
        except ModuleNotFoundError:  # pragma: no cover - Python < 3.11
            import tomli as tomllib
        try:
            with open(path, "rb") as fh:
                d = tomllib.load(fh)
        except OSError as exc:
            raise ConfigError(f"cannot read {path}: {exc}") from None
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{path}: invalid TOML: {exc}") from None
        return cls.from_dict(d)

    def to_dict(self) -> dict:
        d = {
            "simulate": self.simulate,
            "design": self.design,
            "center_points": self.center_points,
            "replicates": self.replicates,
            "seed": self.seed,
            "randomize": self.randomize,
            "base": dict(self.base),
            "factors": [{k: v for k, v in asdict(f).items() if v is not None} for f in self.factors],
            "responses": dict(self.responses),
            "fit": {"bootstrap": self.bootstrap},
            "optimize": {
                "maximize": list(self.maximize),
                "minimize": list(self.minimize),
                "bounds": {k: [float(v[0]), float(v[1])] for k, v in self.bounds.items()},
                "pop": self.pop,
                "gen": self.gen,
                "seed": self.opt_seed,
                "crossover_prob": self.crossover_prob,
                "compromise": self.compromise,
            },
            "verify": {"enabled": self.verify, "seed": self.verify_seed},
        }
        if self.reduce is not None:
            d["fit"]["reduce"] = self.reduce
        if self.weights is not None:
            d["optimize"]["weights"] = list(self.weights)
        return d

    def with_(self, **changes) -> StudyConfig:
        return replace(self, **changes)


@dataclass(frozen=True, eq=False)
class StudyResults:
    config: StudyConfig
    design: object
    run: object
    table: object  # pandas DataFrame: design + responses + status
    fits: Mapping
    bands: Mapping
    pareto: object | None
    choices: tuple
    verification: object | None  # DataFrame
    verification_summary: object | None
    verify_run: object | None
    figures: Mapping
    out_dir: str
    wall_time_s: float
    fit_error: str | None = None

    def summary(self) -> str:
        lines = [f"Study in {self.out_dir}: {self.run.summary()}"]
        if self.fit_error:
            lines.append(f"fit not possible: {self.fit_error}")
        for res in self.fits.values():
            lines.append(f"  {res.equation()}   (R² {res.r2:.4f}, pred R² {res.pred_r2:.4f})")
        if self.pareto is not None:
            lines.append(f"  {len(self.pareto)} Pareto solutions; choices:")
            for c in self.choices:
                lines.append(f"    {c.label}: " + ", ".join(f"{k} = {v:.3f}" for k, v in {**c.x, **c.y}.items()))
        if self.verification is not None:
            lines.append(self.verification.to_string(index=False))
        lines.append(f"report: {os.path.join(self.out_dir, 'report.md')}  ({self.wall_time_s:.1f} s)")
        return "\n".join(lines)


def _responses_table(design, run, cfg):
    import numpy as np

    table = design.to_frame()
    for name, key in cfg.responses.items():
        table[name] = [float(c.result[key]) if c.ok and c.result and key in c.result else np.nan for c in run.cases]
    table["status"] = [c.status for c in run.cases]
    table["key"] = [c.key for c in run.cases]
    table["wall_time_s"] = [np.nan if c.wall_time_s is None else float(c.wall_time_s) for c in run.cases]
    return table


def run_study(
    config: StudyConfig | None = None,
    out_dir: str | os.PathLike = "study",
    *,
    scheduler: str | None = None,
    workers: int | None = None,
    executor=None,
    progress=True,
    simulate=None,
    data_csv: str | os.PathLike | None = None,
) -> StudyResults:
    """Run the whole study into ``out_dir`` (resumable: finished cases are reused).

    ``simulate`` overrides ``config.simulate`` (a ``module:function`` string or a picklable
    callable). ``data_csv``: a second copy of ``results.csv`` (every case: factors, replicate,
    seed, responses, status, key, wall time), e.g. under ``studies/data/`` to ship the study's
    data with the project."""
    import tomli_w

    from . import optimize as opt
    from . import report, rsm
    from .runner import callable_ref, open_executor, run_cases

    t0 = time.perf_counter()
    cfg = config or StudyConfig()
    if simulate is not None:
        cfg = (
            cfg.with_(simulate=callable_ref(simulate))
            if not isinstance(simulate, str)
            else cfg.with_(simulate=simulate)
        )
    sim = simulate if simulate is not None else cfg.simulate
    out_dir = os.path.abspath(os.fspath(out_dir))
    fig_dir = os.path.join(out_dir, "figures")
    os.makedirs(fig_dir, exist_ok=True)
    with open(os.path.join(out_dir, "study.toml"), "wb") as fh:
        tomli_w.dump(cfg.to_dict(), fh)

    design = make_design(cfg.design, cfg.factors, n_center=cfg.center_points, seed=cfg.seed, randomize=cfg.randomize)
    if cfg.replicates > 1:
        design = design.replicated(cfg.replicates)
    design.to_frame().to_csv(os.path.join(out_dir, "design.csv"), index=False)
    figures: dict[str, list[str]] = {"fit": [], "pareto": []}

    ctx = open_executor(scheduler, workers) if executor is None else _null(executor)
    with ctx as (ex, ex_name):
        shown = [f.key for f in cfg.factors] + ["seed"]  # in the progress lines
        run = run_cases(design.cases(cfg.base), out_dir, sim, executor=ex, executor_name=ex_name, progress=progress,
                        description="design cases", factors=shown)
        table = _responses_table(design, run, cfg)
        table.to_csv(os.path.join(out_dir, "results.csv"), index=False)
        if data_csv is not None:
            os.makedirs(os.path.dirname(os.path.abspath(data_csv)), exist_ok=True)
            table.to_csv(data_csv, index=False)

        fits, bands, fit_error = {}, {}, None
        try:
            fits = rsm.fit_all(table, list(cfg.factors), list(cfg.responses), reduce=cfg.reduce)
        except (ValueError, KeyError) as exc:
            fit_error = f"{exc} ({run.n_failed} of {len(run.cases)} cases failed)"
        pareto, choices, verification, ver_summary, ver_run = None, (), None, None, None
        if fits:
            rsm.save_rsm_json(fits, os.path.join(out_dir, "rsm.json"))
            report.write_text(os.path.join(out_dir, "anova.md"), report.anova_markdown(fits))
            figures["fit"].append(
                rsm.plot_normal_residuals(list(fits.values()), os.path.join(fig_dir, "residuals_normal.png"))
            )
            units = {f.name: f"({f.units})" if f.units else "" for f in cfg.factors}
            for i, (name, res) in enumerate(fits.items()):
                band = None
                if cfg.bootstrap:
                    band = rsm.bootstrap_band(res, n_boot=cfg.bootstrap, seed=cfg.seed + i)
                    bands[name] = band
                if len(cfg.factors) >= 2:
                    figures["fit"].append(
                        rsm.plot_surface(res, os.path.join(fig_dir, f"surface_{name}.png"), band=band, units=units)
                    )

            pareto = opt.optimize(
                fits, cfg.bounds, maximize=cfg.maximize, minimize=cfg.minimize, pop=cfg.pop, gen=cfg.gen,
                seed=cfg.opt_seed, crossover_prob=cfg.crossover_prob,
            )
            choices = opt.choose(pareto, weights=cfg.weights, method=cfg.compromise)
            pareto.to_frame().to_csv(os.path.join(out_dir, "pareto.csv"), index=False)
            opt.choices_frame(choices).to_csv(os.path.join(out_dir, "choices.csv"), index=False)
            figures["pareto"] += opt.plot_pareto(pareto, fig_dir, choices)

            if cfg.verify and choices:
                vparams = []
                for i, c in enumerate(choices):
                    p = dict(cfg.base)
                    for f in cfg.factors:
                        p[f.key] = float(c.x[f.name])
                    p["seed"] = cfg.verify_seed + i
                    vparams.append(p)
                ver_run = run_cases(vparams, out_dir, sim, executor=ex, executor_name=ex_name, progress=progress,
                                  description="verification", factors=shown)
                verification, ver_summary = _verification(choices, ver_run, fits, cfg)
                verification.to_csv(os.path.join(out_dir, "verification.csv"), index=False)

    results = StudyResults(
        config=cfg, design=design, run=run, table=table, fits=MappingProxyType(fits), bands=MappingProxyType(bands),
        pareto=pareto, choices=tuple(choices), verification=verification, verification_summary=ver_summary,
        verify_run=ver_run, figures=MappingProxyType(figures), out_dir=out_dir,
        wall_time_s=time.perf_counter() - t0, fit_error=fit_error,
    )
    report.write_text(os.path.join(out_dir, "report.md"), report.study_markdown(results, out_dir))
    return results


class _null:
    def __init__(self, ex):
        self.ex = ex

    def __enter__(self):
        return self.ex, type(self.ex).__name__

    def __exit__(self, *a):
        return False


def _verification(choices, ver_run, fits, cfg):
    """Per choice and response: predicted, simulated, error, relative error; plus per response the
    RMS and max |error| and the pure-error standard deviation of the design replicates."""
    import math

    import numpy as np
    import pandas as pd

    rows = []
    for c, case in zip(choices, ver_run.cases):
        for name, key in cfg.responses.items():
            pred = float(fits[name].predict({f: [c.x[f]] for f in fits[name].factors})[0])
            if case.ok and key in case.result:
                sim = float(case.result[key])
                err = sim - pred
                rel = 100.0 * err / sim if sim else np.nan
            else:
                sim = err = rel = np.nan
            rows.append(dict(choice=c.label, **{f: c.x[f] for f in fits[name].factors}, response=name, predicted=pred,
                             simulated=sim, error=err, rel_error_percent=rel, status=case.status))
    df = pd.DataFrame(rows)
    summ = []
    for name in cfg.responses:
        sub = df[df.response == name]
        e = sub["error"].to_numpy(dtype=float)
        e = e[np.isfinite(e)]
        lof = fits[name].lack_of_fit
        pe_sd = (
            math.sqrt(lof.ss_pure_error / lof.df_pure_error) if lof.df_pure_error and lof.ss_pure_error > 0 else np.nan
        )
        summ.append(
            dict(
                response=name,
                n=len(e),
                rms_error=float(np.sqrt(np.mean(e**2))) if len(e) else np.nan,
                max_abs_error=float(np.max(np.abs(e))) if len(e) else np.nan,
                max_abs_rel_error_percent=float(np.nanmax(np.abs(sub["rel_error_percent"]))) if len(e) else np.nan,
                pure_error_sd=pe_sd,
                model_std_dev=fits[name].std_dev,
            )
        )
    return df, pd.DataFrame(summ)
