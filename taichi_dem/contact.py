"""ContactModel: the contact law composed from slots, and the per-pair parameter table.

Slots (LAMMPS GRANULAR style), each chosen by keyword:
  normal     "hertz"                                   (eq. 4, 10)
  damping    "restitution" | "paper" | "none"          (eq. 5, 9)
  tangential "mindlin" | "none"                        (Mindlin with history, Coulomb cap)
  rolling    "none" | "constant_torque" | "epsd"       (see forces/rolling.py)
Cohesion and charges (eq. 11-14) are switched on by the data: a non-zero Hamaker constant on
some pair, a non-zero particle charge; see :mod:`taichi_dem.forces.cohesion`.

Damping: the paper's eq. 9, β = ln e / sqrt(ln² e + π²) in eq. 5, gives exactly the
restitution e for a Hertz contact *if* the damping force may pull the spheres together at
the end of the contact. "paper" keeps that (no clamping). "restitution" (default) clamps the
normal contact force at zero (no tensile contact force) and replaces β by the value that
makes the clamped contact rebound with exactly e; the contact ODE is scale free (the
restitution of δ'' ∝ -δ^{3/2} - γ δ^{1/4} δ' depends on γ = √5 |β| only), so the mapping is
computed once per e by integrating the dimensionless ODE (:func:`clamped_restitution`).
The tangential dashpot uses the same β.

All parameters are SI and precomputed on the host (:meth:`ContactModel.pair_table`).
"""
from __future__ import annotations

import json
import math
import os
from functools import lru_cache

import numpy as np

from .errors import plain
from .longrange import SlabEwald
from .materials import Material, effective_moduli

NONE, CONSTANT_TORQUE, EPSD = 0, 1, 2
ROLLING = {"none": NONE, "constant_torque": CONSTANT_TORQUE, "epsd": EPSD}
DAMPING = ("restitution", "paper", "none")
TANGENTIAL = ("mindlin", "none")


def paper_beta(e: float) -> float:
    """Eq. 9: β = ln e / sqrt(ln² e + π²) (≤ 0)."""
    if e >= 1.0:
        return 0.0
    le = math.log(e)
    return le / math.sqrt(le * le + math.pi * math.pi)


def clamped_restitution(gamma: float) -> float:
    """Restitution of s'' = -s^{3/2} - γ s^{1/4} s' with the force clamped at ≥ 0, s(0)=0, s'(0)=1."""
    from scipy.integrate import solve_ivp

    def rhs(t, y):
        s = max(y[0], 0.0)
        return [y[1], -s**1.5 - gamma * s**0.25 * y[1]]

    def force_zero(t, y):  # contact force vanishes during unloading -> free flight afterwards
        s = max(y[0], 0.0)
        return s**1.5 + gamma * s**0.25 * y[1] if t > 1e-6 else 1.0

    force_zero.terminal, force_zero.direction = True, -1
    sol = solve_ivp(rhs, (0.0, 50.0), [0.0, 1.0], events=[force_zero], rtol=1e-11, atol=1e-13,
                    max_step=0.01)
    return float(-sol.y[1, -1])


#: where solved β values are kept between processes (one small JSON file; the solve takes ~2.5 s per
#: restitution); TAICHI_DEM_CACHE overrides the folder, TAICHI_DEM_CACHE=off keeps nothing on disk
_BETA_FILE = "clamped_beta_v1.json"


def _beta_cache_path():
    root = os.environ.get("TAICHI_DEM_CACHE")
    if root == "off":
        return None
    if not root:
        root = os.path.join(os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"),
                            "taichi_dem")
    return os.path.join(root, _BETA_FILE)


def _read_beta_cache(path) -> dict:
    try:
        with open(path) as f:
            return {str(k): float(v) for k, v in json.load(f).items()}
    except (OSError, ValueError, TypeError, AttributeError):
        return {}


