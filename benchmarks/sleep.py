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
* "seeds for ±1 %": how many seeds would narrow the 95 % interval to ±1 % at the scatter measured
  (it fits inside ±1 % then only if the mean difference is near 0); "seeds to fit ±1 % at this mean":
  how many would fit it inside ±1 % if the mean difference stayed where it is (the planning figure);
* with ``--chaos NM``: a third run per seed, without sleeping, in which the highest particle is shifted by
  NM nm at the start of the pass (``SpreadConfig.chaos_shift_nm``). The mean |difference| between it and
  the unshifted run is the chaos floor: how far two runs drift apart from a change far below any physical
  scale. If sleeping moves the indices no more than that, its effect is lost in the run's own chaos.

A higher threshold (``--set sleep_speed_mm_s=V``) freezes more particles, earlier and faster, so its effect is
larger and stands out of the chaos with fewer seeds. With ``--arms sleep`` only the sleeping arm runs, for
seeds whose no-sleep run is already pooled (any threshold's ensemble of the same scene: the no-sleep runs are
the same cases), and ``--dose`` tabulates every pooled threshold with its difference scaled linearly to the
default threshold: a bound on the default's effect if the effect grows at least linearly with the threshold,
which the scaled rows of two thresholds check. Runs from different source trees pair only when the pool shows
the trees give the same bits (``tree_classes``: the same case re-run on both gave the same indices to the
last digit); ``--check-trees K`` re-runs the no-sleep arm of K pooled seeds of every other tree for that.

The verdict for each index is one of: "within 1 %" (the whole 95 % interval inside ±1 %), "differs" (the
interval excludes 0 and leaves ±1 %), or "not resolved" (the interval still straddles ±1 %: more seeds).

