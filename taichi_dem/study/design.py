"""Experimental designs for the response-surface study (paper section 2.4, Tables 3 and 4).

Role
    Build second-order designs for ``k`` factors -- central composite designs (rotatable or
    face-centred) and Box-Behnken designs -- and convert between *coded* and *natural* units.

Conventions
    * A :class:`Factor` is defined by its natural values at the coded levels -1 and +1
      (``low`` and ``high``); ``centre = (low + high) / 2`` and ``half_range = (high - low) / 2``,
      so ``coded = (natural - centre) / half_range``.  For the paper's Table 3 these are
      ``vs: 100..250 mm/s`` and ``d50: 50..100 µm``.
    * Rotatable CCD: axial distance ``alpha = (2**k) ** 0.25`` exactly (sqrt(2) for two factors),
      i.e. ``175 ± 75·√2 = 68.93 / 281.07 mm/s`` and ``75 ± 25·√2 = 39.64 / 110.36 µm``.  (The
      paper's Table 3 prints 39.46 µm; its Table 4 and the design itself have 39.64.)
    * Face-centred CCD: ``alpha = 1``.  Box-Behnken: every pair of factors at ``(±1, ±1)`` with
      the others at 0 (the classical construction, which is the published design for k = 3..5).
    * ``n_center`` centre points (default 5, which gives the paper's 13 runs for two factors).
    * Runs are in standard order (factorial, axial, centre) unless ``randomize=True``.  Every
      run gets its own random seed (``seed + run index``), so that the *centre replicates differ*
      in their powder packing: pure error and lack-of-fit then become estimable, which the
      paper's five identical centre runs made impossible.
    * :meth:`Design.replicated` repeats every run k times with its own seeds (seed + r x runs);
      :func:`replicates_for` gives the k at which a response's standard error per point reaches
      a target fraction of its mean.

This module never imports Taichi (nor does anything in :mod:`taichi_dem.study`).
"""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

__all__ = [
    "Factor",
    "Design",
    "rotatable_alpha",
    "central_composite",
    "box_behnken",
    "make_design",
    "replicates_for",
    "to_coded",
    "to_natural",
    "DESIGN_KINDS",
]

DESIGN_KINDS = ("ccd-rotatable", "ccd-face", "box-behnken")


@dataclass(frozen=True)
class Factor:
    """One design factor, in natural units.

    ``low``/``high`` are the natural values at coded -1/+1 (not the axial extremes).
    ``param`` is the key under which the value is passed to the simulate function
    (defaults to ``name``); ``units`` is only for display.
    """

    name: str
    low: float
    high: float
    units: str = ""
    param: str | None = None

    def __post_init__(self):
        if not self.name or any(c in self.name for c in "*^ ,=:"):
            raise ValueError(f"factor name {self.name!r} must be non-empty and contain none of '*^ ,=:'")
        if not (math.isfinite(self.low) and math.isfinite(self.high)) or not self.high > self.low:
            raise ValueError(f"factor {self.name}: need low < high, got {self.low}..{self.high}")

    @property
    def centre(self) -> float:
        return 0.5 * (self.low + self.high)

    @property
    def half_range(self) -> float:
        return 0.5 * (self.high - self.low)

    @property
    def key(self) -> str:
        return self.param or self.name

    def to_coded(self, x):
        return (np.asarray(x, dtype=float) - self.centre) / self.half_range

    def to_natural(self, c):
        return self.centre + self.half_range * np.asarray(c, dtype=float)


def to_coded(factors, natural) -> np.ndarray:
    """Natural ``(n, k)`` array -> coded units, column by column."""
    natural = np.atleast_2d(np.asarray(natural, dtype=float))
    return np.column_stack([f.to_coded(natural[:, i]) for i, f in enumerate(factors)])


def to_natural(factors, coded) -> np.ndarray:
    """Coded ``(n, k)`` array -> natural units, column by column."""
    coded = np.atleast_2d(np.asarray(coded, dtype=float))
    return np.column_stack([f.to_natural(coded[:, i]) for i, f in enumerate(factors)])


def rotatable_alpha(k: int) -> float:
    """Axial distance of a rotatable CCD with a full 2^k factorial core: (2^k)^(1/4)."""
    return float((2.0**k) ** 0.25)


def _factorial(k: int) -> np.ndarray:
    # Standard (Yates) order: first factor alternates fastest.
    return np.array([[(-1.0) ** (1 + ((i >> j) & 1)) for j in range(k)] for i in range(2**k)])