@lru_cache(maxsize=256)
def clamped_beta(e: float) -> float:
    """β (≤ 0) for which the tensile-clamped Hertz contact rebounds with restitution ``e`` (solved once per
    e and kept on disk, exactly as solved: ``repr`` of e -> β)."""
    if e >= 1.0:
        return 0.0
    path, key = _beta_cache_path(), repr(float(e))
    known = _read_beta_cache(path) if path else {}
    if key in known:
        return known[key]
    from scipy.optimize import brentq

    gamma = brentq(lambda g: clamped_restitution(g) - e, 0.0, 200.0, xtol=1e-12, rtol=1e-12)
    beta = -gamma / math.sqrt(5.0)
    if path:
        try:  # merge with what other processes wrote meanwhile; atomic replace
            os.makedirs(os.path.dirname(path), exist_ok=True)
            known = _read_beta_cache(path) | {key: beta}
            tmp = f"{path}.{os.getpid()}.tmp"
            with open(tmp, "w") as f:
                json.dump(known, f)
            os.replace(tmp, path)
        except OSError:
            pass  # a read-only home: solve again next time
    return beta


def damping_factor(e: float, damping: str) -> float:
    """``-2 sqrt(5/6) β`` used in eq. 5, for the chosen damping slot."""
    if damping == "none":
        return 0.0
    beta = clamped_beta(e) if damping == "restitution" else paper_beta(e)
    return -2.0 * math.sqrt(5.0 / 6.0) * beta


def _check_range(field, value, lo, hi, lo_open=False, hi_open=False):
    ok = isinstance(value, (int, float)) and math.isfinite(value)
    if ok:
        ok = (value > lo if lo_open else value >= lo) and (value < hi if hi_open else value <= hi)
    if not ok:
        lb = "(" if lo_open else "["
        rb = ")" if hi_open else "]"
        raise ValueError(f"set_pair: {field} must be in {lb}{lo:g}, {hi:g}{rb}, got {plain(value)!r}")


