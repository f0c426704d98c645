"""Long-range electrostatics of a charged layer periodic in x and y, above a grounded platform (host side).

The paper's Coulomb force (eq. 13) between every pair of charges, summed over every periodic copy in x
and y; with a grounded conducting platform (the plane z = ``floor``), every charge q at height z also has
an image -q at 2 floor - z that acts on every charge (a sphere's own image is eq. 14). A charged layer's
field does not fall off with distance, so no cutoff gives it (``python -m benchmarks cutoffs``); the sum
is split the Ewald way, with the Gaussian width 1/alpha:

* near: every pair (and image) closer than ``cutoff``: eq. 13, clamped inside contact at r_i + r_j
  (eq. 14: 2 max(h, r_i) for a sphere's own image), minus the smooth part erf(alpha r)/r^2 - (2 alpha /
  sqrt(pi)) exp(-alpha^2 r^2)/r that the far part carries. Beyond the cutoff the rest, erfc(alpha r)/r^2
  + ..., is dropped (4e-4 of 1/r^2 at alpha cutoff = 3).
* far, lateral waves: the smooth part of every charge and image on a mesh periodic in x and y, with a
  vacuum gap in z between the slab's copies (a lateral wave k decays as exp(-k |dz|), so the copies are
  ``gap`` lateral box lengths apart: exp(-2 pi gap) of it leaks); charges spread to the mesh and the field
  read back with the three-point (TSC) weights, whose transfer function is divided out; the field by ik
  differentiation (FFT, :mod:`scipy.fft`).
* far, the lateral mean (the k_x = k_y = 0 wave): exactly, as charged sheets smeared in z: E_z(z) = (2 pi
  k / A) sum_j q_j erf(alpha (z - z_j)), A = L_x L_y (Gauss's law: an infinite sheet's field is 2 pi k
  sigma on either side), from a fine histogram of the charges in z.

SI units: positions in m, charges in C, forces in N. Nothing here imports Taichi. A
:class:`~taichi_dem.simulation.Simulation` with ``ContactModel(long_range=SlabEwald())`` evaluates the far
part here (:func:`far_forces`) and the near part on the device (:mod:`taichi_dem.coulomb_near`) every
``SlabEwald.refresh_steps`` steps and at every list build, and holds their sum in between: the Coulomb
force changes on the scale of a particle diameter, and a list is built before any particle has moved half
the skin (0.05 d_max by default). :func:`slab_forces` is the whole sum on the host, the reference.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy import fft, signal, special
from scipy.spatial import cKDTree

from .errors import plain

K_COULOMB = 8.9875517923e9  # 1/(4 pi eps0), N m^2 C^-2 (taichi_dem.forces.cohesion)
SHEET_BINS_PER_WIDTH = 20  # histogram bins in z per Gaussian width 1/alpha (the lateral mean)


@dataclass(frozen=True)
class SlabEwald:
    """Settings of the long-range Coulomb sum (``ContactModel(long_range=SlabEwald())``).

    ``cutoff_diameters``: the near sum's reach, in largest particle diameters; ``alpha_cutoff``: alpha
    times that reach (the far part's Gaussian width is reach / alpha_cutoff); ``mesh``: alpha times the
    mesh spacing; ``gap``: vacuum between the slab's periodic copies in z, in lateral box lengths;
    ``refresh_steps``: steps between two evaluations (the force is held in between); every list
    build (a particle moved half the skin) evaluates it too."""

    cutoff_diameters: float = 3.0
    alpha_cutoff: float = 3.0
    mesh: float = 0.7
    gap: float = 1.0
    refresh_steps: int = 200

    def __post_init__(self):
        for field, lo, hi in (("cutoff_diameters", 0.5, 20.0), ("alpha_cutoff", 1.0, 6.0), ("mesh", 0.1, 2.0),
                              ("gap", 0.5, 10.0)):
            v = getattr(self, field)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi):
                raise ValueError(f"SlabEwald: {field} must be in [{lo:g}, {hi:g}], got {plain(v)!r}")
        r = self.refresh_steps
        if not (isinstance(r, (int, np.integer)) and 1 <= r <= 100_000):
            raise ValueError(f"SlabEwald: refresh_steps must be an integer in [1, 100000], got {plain(r)!r}")

    def parameters(self, d_max: float) -> dict:
        """(cutoff, alpha, mesh spacing) in SI for particles of largest diameter ``d_max`` (m)."""
        cutoff = self.cutoff_diameters * d_max
        alpha = self.alpha_cutoff / cutoff
        return dict(cutoff=cutoff, alpha=alpha, spacing=self.mesh / alpha, gap=self.gap)


def slab_forces(position, charge, radius, lo, hi, *, floor=None, cutoff, alpha, spacing, gap=1.0):
    """Coulomb force (N, 3) on every charge of a layer periodic in x and y over [lo, hi) (m).

    ``floor``: height of a grounded conducting platform (every charge's image acts on every charge),
    or None. ``cutoff``, ``alpha``, ``spacing``, ``gap``: see the module docstring
    (:meth:`SlabEwald.parameters`). The cutoff must be under half of each lateral length."""
    pos, q, lo, L = _layer(position, charge, lo, hi, floor)
    if not cutoff < 0.5 * L.min():
        raise ValueError(f"slab_forces: cutoff {cutoff:.4g} m must be < half the smaller lateral length "
                         f"{0.5 * L.min():.4g} m (a wider box, or a smaller SlabEwald.cutoff_diameters)")
    if len(pos) == 0 or not np.any(q):
        return np.zeros((len(pos), 3))
    r = np.asarray(radius, dtype=float).reshape(-1)
    src, qs = _sources(pos, q, floor)
    rs = r if floor is None else np.concatenate([r, r])
    return _near(pos, q, r, src, qs, rs, lo, L, cutoff, alpha) + _far(pos, q, src, qs, lo, L, alpha, spacing, gap)


def far_forces(position, charge, lo, hi, *, floor=None, alpha, spacing, gap=1.0):
    """The far part alone (N, 3): the smooth Gaussians' field of every charge and image (mesh and
    sheets), times each charge; :func:`slab_forces` less its near sum (which the device adds)."""
    pos, q, lo, L = _layer(position, charge, lo, hi, floor)
    if len(pos) == 0 or not np.any(q):
        return np.zeros((len(pos), 3))
    src, qs = _sources(pos, q, floor)
    return _far(pos, q, src, qs, lo, L, alpha, spacing, gap)


def _layer(position, charge, lo, hi, floor):
    """(positions wrapped into the box in x and y, charges, lo, lateral lengths); refuses a particle
    below the platform."""
    pos = np.array(position, dtype=float).reshape(-1, 3)
    q = np.asarray(charge, dtype=float).reshape(-1)
    lo = np.asarray(lo, dtype=float)
    L = np.asarray(hi, dtype=float)[:2] - lo[:2]
    pos[:, :2] = lo[:2] + np.mod(pos[:, :2] - lo[:2], L)
    if floor is not None and len(pos) and np.any(pos[:, 2] < floor):
        k = int(np.argmin(pos[:, 2]))
        raise ValueError(f"long-range charges: particle {k} is below the grounded platform "
                         f"(z = {pos[k, 2]:.4g} m < {float(floor):.4g} m)")
    return pos, q, lo, L


def _sources(pos, q, floor):
    """The charges and, over a grounded platform, their images: (positions, charges)."""
    if floor is None:
        return pos, q
    return np.vstack([pos, pos * (1.0, 1.0, -1.0) + (0.0, 0.0, 2.0 * floor)]), np.concatenate([q, -q])


def _far(pos, q, src, qs, lo, L, alpha, spacing, gap):
    f = q[:, None] * _mesh_field(pos, src, qs, lo, L, alpha, spacing, gap)
    f[:, 2] += q * _sheet_field(pos[:, 2], src[:, 2], qs, L[0] * L[1], alpha)
    return f


def _near(pos, q, r, src, qs, rs, lo, L, cutoff, alpha, chunk=20000):
    """Eq. 13 (clamped) minus its smooth part, over every source closer than the cutoff."""
    zlo = src[:, 2].min() - cutoff
    zspan = 2.0 * (src[:, 2].max() - zlo + cutoff)  # no wrap in z: a copy is out of reach
    off = np.array([lo[0], lo[1], zlo])
    box = [L[0], L[1], zspan]
    tree = cKDTree(np.minimum(src - off, np.nextafter(box, 0)), boxsize=box)
    n = len(pos)
    f = np.zeros((n, 3))
    for a in range(0, n, chunk):
        sub = cKDTree(np.minimum(pos[a:a + chunk] - off, np.nextafter(box, 0)), boxsize=box)
        m = sub.sparse_distance_matrix(tree, cutoff, output_type="ndarray")
        i, j = m["i"] + a, m["j"]
        keep = j != i  # a charge and itself (its own image is j = i + n)
        i, j = i[keep], j[keep]
        d = src[j] - pos[i]
        d[:, :2] -= L * np.round(d[:, :2] / L)
        dist = np.linalg.norm(d, axis=1)
        ok = dist > 0.0  # coincident centres: no direction, no force (as eq. 13 in the kernels)
        i, j, d, dist = i[ok], j[ok], d[ok], dist[ok]
        clamp = np.maximum(dist, r[i] + rs[j])
        mag = -K_COULOMB * q[i] * qs[j] * (1.0 / clamp**2 - _smooth(dist, alpha))  # along d, on i
        for c in range(3):
            f[:, c] += np.bincount(i, weights=mag * d[:, c] / dist, minlength=n)
    return f


def _smooth(r, alpha):
    """The far part's radial force per charge product (1/m^2): erf(ar)/r^2 - 2a/sqrt(pi) exp(-a^2 r^2)/r."""
    x = alpha * r
    series = 4.0 * alpha**3 * r / (3.0 * math.sqrt(math.pi)) * (1.0 - 0.6 * x * x)
    with np.errstate(divide="ignore", invalid="ignore"):
        exact = special.erf(x) / r**2 - 2.0 * alpha / math.sqrt(math.pi) * np.exp(-x * x) / r
    return np.where(x < 1e-3, series, exact)


def _tsc(u, size):
    """Three-point weights (3, N) and cell indices (3, N) of positions u (in cells, a cell's centre at
    an integer), wrapped into [0, size)."""
    m = np.floor(u + 0.5)
    s = u - m
    w = np.stack([0.5 * (0.5 - s) ** 2, 0.75 - s * s, 0.5 * (0.5 + s) ** 2])
    idx = np.mod(m.astype(np.int64) + np.arange(-1, 2)[:, None], size)
    return w, idx


def _spread(u, sizes):
    """Flat mesh indices (27, N) and weights (27, N) of positions u (N, 3) in cells."""
    (wx, ix), (wy, iy), (wz, iz) = (_tsc(u[:, a], sizes[a]) for a in range(3))
    w = (wx[:, None, None] * wy[None, :, None] * wz[None, None, :]).reshape(27, -1)
    flat = ((ix[:, None, None] * sizes[1] + iy[None, :, None]) * sizes[2] + iz[None, None, :]).reshape(27, -1)
    return flat, w


def _mesh_field(pos, src, qs, lo, L, alpha, spacing, gap):
    """The smooth part's field (N, 3, V/m) at pos from the sources' lateral waves (k_x, k_y) != 0."""
    z0 = math.floor((src[:, 2].min() - 2.0 * spacing) / spacing) * spacing  # on a fixed lattice in z
    height = (src[:, 2].max() + 2.0 * spacing - z0) + gap * L.max()
    sizes = tuple(fft.next_fast_len(max(4, math.ceil(length / spacing))) for length in (L[0], L[1], height))
    h = (L[0] / sizes[0], L[1] / sizes[1], spacing)
    origin = np.array([lo[0], lo[1], z0])
    flat, w = _spread((src - origin) / h, sizes)
    rho = np.bincount(flat.ravel(), weights=(w * qs).ravel(), minlength=math.prod(sizes))
    rho = rho.reshape(sizes) / math.prod(h)
    green, ik = _green(sizes, h, float(alpha))
    phi = fft.rfftn(rho, workers=-1) * green
    flat, w = _spread((pos - origin) / h, sizes)
    e = np.empty((len(pos), 3))
    for a in range(3):
        grid = fft.irfftn(ik[a] * phi, s=sizes, workers=-1).ravel()
        e[:, a] = (grid[flat] * w).sum(axis=0)
    return e


@lru_cache(maxsize=4)
def _green(sizes, h, alpha):
    """The far part's Green's function on the mesh, with the TSC transfer function divided out twice
    (spreading and reading back) and the lateral mean (k_x = k_y = 0) left out; and -i k per axis (zero at
    the Nyquist wave), for the field by differentiation. Cached: a mesh changes only when the layer grows
    by whole FFT sizes."""
    k = [2.0 * math.pi * fft.fftfreq(sizes[0], h[0]), 2.0 * math.pi * fft.fftfreq(sizes[1], h[1]),
         2.0 * math.pi * fft.rfftfreq(sizes[2], h[2])]
    kx, ky, kz = np.meshgrid(*k, indexing="ij", sparse=True)
    k2 = kx * kx + ky * ky + kz * kz
    tsc = 1.0
    for ka, ha in zip((kx, ky, kz), h):
        tsc = tsc * np.sinc(ka * ha / (2.0 * math.pi)) ** 3  # np.sinc(x) = sin(pi x) / (pi x)
    lateral = (kx * kx + ky * ky) > 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        green = np.where(lateral, 4.0 * math.pi * K_COULOMB * np.exp(-k2 / (4.0 * alpha**2)) / k2 / tsc**2, 0.0)
    ik = tuple(-1j * np.where(np.abs(ka) >= math.pi / ha * (1.0 - 1e-12), 0.0, ka) for ka, ha in zip((kx, ky, kz), h))
    return green, ik


def _sheet_field(z, zs, qs, area, alpha):
    """E_z (V/m) at heights z of the sources' lateral mean: sheets smeared as the far part's Gaussians."""
    dz = 1.0 / (alpha * SHEET_BINS_PER_WIDTH)
    z0 = min(z.min(), zs.min()) - dz
    m = int(math.ceil((max(z.max(), zs.max()) - z0) / dz)) + 2  # grid points z0 + k dz, k < m
    u = (zs - z0) / dz
    b = np.floor(u).astype(np.int64)
    t = u - b
    hist = np.bincount(b, qs * (1.0 - t), minlength=m) + np.bincount(b + 1, qs * t, minlength=m)
    kernel = special.erf(alpha * dz * np.arange(-(m - 1), m))  # lags -(m-1) ... m-1
    grid = signal.fftconvolve(hist[:m], kernel)[m - 1:2 * m - 1]  # at point k: sum_b hist[b] K(k - b)
    grid *= 2.0 * math.pi * K_COULOMB / area
    return np.interp(z, z0 + np.arange(m) * dz, grid)