def _as_factors(factors) -> tuple[Factor, ...]:
    out = tuple(factors)
    if not out or not all(isinstance(f, Factor) for f in out):
        raise TypeError("factors must be a non-empty sequence of Factor")
    names = [f.name for f in out]
    if len(set(names)) != len(names):
        raise ValueError(f"duplicate factor names: {names}")
    return out


@dataclass(frozen=True, eq=False)
class Design:
    """An immutable design: coded points, the factors that decode them, and one seed per run.

    ``point_type`` is ``"factorial"``, ``"axial"``, ``"edge"`` (Box-Behnken) or ``"center"``.
    """

    factors: tuple[Factor, ...]
    coded: np.ndarray
    kind: str
    alpha: float | None
    n_center: int
    point_type: tuple[str, ...]
    seeds: tuple[int, ...] | None = None
    run_order: tuple[int, ...] = field(default=())
    replicate: tuple[int, ...] = field(default=())

    def __post_init__(self):
        coded = np.array(self.coded, dtype=float)
        coded.setflags(write=False)
        object.__setattr__(self, "coded", coded)
        if not self.run_order:
            object.__setattr__(self, "run_order", tuple(range(1, len(coded) + 1)))
        if not self.replicate:
            object.__setattr__(self, "replicate", (0,) * len(coded))

    @property
    def replicates(self) -> int:
        """Runs per design point (1: the design as built)."""
        return max(self.replicate) + 1 if self.replicate else 1

    def replicated(self, k: int) -> Design:
        """The design with every run repeated ``k`` times: replicate r of run i has the factors of
        run i and the seed ``seed_i + r * n_runs``, so replicate 0 is the design itself (its cases
        are the unreplicated study's) and no two runs share a seed. Runs are ordered replicate by
        replicate (a study interrupted after replicate r has whole replicates done)."""
        if not isinstance(k, int) or isinstance(k, bool) or k < 1:
            raise ValueError(f"replicates must be an integer >= 1, got {k!r}")
        if self.replicates != 1:
            raise ValueError("the design is already replicated")
        n = self.n_runs
        return Design(
            factors=self.factors,
            coded=np.vstack([self.coded] * k),
            kind=self.kind,
            alpha=self.alpha,
            n_center=self.n_center,
            point_type=self.point_type * k,
            seeds=None if self.seeds is None else tuple(s + r * n for r in range(k) for s in self.seeds),
            run_order=tuple(range(1, n * k + 1)),
            replicate=tuple(r for r in range(k) for _ in range(n)),
        )

    @property
    def k(self) -> int:
        return len(self.factors)

    @property
    def n_runs(self) -> int:
        return self.coded.shape[0]

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(f.name for f in self.factors)

    @property
    def natural(self) -> np.ndarray:
        out = to_natural(self.factors, self.coded)
        out.setflags(write=False)
        return out

    def to_frame(self, coded: bool = False) -> pd.DataFrame:
        """One row per run: ``run``, the factors (natural, or coded with ``coded=True``),
        ``point_type`` and ``seed``."""
        values = self.coded if coded else self.natural
        df = pd.DataFrame(values, columns=list(self.names))
        df.insert(0, "run", list(self.run_order))
        df["point_type"] = list(self.point_type)
        if self.replicates > 1:
            df["replicate"] = list(self.replicate)
        if self.seeds is not None:
            df["seed"] = list(self.seeds)
        return df

    def cases(self, base: dict | None = None) -> list[dict]:
        """The simulate-function parameters of each run: ``base`` updated with each factor's
        natural value under ``factor.key`` and the run's ``seed``."""
        out = []
        for i, row in enumerate(self.natural):
            p = dict(base or {})
            for f, v in zip(self.factors, row):
                p[f.key] = float(v)
            if self.seeds is not None:
                p["seed"] = int(self.seeds[i])
            out.append(p)
        return out

    def levels(self) -> dict[str, tuple[float, ...]]:
        """The distinct natural levels of each factor (Table 3)."""
        out = {}
        for i, f in enumerate(self.factors):
            u = np.unique(self.natural[:, i])
            keep = np.concatenate([[True], np.diff(u) > 1e-9 * max(1.0, f.half_range)])
            out[f.name] = tuple(float(v) for v in u[keep])
        return out

    def summary(self) -> str:
        lines = [
            f"{self.kind} design: {self.k} factors, {self.n_runs} runs "
            f"({sum(t != 'center' for t in self.point_type) // self.replicates} non-centre + {self.n_center} centre"
            + (f", each run {self.replicates} times" if self.replicates > 1 else "") + ")"
            + (f", alpha = {self.alpha:.5f}" if self.alpha is not None else ""),
        ]
        for f in self.factors:
            lines.append(f"  {f.name}: coded -1/+1 = {f.low:g}/{f.high:g} {f.units}".rstrip())
        lines.append(self.to_frame().to_string(index=False, float_format=lambda v: f"{v:.2f}"))
        return "\n".join(lines)