class ContactModel:
    """The contact law and its per-pair parameters.

    ``ContactModel(rolling="constant_torque")``; then ``set_pair(a, b, restitution=...,
    friction=..., rolling_friction=..., hamaker=...)`` for every pair of materials that can
    touch (particle-particle and particle-wall).

    Cohesion options (used only when some pair has hamaker > 0):
      vdw_min_separation  Z0 (m), the gap at which the vdW force saturates (default 0.4 nm);
      vdw_cutoff          gap beyond which the vdW force is zero (m; default: see cohesion.py);
      vdw_scale           multiplies the Hamaker force (asperity/roughness reduction, default 1).
    Charge options (used only when some particle carries charge):
      coulomb_cutoff      centre distance beyond which charges do not interact (m;
                          default 3 × the largest particle diameter, COULOMB_CUTOFF_DIAMETERS);
      long_range          None (eq. 13-14 within the cutoff), or a
                          :class:`~taichi_dem.longrange.SlabEwald`: every pair and every periodic copy
                          in x and y, and a conducting z-normal floor as a grounded platform whose
                          images act on all charges (:mod:`taichi_dem.longrange`).
    """

    def __init__(self, rolling: str = "constant_torque", damping: str = "restitution",
                 tangential: str = "mindlin", normal: str = "hertz",
                 rolling_damping: float = 0.3,
                 vdw_min_separation: float = 4e-10, vdw_cutoff: float | None = None,
                 vdw_scale: float = 1.0, coulomb_cutoff: float | None = None, long_range=None):
        if rolling not in ROLLING:
            raise ValueError(f"ContactModel: rolling must be one of {sorted(ROLLING)}, got {plain(rolling)!r}")
        if damping not in DAMPING:
            raise ValueError(f"ContactModel: damping must be one of {list(DAMPING)}, got {plain(damping)!r}")
        if tangential not in TANGENTIAL:
            raise ValueError(f"ContactModel: tangential must be one of {list(TANGENTIAL)}, got {plain(tangential)!r}")
        if normal != "hertz":
            raise ValueError(f"ContactModel: normal must be 'hertz', got {plain(normal)!r}")
        for field, v, lo in (("vdw_min_separation", vdw_min_separation, 0.0),
                             ("vdw_scale", vdw_scale, 0.0)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > lo):
                raise ValueError(f"ContactModel: {field} must be a finite number > 0, got {plain(v)!r}")
        for field, v in (("vdw_cutoff", vdw_cutoff), ("coulomb_cutoff", coulomb_cutoff)):
            if v is not None and not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"ContactModel: {field} must be None or a finite number > 0, got {plain(v)!r}")
        if not (isinstance(rolling_damping, (int, float)) and 0.0 <= rolling_damping <= 1.0):
            raise ValueError(f"ContactModel: rolling_damping must be in [0, 1], got {plain(rolling_damping)!r}")
        if vdw_cutoff is not None and vdw_cutoff <= vdw_min_separation:
            raise ValueError("ContactModel: vdw_cutoff must be > vdw_min_separation "
                             f"({plain(vdw_cutoff)!r} <= {plain(vdw_min_separation)!r})")
        self.rolling = rolling
        self.rolling_id = ROLLING[rolling]
        self.damping = damping
        self.tangential = tangential
        self.normal = normal
        self.rolling_damping = float(rolling_damping)
        self.vdw_min_separation = float(vdw_min_separation)
        self.vdw_cutoff = vdw_cutoff
        self.vdw_scale = float(vdw_scale)
        self.coulomb_cutoff = coulomb_cutoff
        if long_range is not None and not isinstance(long_range, SlabEwald):
            raise ValueError("ContactModel: long_range must be None or a taichi_dem.SlabEwald, "
                             f"got {type(long_range).__name__}")
        self.long_range = long_range
        self.materials: list[Material] = []
        self._pairs: dict[tuple[int, int], dict] = {}

    # -- materials and pairs ---------------------------------------------------------
    def material_id(self, m: Material, register: bool = False) -> int:
        for k, known in enumerate(self.materials):
            if known is m:
                return k
        if not isinstance(m, Material):
            raise ValueError(f"material must be a taichi_dem.Material, got {type(m).__name__}")
        if not register:
            raise ValueError(f"unknown material {m.name!r}: give it a set_pair(...) on the ContactModel first")
        self.materials.append(m)
        return len(self.materials) - 1

    def set_pair(self, a: Material, b: Material, *, restitution: float, friction: float,
                 rolling_friction: float = 0.0, hamaker: float = 0.0) -> ContactModel:
        """Parameters of the a-b contact (order does not matter)."""
        _check_range("restitution", restitution, 0.0, 1.0, lo_open=True)
        _check_range("friction", friction, 0.0, math.inf, hi_open=True)
        _check_range("rolling_friction", rolling_friction, 0.0, math.inf, hi_open=True)
        _check_range("hamaker", hamaker, 0.0, 1e-17)
        ia, ib = self.material_id(a, register=True), self.material_id(b, register=True)
        self._pairs[(min(ia, ib), max(ia, ib))] = dict(
            restitution=float(restitution), friction=float(friction),
            rolling_friction=float(rolling_friction), hamaker=float(hamaker))
        return self

    def pair(self, a: Material, b: Material) -> dict:
        ia, ib = self.material_id(a), self.material_id(b)
        try:
            return self._pairs[(min(ia, ib), max(ia, ib))]
        except KeyError:
            raise ValueError(f"no contact parameters for the pair ({a.name!r}, {b.name!r}): "
                             "call ContactModel.set_pair for it") from None

    def has_pair(self, a: Material, b: Material) -> bool:
        try:
            self.pair(a, b)
            return True
        except ValueError:
            return False

    @property
    def cohesive(self) -> bool:
        return any(p["hamaker"] > 0 for p in self._pairs.values())

    def pair_table(self) -> dict[str, np.ndarray]:
        """(M, M) arrays over registered materials; missing pairs have ``defined`` = 0. ``kt_kn`` =
        S_t / S_n = 4 G*/E* and ``ct_cn`` = its square root (tangential over normal damping)."""
        m = len(self.materials)
        keys = ("defined", "e_star", "g_star", "kt_kn", "ct_cn", "damp", "mu", "mu_r", "hamaker", "restitution")
        t = {k: np.zeros((m, m)) for k in keys}
        for (i, j), p in self._pairs.items():
            e_star, g_star = effective_moduli(self.materials[i], self.materials[j])
            kt_kn = 4.0 * g_star / e_star  # S_t / S_n = 8 G* / (2 E*)
            vals = dict(defined=1.0, e_star=e_star, g_star=g_star, kt_kn=kt_kn, ct_cn=float(np.sqrt(kt_kn)),
                        damp=damping_factor(p["restitution"], self.damping),
                        mu=p["friction"], mu_r=p["rolling_friction"], hamaker=p["hamaker"],
                        restitution=p["restitution"])
            for k, v in vals.items():
                t[k][i, j] = t[k][j, i] = v
        return t

    def __repr__(self):
        return (f"ContactModel(rolling={self.rolling!r}, damping={self.damping!r}, "
                f"tangential={self.tangential!r}, pairs={len(self._pairs)})")