A 1 % effect needs of the order of 200 seeds (the seed spread is ~5 % for the density), more than one session
can run, so the ensemble is built up across sessions: with ``--pool CSV`` (the project keeps
``benchmarks/data/sleep_ensemble.csv`` in the repository) every finished case is appended to the CSV with its
ensemble key (a hash of the case's config without seed, arm and the ``NOT_PHYSICS`` keys, which change only
how a case runs) and the source tree it ran on (``--tree``, default the git commit), new runs start past the
seeds already pooled (``--first-seed auto``), and the table is computed over every pooled seed of the current
ensemble. A seed counts once, and only with both arms from the same tree (the same seed on another tree is not
an independent sample). ``--collect`` pools what an interrupted run has finished without running anything.
"""
from __future__ import annotations

import argparse
import csv
import math
import os
import subprocess
import time
from pathlib import Path

import numpy as np

from benchmarks import common

NAME = "sleep"
INDICES = (("apparent_density_kg_m3", "density"), ("density_std_kg_m3", "density std"),
           ("roughness_um", "Ra"), ("coverage", "coverage"))
CASE_S = 300.0  # one default case on one thread of this machine (s), for the duration estimate
POOL = Path(__file__).resolve().parent / "data" / "sleep_ensemble.csv"
POOL_COLUMNS = ("ensemble", "tree", "seed", "sleeping", "shifted", "sleep_speed_mm_s", "chaos_shift_nm",
                *(k for k, _ in INDICES), "pass_wall_time_s", "n_particles")


def add_arguments(p: argparse.ArgumentParser):
    p.add_argument("--seeds", type=int, default=6, help="powder packings (seeds K..K+N-1, K = --first-seed)")
    p.add_argument("--first-seed", default="0",
                   help="first seed K, or 'auto': one past the largest seed pooled for this ensemble (with --pool)")
    p.add_argument("--pool", default=None, metavar="CSV",
                   help=f"ensemble CSV to append finished cases to and analyse over (the project's: {POOL.parent.name}/"
                        f"{POOL.name} under benchmarks/)")
    p.add_argument("--tree", default=None, help="source-tree label stored with pooled cases (default: git commit)")
    p.add_argument("--arms", choices=("both", "sleep"), default="both",
                   help="both: each seed with and without sleeping; sleep: the sleeping arm only, for seeds whose "
                        "no-sleep run is pooled (--pool; another threshold's ensemble of the same scene counts)")
    p.add_argument("--check-trees", type=int, default=0, metavar="K",
                   help="also re-run the no-sleep arm of the K smallest pooled seeds of every other tree: where "
                        "the bits agree, this tree's runs pair with that tree's (see tree_classes)")
    p.add_argument("--dose", action="store_true",
                   help="also tabulate every sleeping threshold pooled for this scene, each scaled linearly to "
                        "the default threshold (with --record: into the same section)")
    p.add_argument("--collect", action="store_true",
                   help="run nothing: pool the cases already finished under --out and analyse")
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
        raise common.ArgumentError(f"--set: unknown SpreadConfig field(s) {bad}")
    return out


def case_params(seeds: int, overrides: dict, chaos_nm: float = 0.0, chaos_seeds: int | None = None,
                first_seed: int = 0) -> list[dict]:
    """[(seed K, sleep), (seed K, no sleep), (seed K, no sleep, shifted) if chaos_nm, (seed K+1, sleep), ...]."""
    from taichi_dem.scenes.spreading import SLEEP_SPEED_MM_S, SpreadConfig

    base = SpreadConfig(**{"frames": 0, **overrides})
    sleep_speed = base.sleep_speed_mm_s if base.sleep_speed_mm_s > 0 else SLEEP_SPEED_MM_S
    arms = [dict(sleep_speed_mm_s=sleep_speed), dict(sleep_speed_mm_s=0.0)]
    shifted = dict(sleep_speed_mm_s=0.0, chaos_shift_nm=float(chaos_nm))
    out = []
    for s in range(first_seed, first_seed + seeds):
        with_chaos = chaos_nm > 0 and (chaos_seeds is None or s < first_seed + chaos_seeds)
        for arm in arms + ([shifted] if with_chaos else []):
            d = base.to_dict()
            d.update(seed=s, **arm)
            out.append({k: v for k, v in d.items() if v is not None})
    return out


#: config keys that pick a sample or change only how a case runs, not the physics: not in the ensemble key
NOT_PHYSICS = ("seed", "chaos_shift_nm", "arch", "pair_list", "cpu_path", "frames", "checkpoint_interval",
               "cache_dir")


def ensemble_key(params: dict) -> str:
    """Cases whose configs agree but for seed, arm and the ``NOT_PHYSICS`` keys sample one ensemble; this
    hashes that config (the sleeping arm's threshold included: give the sleeping arm's params)."""
    from taichi_dem.study.runner import case_key

    return case_key({k: v for k, v in params.items() if k not in NOT_PHYSICS})


def tree_id() -> str:
    """Short git commit of this checkout ('+dirty' with uncommitted tracked changes), else 'unknown'."""
    root = Path(__file__).resolve().parent.parent
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True,
                              check=True, timeout=30).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "-uno"], cwd=root, capture_output=True,
                               text=True, timeout=30).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return head + ("+dirty" if dirty else "")


def read_pool(path) -> list[dict]:
    """Rows of an ensemble CSV (numbers as floats, seed / arm flags as ints); [] if it does not exist."""
    path = Path(path)
    if not path.exists():
        return []
    ints, texts = ("seed", "sleeping", "shifted", "n_particles"), ("ensemble", "tree")
    out = []
    with path.open(newline="") as fh:
        for r in csv.DictReader(fh):
            out.append({k: (v if k in texts else int(float(v)) if k in ints else float(v) if v != "" else math.nan)
                        for k, v in r.items() if k in POOL_COLUMNS})
    return out


def pool_row(ensemble: str, tree: str, params: dict, metrics: dict) -> dict:
    row = dict(ensemble=ensemble, tree=tree, seed=int(params["seed"]), sleeping=int(params["sleep_speed_mm_s"] > 0),
               shifted=int(bool(params.get("chaos_shift_nm"))), sleep_speed_mm_s=float(params["sleep_speed_mm_s"]),
               chaos_shift_nm=float(params.get("chaos_shift_nm") or 0.0))
    row.update({k: metrics.get(k) for k in POOL_COLUMNS if k not in row})
    return row


def merge_pool(old: list[dict], new: list[dict]) -> list[dict]:
    """``old`` + the rows of ``new`` not already in it, in order. A row is in it if one has the same ensemble,
    tree, seed and arm, or if it is the same run under another tree label: same ensemble, seed, arm and pass
    wall time to the last bit (a case folder collected again from a later tree keeps the tree it ran on)."""
    ident = lambda r: (r["ensemble"], r["tree"], int(r["seed"]), int(r["sleeping"]), int(r["shifted"]))  # noqa: E731

    def run(r):  # None without a finite wall time: then only ``ident`` can match
        t = r.get("pass_wall_time_s")
        return None if t is None or not math.isfinite(t) else (*ident(r)[:1], *ident(r)[2:], float(t))

    seen, runs = {ident(r) for r in old}, {run(r) for r in old}
    out = list(old)
    for r in new:
        k = run(r)
        if ident(r) not in seen and (k is None or k not in runs):
            seen.add(ident(r))
            runs.add(k)
            out.append(r)
    return out


def write_pool(path, rows: list[dict]) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + f".tmp{os.getpid()}")
    with tmp.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(POOL_COLUMNS))
        w.writeheader()
        for r in rows:
            w.writerow({k: common._csv_value(r.get(k)) for k in POOL_COLUMNS})
    os.replace(tmp, path)  # atomic: an interrupted merge never loses the pool
    return path


def _case_id(r: dict) -> tuple:
    """What makes two pooled rows the same case (their scene family given): seed and arm."""
    return int(r["seed"]), float(r["sleep_speed_mm_s"]), float(r.get("chaos_shift_nm") or 0.0)


def _same_bits(a: dict, b: dict) -> bool:
    keys = [k for k, _ in INDICES] + ["n_particles"]
    return all(a.get(k) == b.get(k) or (a.get(k) != a.get(k) and b.get(k) != b.get(k)) for k in keys)


def tree_classes(rows: list[dict]) -> tuple[dict[str, str], list[tuple[str, str]]]:
    """Trees that are shown to give the same bits: two trees are linked when they ran at least one
    case of ``rows`` (one scene family) twice and every such re-run gave the same indices to the
    last digit; linked trees form a class (named by its first tree in file order), and no class
    holds two trees whose re-runs differ. Returns
    ({tree: class}, [(tree, tree) pairs whose re-runs differ])."""
    first: dict[tuple, dict[str, dict]] = {}
    order: list[str] = []
    for r in rows:
        if r["tree"] not in order:
            order.append(r["tree"])
        first.setdefault(_case_id(r), {}).setdefault(r["tree"], r)
    agree: dict[tuple[str, str], bool] = {}
    for per_tree in first.values():
        trees = list(per_tree)
        for i, a in enumerate(trees):
            for b in trees[i + 1:]:
                pair = tuple(sorted((a, b)))
                agree[pair] = agree.get(pair, True) and _same_bits(per_tree[a], per_tree[b])
    parent = {t: t for t in order}

    def root(t):
        while parent[t] != t:
            t = parent[t]
        return t

    def members(r):
        return [t for t in order if root(t) == r]

    bad = {pair for pair, same in agree.items() if not same}
    for (a, b), same in agree.items():
        ra, rb = sorted((root(a), root(b)), key=order.index)
        if same and ra != rb and not any(tuple(sorted((x, y))) in bad for x in members(ra) for y in members(rb)):
            parent[rb] = ra  # never joins trees whose re-runs differ, even through a third tree
    return {t: root(t) for t in order}, sorted(pair for pair, same in agree.items() if not same)


def pooled_cases(rows: list[dict], ensemble: str, reference=()) -> tuple[list[tuple], list[str]]:
    """The ensemble's cases as ``analyse`` input, one per seed and arm. The sleeping arm comes from
    ``ensemble``; the no-sleep (and shifted) arm from ``ensemble`` or any ``reference`` ensemble (the
    same scene at another sleeping threshold: its no-sleep runs are the same cases). For each seed
    both arms come from one tree class (``tree_classes``: trees shown to give the same bits; a tree
    alone otherwise): the first class, in file order, that holds both; each arm its first run in that
    class. Returns (cases, trees used)."""
    keys = {ensemble, *reference}
    family = [r for r in rows if r["ensemble"] in keys and (not r["sleeping"] or r["ensemble"] == ensemble)]
    cls, _ = tree_classes(family)
    by_seed: dict[int, dict[str, dict[str, dict]]] = {}
    for r in family:
        arm = "shift" if r["shifted"] else ("on" if r["sleeping"] else "off")
        by_seed.setdefault(int(r["seed"]), {}).setdefault(cls[r["tree"]], {}).setdefault(arm, r)
    cases, trees = [], []
    for seed, per_class in sorted(by_seed.items()):
        c = next((c for c, arms in per_class.items() if "on" in arms and "off" in arms), None)
        if c is None:
            continue
        for arm, r in per_class[c].items():
            trees.append(r["tree"])
            cases.append((seed, arm == "on", r, arm == "shift"))
    return cases, sorted(set(trees), key=trees.index)


def sibling_ensembles(rows: list[dict], overrides: dict) -> dict[float, str]:
    """{threshold: ensemble key} of every sleeping threshold pooled for this scene (``overrides`` with
    only ``sleep_speed_mm_s`` changed)."""
    keys = {r["ensemble"] for r in rows}
    out = {}
    for v in sorted({float(r["sleep_speed_mm_s"]) for r in rows if r["sleeping"]}):
        k = ensemble_key(case_params(1, {**overrides, "sleep_speed_mm_s": v})[0])
        if k in keys:
            out[v] = k
    return out


def reference_seeds(rows: list[dict], keys) -> list[int]:
    """Seeds with a pooled no-sleep, unshifted run in the ensembles ``keys``."""
    return sorted({int(r["seed"]) for r in rows if r["ensemble"] in keys and not r["sleeping"] and not r["shifted"]})


def check_seeds(rows: list[dict], keys, tree: str, per_tree: int) -> list[int]:
    """The ``per_tree`` smallest seeds of each other tree's pooled no-sleep runs in ``keys``: re-run on
    ``tree`` they show whether it gives the same bits (``tree_classes``)."""
    by_tree: dict[str, list[int]] = {}
    for r in rows:
        if r["ensemble"] in keys and not r["sleeping"] and not r["shifted"] and r["tree"] != tree:
            by_tree.setdefault(r["tree"], []).append(int(r["seed"]))
    return sorted({s for seeds in by_tree.values() for s in sorted(set(seeds))[:per_tree]})


def next_seed(rows: list[dict], ensemble: str, sleeping_only: bool = False) -> int:
    """One past the largest seed pooled for ``ensemble`` (0 for a new one); ``sleeping_only``: of its
    sleeping runs only."""
    return 1 + max((int(r["seed"]) for r in rows if r["ensemble"] == ensemble
                    and (r["sleeping"] or not sleeping_only)), default=-1)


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


COLUMNS = [("index", "index", "s"), ("seeds", "seeds", "d"), ("mean_sleep", "mean, sleeping", ".4g"),
           ("mean_nosleep", "mean, no sleeping", ".4g"), ("seed_spread_pct", "seed spread %", ".2f"),
           ("diff_pct", "paired diff %", "+.2f"), ("ci_lo_pct", "95% CI lo %", "+.2f"),
           ("ci_hi_pct", "95% CI hi %", "+.2f"), ("abs_diff_pct", "mean abs diff %", ".2f"),
           ("chaos_abs_pct", "chaos floor abs diff %", ".2f"), ("verdict", "verdict", "s"),
           ("seeds_for_1pct", "seeds for ±1 %", ".0f"), ("seeds_to_fit_1pct", "seeds to fit ±1 % at this mean", ".0f")]


DOSE_COLUMNS = [("threshold", "threshold mm/s", ".3g"), ("index", "index", "s"), ("seeds", "seeds", "d"),
                ("diff_pct", "paired diff %", "+.2f"), ("ci_lo_pct", "95% CI lo %", "+.2f"),
                ("ci_hi_pct", "95% CI hi %", "+.2f"), ("scaled_pct", "scaled diff %", "+.3f"),
                ("scaled_lo_pct", "scaled CI lo %", "+.3f"), ("scaled_hi_pct", "scaled CI hi %", "+.3f"),
                ("bound_pct", "bound %", ".3f"), ("speedup", "pass speed-up", ".2f"),
                ("timed", "runs timed", "s")]

DOSE_TEXT = """Every sleeping threshold pooled for this scene, each against the same no-sleep runs (paired by
seed). "Scaled" multiplies the difference and its interval by (default threshold / threshold): what the
effect at the default would be if it grew linearly with the threshold. A higher threshold freezes more
particles, earlier and at higher speeds, so its effect is larger and stands out of the chaos with fewer
seeds; the scaled interval is narrower by the same factor. It is a bound on the default's effect only if
|effect| / threshold does not fall as the threshold grows (the effect grows at least linearly): then
|effect at the default| <= (default / threshold) x |effect at the threshold|, and "bound" is that with the
far end of the 95 % interval. Two thresholds whose scaled rows agree (or where the lower one's is smaller)
are the check of that. The pass speed-up compares runs of one session only (one tree, one machine state):
the mean pass time of that session's no-sleep runs over its sleeping runs ("runs timed": sleeping / not)."""


def dose_table(rows: list[dict], siblings: dict[float, str], v_ref: float) -> list[dict]:
    """One row per (threshold, index) over the pooled thresholds ``siblings`` ({mm/s: ensemble}): the
    paired difference and its 95 % interval, and both scaled by v_ref / threshold."""
    out = []
    for v, key in sorted(siblings.items()):
        cases, _ = pooled_cases(rows, key, reference=siblings.values())
        per_index, timing = analyse(cases)
        if timing["pairs"] < 2:
            continue
        f = v_ref / v
        timed = _same_tree_speedup(cases, rows, siblings.values())
        for r in per_index:
            out.append(dict(threshold=v, index=r["index"], seeds=r["seeds"], diff_pct=r["diff_pct"],
                            ci_lo_pct=r["ci_lo_pct"], ci_hi_pct=r["ci_hi_pct"], scaled_pct=f * r["diff_pct"],
                            scaled_lo_pct=f * r["ci_lo_pct"], scaled_hi_pct=f * r["ci_hi_pct"],
                            speedup=timed["speedup"], timed=f"{timed['pairs']}/{timed['runs_off']}",
                            bound_pct=f * max(abs(r["ci_lo_pct"]), abs(r["ci_hi_pct"]))))
    return out


def _same_tree_speedup(cases: list[tuple], rows: list[dict], keys) -> dict:
    """Pass times compare within one session (one tree, one machine state) only: the mean pass time
    of the no-sleep runs in ``rows`` (ensembles ``keys``, any seed) over that of the sleeping runs in
    ``cases``, both from the trees that hold runs of both arms. Returns the two means, their ratio
    and the number of runs of each (``pairs``: the sleeping runs)."""
    on = [r for _, sleeping, r, shifted in cases if sleeping and not shifted]
    off = [r for r in rows if r["ensemble"] in keys and not r["sleeping"] and not r["shifted"]]
    both = {r["tree"] for r in on} & {r["tree"] for r in off}
    t_on = [r["pass_wall_time_s"] for r in on if r["tree"] in both]
    t_off = [r["pass_wall_time_s"] for r in off if r["tree"] in both]
    if not t_on or not t_off:
        return dict(pass_s_sleep=math.nan, pass_s_nosleep=math.nan, speedup=math.nan, pairs=0, runs_off=0)
    return dict(pass_s_sleep=float(np.mean(t_on)), pass_s_nosleep=float(np.mean(t_off)),
                speedup=float(np.mean(t_off) / np.mean(t_on)), pairs=len(t_on), runs_off=len(t_off))


def _first_seed(text: str, pool: list[dict], ensemble: str, sleeping_only: bool = False) -> int:
    if str(text).strip().lower() == "auto":
        return next_seed(pool, ensemble, sleeping_only)
    try:
        k = int(text)
    except ValueError:
        k = -1
    if k < 0:
        raise common.ArgumentError(f"--first-seed: {text!r}; allowed: an integer >= 0, or 'auto'")
    return k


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
    pool = read_pool(args.pool) if args.pool else []
    on_arm = case_params(1, overrides)[0]
    ensemble = ensemble_key(on_arm)
    siblings = {**sibling_ensembles(pool, overrides), on_arm["sleep_speed_mm_s"]: ensemble}
    tree = args.tree or tree_id()
    first = _first_seed(args.first_seed, pool, ensemble, sleeping_only=args.arms == "sleep")
    if (args.arms == "sleep" or args.dose or args.check_trees) and not args.pool:
        raise common.ArgumentError("--arms sleep, --dose and --check-trees: need --pool (the pooled runs)")
    if args.arms == "sleep":
        seeds = [s for s in reference_seeds(pool, siblings.values()) if s >= first][:args.seeds]
        if args.chaos > 0:
            raise common.ArgumentError("--arms sleep: --chaos needs the no-sleep arm; use --arms both")
        params = [case_params(1, overrides, first_seed=s)[0] for s in seeds]
        label = f"{len(seeds)} pooled seeds from {first}, sleeping only"
    else:
        params = case_params(args.seeds, overrides, args.chaos, args.chaos_seeds, first_seed=first)
        label = (f"seeds {first}..{first + args.seeds - 1} x sleeping on/off"
                 f"{' / shifted' if args.chaos > 0 else ''}")
    if args.check_trees > 0:
        checks = check_seeds(pool, siblings.values(), tree, args.check_trees)
        params = [case_params(1, overrides, first_seed=s)[1] for s in checks] + params
        label += f"; no-sleep re-runs of seeds {checks} to check this tree's bits"
    workers = args.workers or max(1, os.cpu_count() or 1)
    est = CASE_S * math.ceil(len(params) / workers)
    print(f"sleep: {len(params)} spreading cases ({label}), {workers} workers; "
          f"{'collecting finished cases only' if args.collect else f'expected duration ~{common.hms(est)}'}"
          f"{f'; ensemble {ensemble}, {len(pool)} cases pooled in {args.pool}' if args.pool else ''}")
    if args.dry_run:
        return 0
    out = common.out_dir(args.out)
    info = common.machine_info("cpu")
    t0 = time.perf_counter()
    cases = run_cases(params, out / "sleep_cases", args.collect, workers, "sleep on/off")
    done = [(int(c.params["seed"]), c.params["sleep_speed_mm_s"] > 0, c.result, bool(c.params.get("chaos_shift_nm")))
            for c in cases if c.result is not None]
    for c in cases:
        if c.result is None and not args.collect:
            print(f"  case seed {c.params['seed']} sleep {c.params['sleep_speed_mm_s']}: {c.status}: {c.error}")
    csv_rows = [dict(seed=s, sleeping=int(on), shifted=int(sh), **{k: m.get(k) for k, _ in INDICES},
                     pass_wall_time_s=m.get("pass_wall_time_s"), n_particles=m.get("n_particles"))
                for s, on, m, sh in done]
    print(f"CSV: {common.write_csv(out / 'sleep_cases.csv', csv_rows)}")
    source = "Per-case values: `benchmarks/out/sleep_cases.csv`."
    if args.pool:
        merged = merge_pool(pool, [pool_row(ensemble, tree, c.params, c.result) for c in cases if c.result is not None])
        write_pool(args.pool, merged)
        done, trees = pooled_cases(merged, ensemble, reference=siblings.values())
        classes, conflicts = tree_classes([r for r in merged if r["ensemble"] in siblings.values()])
        linked = [t for t in classes if classes[t] == classes.get(tree) and t != tree]
        print(f"tree {tree}: same bits as {', '.join(linked) or 'no other tree (yet)'}"
              f"{f'; re-runs differ between trees {conflicts}' if conflicts else ''}")
        print(f"pool: {len(merged) - len(pool)} cases added to {args.pool} ({len(merged)} in all); "
              f"analysing the ensemble's {len({d[0] for d in done})} paired seeds from trees {', '.join(trees)}")
        source = (f"Pooled over the ensemble's paired seeds in `{_repo_path(args.pool)}` (ensemble {ensemble}; "
                  f"trees {', '.join(trees)}).")
    rows, timing = analyse(done)
    if args.pool:  # pass times compare within one session only
        timing.update(_same_tree_speedup(done, merged, siblings.values()))
    timed_how = (f" with sleeping, against {timing.get('runs_off')} without, of the sessions that ran both"
                 if args.pool else "")
    common.print_table(rows, COLUMNS, "Sleeping on/off, paired by seed")
    dose = dose_table(merged, siblings, SLEEP_SPEED_MM_S) if args.dose else []
    if dose:
        common.print_table(dose, DOSE_COLUMNS, f"Every threshold, scaled to {SLEEP_SPEED_MM_S} mm/s")
    print(f"pass wall time: sleeping {timing['pass_s_sleep']:.1f} s, without {timing['pass_s_nosleep']:.1f} s "
          f"(speed-up {timing['speedup']:.2f}x over {timing['pairs']} runs{timed_how})")
    print(f"done in {common.hms(time.perf_counter() - t0)}")
    if args.record:
        body = [__doc__.split("\n\n")[1].replace("``", "`"), "", common.markdown_table(rows, COLUMNS), "",
                f"Pass wall time ({workers} one-thread workers on {os.cpu_count()} cores): "
                f"{timing['pass_s_sleep']:.1f} s with sleeping, "
                f"{timing['pass_s_nosleep']:.1f} s without, speed-up {timing['speedup']:.2f}x "
                f"(mean over {timing['pairs']} {'runs' if args.pool else 'seeds'}{timed_how}). {source}"]
        if dose:
            body += ["", DOSE_TEXT, "", common.markdown_table(dose, DOSE_COLUMNS)]
        p = common.update_results(args.section or NAME, "Sleeping on and off (default spreading case)",
                                  "\n".join(body), info, common.command_line(NAME, argv), args.results)
        print(f"recorded in {p}")
    return 0 if args.collect or all(c.result is not None for c in cases) else 1


def _repo_path(path) -> str:
    """``path`` relative to the repository when inside it (no machine paths in RESULTS)."""
    p, root = Path(path).resolve(), Path(__file__).resolve().parent.parent
    try:
        return p.relative_to(root).as_posix()
    except ValueError:
        return p.name