def replicates_for(sd: float, mean: float, target: float = 0.01) -> int:
    """Runs per design point that bring a response's standard error per point, sd / sqrt(k), to
    at most ``target`` x its mean: k = ceil((sd / (target mean))^2), at least 1. ``sd`` is the
    seed-to-seed standard deviation of one run (e.g. of the centre replicates)."""
    sd, mean, target = float(sd), float(mean), float(target)
    if not (math.isfinite(sd) and sd >= 0.0):
        raise ValueError(f"sd must be a finite number >= 0, got {sd}")
    if not (math.isfinite(mean) and mean != 0.0):
        raise ValueError(f"mean must be a finite non-zero number, got {mean}")
    if not target > 0.0:
        raise ValueError(f"target must be > 0, got {target}")
    return max(1, math.ceil((sd / (target * abs(mean))) ** 2 - 1e-9))


def _finish(factors, pts, types, kind, alpha, n_center, seed, randomize) -> Design:
    pts = np.vstack([pts, np.zeros((n_center, len(factors)))])
    types = list(types) + ["center"] * n_center
    order = np.arange(len(pts))
    if randomize:
        order = np.random.default_rng(seed).permutation(len(pts))
        pts, types = pts[order], [types[i] for i in order]
    seeds = None if seed is None else tuple(int(seed) + i for i in range(len(pts)))
    return Design(
        factors=factors,
        coded=pts,
        kind=kind,
        alpha=alpha,
        n_center=n_center,
        point_type=tuple(types),
        seeds=seeds,
        run_order=tuple(range(1, len(pts) + 1)),
    )


def central_composite(
    factors,
    *,
    face: str = "rotatable",
    n_center: int = 5,
    seed: int | None = 1,
    randomize: bool = False,
) -> Design:
    """Central composite design: 2^k factorial + 2k axial points at ±alpha + ``n_center``
    centre points.  ``face="rotatable"`` uses alpha = (2^k)^(1/4) (exact, not 1.414),
    ``face="centred"`` (or ``"face"``) uses alpha = 1."""
    factors = _as_factors(factors)
    k = len(factors)
    if n_center < 0:
        raise ValueError("n_center must be >= 0")
    if face in ("rotatable", "ccd-rotatable"):
        alpha, kind = rotatable_alpha(k), "ccd-rotatable"
    elif face in ("centred", "centered", "face", "ccd-face"):
        alpha, kind = 1.0, "ccd-face"
    else:
        raise ValueError(f"face must be 'rotatable' or 'centred', got {face!r}")
    axial = np.zeros((2 * k, k))
    for i in range(k):
        axial[2 * i, i] = -alpha
        axial[2 * i + 1, i] = alpha
    pts = np.vstack([_factorial(k), axial])
    types = ["factorial"] * 2**k + ["axial"] * (2 * k)
    return _finish(factors, pts, types, kind, alpha, n_center, seed, randomize)


def box_behnken(factors, *, n_center: int = 5, seed: int | None = 1, randomize: bool = False) -> Design:
    """Box-Behnken design (k >= 3): for every pair of factors the 2^2 factorial at ±1 with the
    remaining factors at 0, plus ``n_center`` centre points."""
    factors = _as_factors(factors)
    k = len(factors)
    if k < 3:
        raise ValueError("a Box-Behnken design needs at least 3 factors")
    rows = []
    for i, j in itertools.combinations(range(k), 2):
        for a, b in itertools.product((-1.0, 1.0), repeat=2):
            r = np.zeros(k)
            r[i], r[j] = a, b
            rows.append(r)
    pts = np.array(rows)
    return _finish(factors, pts, ["edge"] * len(pts), "box-behnken", None, n_center, seed, randomize)


def make_design(kind: str, factors, *, n_center: int = 5, seed: int | None = 1, randomize: bool = False) -> Design:
    """Dispatch on one of :data:`DESIGN_KINDS`."""
    if kind == "ccd-rotatable":
        return central_composite(factors, face="rotatable", n_center=n_center, seed=seed, randomize=randomize)
    if kind == "ccd-face":
        return central_composite(factors, face="centred", n_center=n_center, seed=seed, randomize=randomize)
    if kind == "box-behnken":
        return box_behnken(factors, n_center=n_center, seed=seed, randomize=randomize)
    raise ValueError(f"design kind must be one of {', '.join(DESIGN_KINDS)}; got {kind!r}")
