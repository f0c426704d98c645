"""Bed-quality indices of a spread powder layer (paper section 2.3, eq. 15-18), plain numpy.

Role
----
Post-processing of particle snapshots: given sphere centres, radii and material density inside a
measurement box (the *formation zone*), compute the paper's three quality indices plus coverage:

* ``apparent_density`` (eq. 15): total particle mass inside the grid cells over their total volume;
* ``density_std`` (eq. 16-17): sample standard deviation (``N - 1``) of the per-cell apparent densities;
* ``roughness_ra`` (eq. 18): mean absolute deviation of the top-surface profile from its least-squares
  centre line;
* ``coverage``: fraction of the platform area of the region covered by the particles' vertical projections.

Units and conventions
---------------------
SI throughout: metres, kg, kg/m^3. ``z`` is vertical; the platform is the plane ``z = z0`` of
``region = ((x0, y0, z0), (x1, y1, z1))``; ``x`` is the spreading direction (the roller moves in +x) and
``y`` the roller axis. Nothing here imports Taichi.

Our reading of the paper's grid (Figure 2 and the rule ``S1 >= 2.5 d_max``, ``S2 <= 0.5 d_min``)
----------------------------------------------------------------------------------------------------
* **Density cells (Figure 2a, size S1).** The region's horizontal rectangle is tiled by
  ``nx x ny`` columns, ``nx = max(1, floor((x1 - x0) / S1))`` (same for y), so the real cell edge is
  ``(x1 - x0) / nx >= S1``: the grid tiles the region exactly and keeps the paper's lower bound. Each column
  spans the region's full height ``z0..z1`` (one cell per column; ``cells_z`` splits it into equal slabs
  if wanted). Default ``S1 = 2.5 d_max``. A cell must be at least 2.5 diameters wide because its density
  otherwise measures the particle size more than the packing.
* **Mass split.** Each sphere's mass goes to the cells in proportion to the part of its volume inside each
  cell. That part is computed exactly up to quadrature error. The area of the sphere's horizontal disc
  inside the cell's rectangle is closed form at each height. The height range is split where the disc
  meets a cell edge or corner: pieces wholly inside or outside the cell are closed form, and the pieces
  a cell edge cuts use Gauss-Legendre in the polar angle (error below 1e-9 of the sphere volume, see the
  tests). Parts of spheres outside the region, including any above ``z1``, count nowhere.
  ``apparent_density = sum(m_i) / sum(v_i)`` (eq. 15) is the mean of the per-cell densities, because
  all cells have the same volume. The cell height is the region's height, and empty space below ``z1``
  counts as volume, so ``z1`` should be the layer's nominal top (the roller gap) for eq. 15 to mean
  the layer's density.
* **Surface profile (Figure 2b, spacing S2).** The top surface is what a laser profilometer sees:
  ``h(x, y)`` is the highest sphere surface point above ``(x, y)``, or ``z0`` (the bare platform) where no
  particle covers the point. It is sampled at the centres of an ``S2 x S2`` raster:
  ``ceil((x1 - x0) / S2)`` samples along x (spacing ``<= S2``) on y lines spaced the same way. Every y line
  is a profile ``y(x)`` in the sense of eq. 18: fit its least-squares centre line ``a + b x`` and take
  ``Ra_line = mean |h - (a + b x)|`` (the midpoint rule for ``(1/l) * integral |y(x)| dx``).
  ``roughness_ra`` is the mean of ``Ra_line`` over all y lines. Default ``S2 = 0.5 d_min``.
  Every sphere that meets the region box takes part, with its full height: a particle sticking out above
  ``z1`` is roughness, not something to clip.
* **Coverage.** This is the fraction of the platform rectangle covered by at least one particle's
  vertical projection (a disc of the sphere's radius), estimated on ``coverage_samples`` stratified
  jittered points (fixed seed, so the result is deterministic; standard error below ``0.5 /
  sqrt(coverage_samples)``, about 1e-3 by default). A simple-cubic lattice of touching spheres covers
  exactly ``pi/4`` of the platform, not all of it. ``filled_cell_fraction`` is the coarser "is there
  powder here" index: the fraction of density cells that hold some mass.
* ``d_min`` and ``d_max`` default to the smallest and largest diameters of the spheres that meet the
  region. Pass them (the size distribution's bounds) to keep the grid fixed from one snapshot to the next.
* ``period_y``: for a bed that is periodic along the roller axis, give the period. Spheres are wrapped into
  ``[y0, y0 + period_y)`` and the images of those that cross a side are added, so a sphere split by
  the periodic boundary counts once, in full.

How the indices move with the grid (the paper's Figures 3-4; see ``tests/test_metrics.py``):
* On a random packing, ``density_std`` rises steadily as S1 shrinks: about 19x from S1 = 10 d_max to
  d_max in the test bed. It is a sampling statistic and grows as each cell holds fewer particles, so it
  has no plateau. The rule ``S1 >= 2.5 d_max`` is what makes values comparable.
* ``apparent_density`` does not depend on the grid at all, because the mass split is exact.
* ``roughness_ra`` converges as S2 falls. ``S2 = 0.5 d_min`` is within 0.1% of the S2 = d_min/8 value in
  the test, and a coarse S2 (4 d_min) misses the narrow gaps and reads about 10% low.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = [
    "bed_quality",
    "density_map",
    "surface_profile",
    "coverage_fraction",
    "default_cell_sizes",
    "sphere_box_volume",
]

# Gauss-Legendre nodes (12) for each piece of the height integral that a cell edge cuts. The integrand is
# analytic inside a piece, with a (t)^(3/2) behaviour at its ends; the smoothstep map
# lo + (hi - lo)(3s^2 - 2s^3), s in [0, 1], makes that smooth. Worst error measured over random boxes:
# 3e-10 of the sphere volume (8 nodes: 2e-6; tests/test_metrics.py checks 1e-7).
_GL_X, _GL_W = np.polynomial.legendre.leggauss(12)
_S = 0.5 * (_GL_X + 1.0)
_S_MAP = 3.0 * _S ** 2 - 2.0 * _S ** 3
_S_W = 0.5 * _GL_W * 6.0 * _S * (1.0 - _S)
_CHUNK = 16384  # rows per vectorised block in the exact-volume quadrature (bounds temporaries)


# --------------------------------------------------------------------------------------------
# geometry: exact sphere / axis-aligned box intersection
# --------------------------------------------------------------------------------------------
def _prim(x, rho):
    """Antiderivative of sqrt(rho^2 - x^2) for |x| <= rho."""
    rho_safe = np.where(rho > 0, rho, 1.0)
    t = np.clip(x / rho_safe, -1.0, 1.0)
    s = np.sqrt(np.maximum(rho * rho - x * x, 0.0))
    return 0.5 * (x * s + rho * rho * np.arcsin(t))


def _quadrant_area(a, b, rho):
    """Area of the disc x^2 + y^2 < rho^2 intersected with {x < a, y < b} (vectorised)."""
    a = np.clip(a, -rho, rho)
    b = np.clip(b, -rho, rho)
    w = np.sqrt(np.maximum(rho * rho - b * b, 0.0))
    pw = _prim(w, rho)  # _prim is odd in x; _prim(-rho) = -pi rho^2 / 4
    mid = b * (np.clip(a, -w, w) + w) + _prim(np.clip(a, -w, w), rho) + pw
    sides = 2.0 * (_prim(np.minimum(a, -w), rho) + _prim(np.maximum(a, w), rho) - pw) + (0.5 * np.pi) * rho * rho
    return mid + np.where(b >= 0.0, sides, 0.0)


def _slab_volume(r, zlo, zhi):
    """Volume of a sphere (radius r, centre at 0) between heights zlo < zhi (clipped)."""
    lo = np.clip(zlo, -r, r)
    hi = np.clip(zhi, -r, r)
    return np.pi * ((r * r * hi - hi ** 3 / 3.0) - (r * r * lo - lo ** 3 / 3.0))


def _corner_volume(a, b, r, zlo, zhi):
    """Volume of the sphere (centre 0, radius r) inside {x < a, y < b, zlo < z < zhi}.

    The disc area at each height is closed form. The height range is split at z = 0 and wherever the
    disc radius equals |a|, |b| or sqrt(a^2 + b^2), where the integrand has kinks. A piece where the disc lies
    wholly inside or wholly outside the quadrant is integrated in closed form; a piece where a cell edge
    cuts it is integrated by Gauss-Legendre in the polar angle (z = r sin(phi)), smoothstep-mapped.
    All arguments are 1-D arrays of the same length.
    """
    a = np.clip(a, -r, r)
    b = np.clip(b, -r, r)
    zl = np.clip(zlo, -r, r)
    zh = np.clip(zhi, -r, r)
    zh = np.maximum(zh, zl)
    r2 = r * r
    k1 = np.sqrt(np.maximum(r2 - a * a, 0.0))
    k2 = np.sqrt(np.maximum(r2 - b * b, 0.0))
    k3 = np.sqrt(np.maximum(r2 - a * a - b * b, 0.0))
    brk = np.stack([zl, zh, np.zeros_like(zl), k1, -k1, k2, -k2, k3, -k3], axis=1)
    brk = np.clip(brk, zl[:, None], zh[:, None])
    brk.sort(axis=1)
    zlo_k, zhi_k = brk[:, :-1], brk[:, 1:]  # (m, 8) pieces
    zmid = 0.5 * (zlo_k + zhi_k)
    rho_mid = np.sqrt(np.maximum(r2[:, None] - zmid * zmid, 0.0))
    inside = (rho_mid <= a[:, None]) & (rho_mid <= b[:, None])
    outside = (rho_mid <= -a[:, None]) | (rho_mid <= -b[:, None]) | (zhi_k <= zlo_k)
    out = np.where(inside, _slab_volume(r[:, None], zlo_k, zhi_k), 0.0).sum(axis=1)
    # only the pieces a cell edge cuts need the quadrature
    row, piece = np.nonzero(~inside & ~outside)
    rr = r[row]
    plo = np.arcsin(np.clip(zlo_k[row, piece] / rr, -1.0, 1.0))
    span = np.arcsin(np.clip(zhi_k[row, piece] / rr, -1.0, 1.0)) - plo
    ph = plo[:, None] + span[:, None] * _S_MAP[None, :]  # (p, g)
    rho = rr[:, None] * np.cos(ph)
    integrand = _quadrant_area(a[row][:, None], b[row][:, None], rho) * rho  # dz = r cos(phi) dphi
    np.add.at(out, row, (integrand @ _S_W) * span)
    return out


def _corner_volume_fast(a, b, r, zlo, zhi):
    """``_corner_volume`` with the trivial cases (empty, whole slab) done in closed form."""
    out = np.zeros_like(r)
    empty = (a <= -r) | (b <= -r) | (zhi <= zlo)
    full = (a >= r) & (b >= r) & ~empty
    out[full] = _slab_volume(r[full], zlo[full], zhi[full])
    work = np.flatnonzero(~empty & ~full)
    for s in range(0, work.size, _CHUNK):
        idx = work[s:s + _CHUNK]
        out[idx] = _corner_volume(a[idx], b[idx], r[idx], zlo[idx], zhi[idx])
    return out


def sphere_box_volume(center, radius, lo, hi):
    """Volume of spheres inside the axis-aligned box [lo, hi] (error below ~1e-9 of the sphere volume).

    ``center`` (N, 3), ``radius`` (N,), ``lo``/``hi`` 3-vectors, metres. Returns (N,) in m^3.
    """
    c = np.atleast_2d(np.asarray(center, dtype=float))
    r = np.broadcast_to(np.asarray(radius, dtype=float), (c.shape[0],)).copy()
    lo = np.asarray(lo, dtype=float)
    hi = np.asarray(hi, dtype=float)
    zlo = lo[2] - c[:, 2]
    zhi = hi[2] - c[:, 2]
    ax = (hi[0] - c[:, 0], lo[0] - c[:, 0])
    by = (hi[1] - c[:, 1], lo[1] - c[:, 1])
    v = (_corner_volume_fast(ax[0], by[0], r, zlo, zhi) - _corner_volume_fast(ax[1], by[0], r, zlo, zhi)
         - _corner_volume_fast(ax[0], by[1], r, zlo, zhi) + _corner_volume_fast(ax[1], by[1], r, zlo, zhi))
    return np.maximum(v, 0.0)


# --------------------------------------------------------------------------------------------
# input handling
# --------------------------------------------------------------------------------------------
def _parse_region(region):
    lo, hi = region
    lo = np.asarray(lo, dtype=float).reshape(3)
    hi = np.asarray(hi, dtype=float).reshape(3)
    if not np.all(hi > lo):
        raise ValueError(f"region: need x1 > x0, y1 > y0 and z1 > z0, got lo={lo.tolist()} hi={hi.tolist()}")
    return lo, hi


def _prepare(position, radius, density, region, period_y):
    pos = np.asarray(position, dtype=float)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise ValueError(f"position: expected shape (N, 3), got {pos.shape}")
    n = pos.shape[0]
    rad = np.asarray(radius, dtype=float)
    if rad.shape != (n,):
        raise ValueError(f"radius: expected shape ({n},), got {rad.shape}")
    rho = np.asarray(density, dtype=float)
    if rho.ndim == 0:
        rho = np.full(n, float(rho))
    elif rho.shape != (n,):
        raise ValueError(f"density: expected a scalar or shape ({n},), got {rho.shape}")
    if n and (np.any(rad <= 0) or not np.all(np.isfinite(rad))):
        raise ValueError("radius: every radius must be finite and > 0")
    lo, hi = _parse_region(region)
    if period_y is not None:
        period_y = float(period_y)
        if period_y <= 0:
            raise ValueError(f"period_y: must be > 0, got {period_y}")
        pos = pos.copy()
        pos[:, 1] = lo[1] + np.mod(pos[:, 1] - lo[1], period_y)
        lo_img = pos[:, 1] - rad < lo[1]
        hi_img = pos[:, 1] + rad > lo[1] + period_y
        img_lo = pos[hi_img].copy()
        img_lo[:, 1] -= period_y
        img_hi = pos[lo_img].copy()
        img_hi[:, 1] += period_y
        pos = np.concatenate([pos, img_lo, img_hi])
        rad = np.concatenate([rad, rad[hi_img], rad[lo_img]])
        rho = np.concatenate([rho, rho[hi_img], rho[lo_img]])
    inside = np.all((pos + rad[:, None] > lo) & (pos - rad[:, None] < hi), axis=1)
    return pos[inside], rad[inside], rho[inside], lo, hi


def default_cell_sizes(radius, cell_size=None, *, d_min=None, d_max=None):
    """(S1, S2) from the paper's rule, S1 = 2.5 d_max and S2 = 0.5 d_min, unless overridden.

    ``cell_size`` may be None, a float (S1 only) or an (S1, S2) pair; either entry may be None.
    """
    rad = np.asarray(radius, dtype=float)
    if d_max is None:
        d_max = 2.0 * float(rad.max()) if rad.size else None
    if d_min is None:
        d_min = 2.0 * float(rad.min()) if rad.size else None
    s1 = s2 = None
    if cell_size is not None:
        if np.ndim(cell_size) == 0:
            s1 = float(cell_size)
        else:
            if len(cell_size) != 2:
                raise ValueError("cell_size: expected a float S1 or a pair (S1, S2)")
            s1, s2 = cell_size
            s1 = None if s1 is None else float(s1)
            s2 = None if s2 is None else float(s2)
    if s1 is None:
        if d_max is None:
            raise ValueError("cell_size: no particles in the region, give cell_size=(S1, S2) or d_max/d_min")
        s1 = 2.5 * d_max
    if s2 is None:
        if d_min is None:
            raise ValueError("cell_size: no particles in the region, give cell_size=(S1, S2) or d_max/d_min")
        s2 = 0.5 * d_min
    if not (s1 > 0 and s2 > 0):
        raise ValueError(f"cell_size: S1 and S2 must be > 0, got S1={s1}, S2={s2}")
    return s1, s2


# --------------------------------------------------------------------------------------------
# density grid (eq. 15-17)
# --------------------------------------------------------------------------------------------
def _grid_mass(pos, rad, rho, lo, hi, nx, ny, nz):
    """Particle mass in each cell of an nx x ny x nz grid tiling [lo, hi]; returns (nx, ny, nz)."""
    L = hi - lo
    sx, sy, sz = L[0] / nx, L[1] / ny, L[2] / nz
    mass = np.zeros(nx * ny * nz)
    if pos.shape[0] == 0:
        return mass.reshape(nx, ny, nz)
    cx, cy, cz = pos[:, 0], pos[:, 1], pos[:, 2]
    ix0 = np.clip(np.floor((cx - rad - lo[0]) / sx).astype(np.int64), 0, nx - 1)
    ix1 = np.clip(np.floor((cx + rad - lo[0]) / sx).astype(np.int64), 0, nx - 1)
    iy0 = np.clip(np.floor((cy - rad - lo[1]) / sy).astype(np.int64), 0, ny - 1)
    iy1 = np.clip(np.floor((cy + rad - lo[1]) / sy).astype(np.int64), 0, ny - 1)
    iz0 = np.clip(np.floor((cz - rad - lo[2]) / sz).astype(np.int64), 0, nz - 1)
    iz1 = np.clip(np.floor((cz + rad - lo[2]) / sz).astype(np.int64), 0, nz - 1)
    spx = ix1 - ix0 + 1
    spy = iy1 - iy0 + 1
    for kz in range(int((iz1 - iz0).max()) + 1):
        sel_z = np.flatnonzero(iz1 - iz0 >= kz)
        izc = iz0[sel_z] + kz
        zlo = lo[2] + izc * sz - cz[sel_z]
        zhi = lo[2] + (izc + 1) * sz - cz[sel_z]
        r = rad[sel_z]
        kxmax = int(spx[sel_z].max())
        kymax = int(spy[sel_z].max())
        # F[i, j]: volume of the sphere in {x < X_i, y < Y_j} within this slab, where X_i, Y_j are the
        # grid lines from the particle's first cell on (the first one is the region's edge when the
        # sphere sticks out of the region, which is how the outside part is left out).
        # Only lines up to the particle's own span are needed (F beyond them feeds no cell).
        F = np.zeros((kxmax + 1, kymax + 1, sel_z.size))
        for i in range(kxmax + 1):
            a = lo[0] + (ix0[sel_z] + i) * sx - cx[sel_z]
            for j in range(kymax + 1):
                b = lo[1] + (iy0[sel_z] + j) * sy - cy[sel_z]
                need = np.flatnonzero((i <= spx[sel_z]) & (j <= spy[sel_z]))
                F[i, j, need] = _corner_volume_fast(a[need], b[need], r[need], zlo[need], zhi[need])
        w = rho[sel_z]
        for i in range(kxmax):
            for j in range(kymax):
                vol = F[i + 1, j + 1] - F[i, j + 1] - F[i + 1, j] + F[i, j]
                ok = (i < spx[sel_z]) & (j < spy[sel_z]) & (vol > 0)
                cell = ((ix0[sel_z] + i) * ny + (iy0[sel_z] + j)) * nz + izc
                mass += np.bincount(cell[ok], weights=(w * vol)[ok], minlength=mass.size)
    return mass.reshape(nx, ny, nz)


def _grid_shape(lo, hi, s1, cells_z):
    L = hi - lo
    nx = max(1, int(math.floor(L[0] / s1 * (1 + 1e-12))))
    ny = max(1, int(math.floor(L[1] / s1 * (1 + 1e-12))))
    nz = int(cells_z)
    if nz < 1:
        raise ValueError(f"cells_z: must be >= 1, got {cells_z}")
    return nx, ny, nz


def _mass_grid(pos, rad, rho, lo, hi, s1, cells_z):
    """Particle mass per density cell (nx, ny, nz) and the cell volume (m^3)."""
    nx, ny, nz = _grid_shape(lo, hi, s1, cells_z)
    mass = _grid_mass(pos, rad, rho, lo, hi, nx, ny, nz)
    L = hi - lo
    return mass, L[0] * L[1] * L[2] / (nx * ny * nz)


def density_map(position, radius, density, region, cell_size=None, *, cells_z=1, d_min=None, d_max=None,
                period_y=None):
    """Per-cell apparent density (kg/m^3) of the density grid, for a map plot.

    Returns a dict: ``density`` (nx, ny, nz) array in kg/m^3, ``mass`` (kg), ``cell_volume`` (m^3),
    ``x_edges``, ``y_edges``, ``z_edges`` (m) and ``cell_size`` (the requested S1). See the module docstring
    for the grid.
    """
    pos, rad, rho, lo, hi = _prepare(position, radius, density, region, period_y)
    s1, _ = default_cell_sizes(rad, cell_size, d_min=d_min, d_max=d_max)
    mass, vcell = _mass_grid(pos, rad, rho, lo, hi, s1, cells_z)
    nx, ny, nz = mass.shape
    return {
        "density": mass / vcell,
        "mass": mass,
        "cell_volume": vcell,
        "x_edges": np.linspace(lo[0], hi[0], nx + 1),
        "y_edges": np.linspace(lo[1], hi[1], ny + 1),
        "z_edges": np.linspace(lo[2], hi[2], nz + 1),
        "cell_size": s1,
    }


# --------------------------------------------------------------------------------------------
# surface profile (eq. 18) and coverage
# --------------------------------------------------------------------------------------------
def _height_map(pos, rad, lo, hi, s2x, s2y):
    L = hi - lo
    nx = max(1, int(math.ceil(L[0] / s2x * (1 - 1e-12))))
    ny = max(1, int(math.ceil(L[1] / s2y * (1 - 1e-12))))
    dx, dy = L[0] / nx, L[1] / ny
    xs = lo[0] + (np.arange(nx) + 0.5) * dx
    ys = lo[1] + (np.arange(ny) + 0.5) * dy
    H = np.full(nx * ny, lo[2])
    if pos.shape[0]:
        cx, cy, cz = pos[:, 0], pos[:, 1], pos[:, 2]
        i0 = np.maximum(np.ceil((cx - rad - xs[0]) / dx).astype(np.int64), 0)
        i1 = np.minimum(np.floor((cx + rad - xs[0]) / dx).astype(np.int64), nx - 1)
        j0 = np.maximum(np.ceil((cy - rad - ys[0]) / dy).astype(np.int64), 0)
        j1 = np.minimum(np.floor((cy + rad - ys[0]) / dy).astype(np.int64), ny - 1)
        spx = i1 - i0 + 1
        spy = j1 - j0 + 1
        keep = (spx > 0) & (spy > 0)
        order = np.flatnonzero(keep)[np.argsort(-spx[keep], kind="stable")]
        spx_o = spx[order]
        r2 = rad * rad
        for p in range(int(spx_o.max()) if order.size else 0):
            sel = order[: np.count_nonzero(spx_o > p)]  # spx_o is sorted descending
            ii = i0[sel] + p
            ddx2 = (xs[ii] - cx[sel]) ** 2
            for q in range(int(spy[sel].max())):
                m = spy[sel] > q
                s = sel[m]
                jj = j0[s] + q
                rr = r2[s] - ddx2[m] - (ys[jj] - cy[s]) ** 2
                ok = rr > 0
                if not np.any(ok):
                    continue
                h = cz[s][ok] + np.sqrt(rr[ok])
                np.maximum.at(H, ii[m][ok] * ny + jj[ok], h)
    return xs, ys, H.reshape(nx, ny)


def _line_ra(xs, H):
    """Ra of each column H[:, j] about its least-squares line in x; returns (ny,) and the fits."""
    if xs.size < 2:
        fit = np.broadcast_to(H.mean(axis=0), H.shape)
        return np.abs(H - fit).mean(axis=0), fit
    xc = xs - xs.mean()
    hm = H.mean(axis=0)
    slope = (xc @ (H - hm)) / (xc @ xc)
    fit = hm[None, :] + xc[:, None] * slope[None, :]
    return np.abs(H - fit).mean(axis=0), fit


def surface_profile(position, radius, region, cell_size=None, *, d_min=None, d_max=None, period_y=None,
                    spacing_y=None):
    """Top-surface height map and its eq.-18 roughness (see the module docstring).

    Returns a dict: ``x`` (nx,), ``y`` (ny,) sample coordinates (m); ``height`` (nx, ny) surface height
    (m, ``z0`` where the platform is bare); ``centre_line`` (nx, ny), each y line's least-squares line;
    ``ra_lines`` (ny,) Ra of each line (m); ``roughness_ra`` their mean (m); ``roughness_sa`` the areal
    mean absolute deviation about the least-squares plane (m); ``spacing`` (S2 used along x).
    ``spacing_y`` sets the spacing of the y lines (default S2).
    """
    dummy_rho = np.ones(np.asarray(radius).shape)
    pos, rad, _, lo, hi = _prepare(position, radius, dummy_rho, region, period_y)
    _, s2 = default_cell_sizes(rad, cell_size, d_min=d_min, d_max=d_max)
    s2y = s2 if spacing_y is None else float(spacing_y)
    xs, ys, H = _height_map(pos, rad, lo, hi, s2, s2y)
    ra_lines, fit = _line_ra(xs, H)
    # areal Sa about the least-squares plane h = c0 + c1 x + c2 y
    X, Y = np.meshgrid(xs - xs.mean(), ys - ys.mean(), indexing="ij")
    A = np.stack([np.ones(H.size), X.ravel(), Y.ravel()], axis=1)
    coef, *_ = np.linalg.lstsq(A, H.ravel(), rcond=None)
    sa = float(np.abs(H.ravel() - A @ coef).mean())
    return {
        "x": xs,
        "y": ys,
        "height": H,
        "centre_line": fit,
        "ra_lines": ra_lines,
        "roughness_ra": float(ra_lines.mean()),
        "roughness_sa": sa,
        "spacing": s2,
    }


def coverage_fraction(position, radius, region, *, samples=200_000, seed=0, period_y=None):
    """Fraction of the platform rectangle of ``region`` under at least one particle's projection.

    Estimated on ``samples`` stratified jittered points (one uniform point per cell of a near-square
    raster, fixed ``seed``). The test for each point is exact: with every sphere lifted to
    ``(x, y, sqrt(R^2 - r^2))`` (R the largest radius), the nearest lifted centre to the point ``(px, py, 0)``
    minimises the power distance ``|p - c|^2 - r^2``. The point is covered when that distance is below 0.
    """
    from scipy.spatial import cKDTree

    dummy_rho = np.ones(np.asarray(radius).shape)
    pos, rad, _, lo, hi = _prepare(position, radius, dummy_rho, region, period_y)
    if pos.shape[0] == 0:
        return 0.0
    L = hi - lo
    aspect = L[0] / L[1]
    nx = max(1, int(round(math.sqrt(samples * aspect))))
    ny = max(1, int(round(samples / nx)))
    rng = np.random.default_rng(seed)
    gx, gy = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    px = lo[0] + (gx.ravel() + rng.random(nx * ny)) * (L[0] / nx)
    py = lo[1] + (gy.ravel() + rng.random(nx * ny)) * (L[1] / ny)
    R = rad.max()
    lifted = np.column_stack([pos[:, 0], pos[:, 1], np.sqrt(np.maximum(R * R - rad * rad, 0.0))])
    tree = cKDTree(lifted)
    d, k = tree.query(np.column_stack([px, py, np.zeros_like(px)]), k=1)
    power = (px - pos[k, 0]) ** 2 + (py - pos[k, 1]) ** 2 - rad[k] ** 2
    return float(np.count_nonzero(power < 0.0) / px.size)


# --------------------------------------------------------------------------------------------
# public entry point
# --------------------------------------------------------------------------------------------
def bed_quality(position, radius, density, region, cell_size=None, *, cells_z=1, d_min=None, d_max=None,
                period_y=None, coverage_samples=200_000, profile=False):
    """Bed-quality indices of the particles in ``region`` (paper eq. 15-18, plus coverage).

    Parameters
    ----------
    position : (N, 3) sphere centres, m.  radius : (N,) m.  density : scalar or (N,) kg/m^3.
    region : ((x0, y0, z0), (x1, y1, z1)) measurement box, m; z0 is the platform.
    cell_size : None (the paper's rule, S1 = 2.5 d_max, S2 = 0.5 d_min), a float S1, or an (S1, S2) pair.
    cells_z : number of equal slabs the density columns are split into (default 1: full height).
    d_min, d_max : diameters the default cell sizes come from (default: the particles in the region).
    period_y : period along y when the bed is periodic along the roller axis (see the module docstring).
    coverage_samples : sample points for ``coverage``.
    profile : if True, also return the surface-profile and density-map arrays (keys ``profile``,
        ``density_map``).

    Returns
    -------
    dict with ``apparent_density`` (kg/m^3), ``density_std`` (kg/m^3, NaN with a single cell),
    ``roughness_ra`` (m), ``roughness_sa`` (m), ``coverage`` (0-1), ``filled_cell_fraction`` (0-1),
    ``mean_height`` (m above z0), ``mass`` (kg in the grid), ``n_particles`` (spheres meeting the region),
    ``cell_size`` (S1, S2) requested, ``cell_shape`` (nx, ny, nz), ``n_cells``, ``cell_dims`` (m, the real
    cell edges),
    ``profile_shape`` (samples along x, y lines), ``d_min``, ``d_max`` (m, the diameters used).
    """
    pos, rad, rho, lo, hi = _prepare(position, radius, density, region, period_y)
    s1, s2 = default_cell_sizes(rad, cell_size, d_min=d_min, d_max=d_max)
    mass, vcell = _mass_grid(pos, rad, rho, lo, hi, s1, cells_z)
    nx, ny, nz = mass.shape
    cell_rho = (mass / vcell).ravel()
    xs, ys, H = _height_map(pos, rad, lo, hi, s2, s2)
    ra_lines, fit = _line_ra(xs, H)
    X, Y = np.meshgrid(xs - xs.mean(), ys - ys.mean(), indexing="ij")
    A = np.stack([np.ones(H.size), X.ravel(), Y.ravel()], axis=1)
    coef, *_ = np.linalg.lstsq(A, H.ravel(), rcond=None)
    out = {
        "apparent_density": float(mass.sum() / (vcell * mass.size)),
        "density_std": float(np.std(cell_rho, ddof=1)) if cell_rho.size > 1 else float("nan"),
        "roughness_ra": float(ra_lines.mean()),
        "roughness_sa": float(np.abs(H.ravel() - A @ coef).mean()),
        "coverage": coverage_fraction(pos, rad, (lo, hi), samples=coverage_samples) if rad.size else 0.0,
        "filled_cell_fraction": float(np.count_nonzero(mass.sum(axis=2) > 0) / (nx * ny)),
        "mean_height": float(H.mean() - lo[2]),
        "mass": float(mass.sum()),
        "n_particles": int(rad.size),
        "cell_size": (s1, s2),
        "cell_shape": (nx, ny, nz),
        "n_cells": int(nx * ny * nz),
        "cell_dims": tuple(float((hi[a] - lo[a]) / m) for a, m in enumerate((nx, ny, nz))),
        "profile_shape": (xs.size, ys.size),
        "d_min": 2.0 * float(rad.min()) if d_min is None and rad.size else d_min,
        "d_max": 2.0 * float(rad.max()) if d_max is None and rad.size else d_max,
    }
    if profile:
        out["profile"] = {"x": xs, "y": ys, "height": H, "centre_line": fit, "ra_lines": ra_lines}
        out["density_map"] = {
            "density": mass / vcell,
            "x_edges": np.linspace(lo[0], hi[0], nx + 1),
            "y_edges": np.linspace(lo[1], hi[1], ny + 1),
            "z_edges": np.linspace(lo[2], hi[2], nz + 1),
        }
    return out
