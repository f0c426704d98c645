"""Bed-quality indices (taichi_dem.metrics) on synthetic beds with known answers."""
import math
import time

import numpy as np
import pytest
from scipy import integrate

from taichi_dem import metrics
from taichi_dem.insertion import SizeDistribution, lattice_heap, random_packing

RHO = 1000.0  # kg/m3 (PA3200, paper Table 1)
D = 50e-6  # m


def sc_lattice(nx, ny, nz, d=D, origin=(0.0, 0.0, 0.0)):
    """Touching spheres on a simple-cubic lattice, centres at (i + 1/2) d from ``origin``."""
    i, j, k = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
    pos = (np.stack([i.ravel(), j.ravel(), k.ravel()], axis=1) + 0.5) * d + np.asarray(origin)
    return pos, np.full(pos.shape[0], 0.5 * d)


# ---------------------------------------------------------------------------------------------
# exact sphere-box volume
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("h", [0.01, 0.3, 0.8, 1.0, 1.5, 1.95])
@pytest.mark.parametrize("axis", [0, 1, 2])
def test_sphere_cut_by_one_plane_is_a_cap(h, axis):
    r = 1.0
    lo = np.full(3, -5.0)
    lo[axis] = r - h  # keep a cap of height h
    v = metrics.sphere_box_volume([[0, 0, 0]], [r], lo, np.full(3, 5.0))[0]
    cap = math.pi * h * h * (3 * r - h) / 3
    assert abs(v - cap) < 1e-7 * (4 / 3 * math.pi)


def _wedge_reference(a, b):
    """Volume of the unit sphere in {x > a, y > b}, by 2-D adaptive quadrature of the column height."""
    f = lambda y, x: 2.0 * math.sqrt(max(1.0 - x * x - y * y, 0.0))  # noqa: E731
    low = lambda x: max(b, -math.sqrt(max(1.0 - x * x, 0.0)))  # noqa: E731
    top = lambda x: max(math.sqrt(max(1.0 - x * x, 0.0)), low(x))  # noqa: E731
    k = math.sqrt(max(1.0 - b * b, 0.0))  # where the line y = b leaves the disc: split there
    edges = sorted({max(a, -1.0), 1.0} | {e for e in (-k, k) if max(a, -1.0) < e < 1.0})
    return sum(integrate.dblquad(f, x0, x1, low, top, epsabs=1e-13, epsrel=1e-12)[0]
               for x0, x1 in zip(edges[:-1], edges[1:]))


@pytest.mark.parametrize("a,b", [(0.3, 0.2), (-0.3, 0.5), (0.6, 0.6), (-0.7, -0.2)])
def test_sphere_in_two_half_spaces_matches_quadrature(a, b):
    v = metrics.sphere_box_volume([[0, 0, 0]], [1.0], (a, b, -2), (2, 2, 2))[0]
    assert abs(v - _wedge_reference(a, b)) < 1e-7 * (4 / 3 * math.pi)


def test_sphere_box_volume_random_boxes_against_monte_carlo():
    rng = np.random.default_rng(3)
    pts = rng.uniform(-1, 1, (1_500_000, 3))
    pts = pts[(pts ** 2).sum(axis=1) < 1.0]
    V = 4 / 3 * math.pi
    for _ in range(8):
        lo = rng.uniform(-1.1, 0.6, 3)
        hi = lo + rng.uniform(0.2, 1.5, 3)
        exact = metrics.sphere_box_volume([[0, 0, 0]], [1.0], lo, hi)[0]
        frac = np.mean(np.all((pts > lo) & (pts < hi), axis=1))
        sigma = math.sqrt(max(frac * (1 - frac), 1e-6) / pts.shape[0]) * V
        assert abs(exact - V * frac) < 5 * sigma + 1e-6


def test_symmetric_cuts_are_exact_fractions():
    V = 4 / 3 * math.pi
    octant = metrics.sphere_box_volume([[0, 0, 0]], [1.0], (0, 0, 0), (3, 3, 3))[0]
    quarter_slab = metrics.sphere_box_volume([[0, 0, 0]], [1.0], (0, 0, -0.5), (3, 3, 0.5))[0]
    slab = math.pi * (1.0 - 1.0 / 12.0)  # sphere volume between z = -1/2 and 1/2
    assert octant == pytest.approx(V / 8, rel=1e-8)
    assert quarter_slab == pytest.approx(slab / 4, rel=1e-8)


# ---------------------------------------------------------------------------------------------
# mass split between cells
# ---------------------------------------------------------------------------------------------
def test_sphere_at_cell_corner_splits_its_mass_in_four_equal_parts():
    s1 = 3 * D
    region = ((0, 0, 0), (2 * s1, 2 * s1, D))
    pos = np.array([[s1, s1, 0.5 * D]])  # on the corner shared by the 4 cells
    out = metrics.density_map(pos, [0.5 * D], RHO, region, cell_size=(s1, None))
    m = out["mass"][:, :, 0]
    full = RHO * math.pi / 6 * D ** 3
    assert m.shape == (2, 2)
    assert m.sum() == pytest.approx(full, rel=1e-9)
    np.testing.assert_allclose(m, full / 4, rtol=1e-6)


def test_off_centre_sphere_over_a_corner_matches_exact_pieces_and_conserves_mass():
    # cells of 2 x 2 um... scaled: a sphere of radius 1 over the corner (0, 0) of a 2 x 2 grid of cells
    r = 1.0
    region = ((-3.0, -3.0, -1.5), (3.0, 3.0, 1.5))  # cells of 3 x 3, the shared corner at (0, 0)
    c = np.array([[0.3, -0.2, 0.1]])
    out = metrics.density_map(c, [r], 1.0, region, cell_size=(3.0, None))
    m = out["mass"][:, :, 0]
    V = 4 / 3 * math.pi
    assert m.sum() == pytest.approx(V, rel=1e-9)  # nothing lost or duplicated
    # cell (1, 1) is x > 0, y > 0: the wedge {x > -0.3, y > 0.2} of the unit sphere at the origin
    assert m[1, 1] == pytest.approx(_wedge_reference(-0.3, 0.2), abs=1e-7 * V)
    assert m[0, 0] == pytest.approx(_wedge_reference(0.3, -0.2), abs=1e-7 * V)
    assert m[1, 0] == pytest.approx(_wedge_reference(-0.3, -0.2), abs=1e-7 * V)


def test_parts_outside_the_region_do_not_count():
    region = ((0, 0, 0), (10 * D, 10 * D, 10 * D))
    full = RHO * math.pi / 6 * D ** 3
    cases = [((0, 5 * D, 5 * D), 0.5), ((0, 0, 5 * D), 0.25), ((0, 0, 0), 0.125),
             ((10 * D, 10 * D, 10 * D), 0.125), ((-D, 5 * D, 5 * D), 0.0)]
    for c, frac in cases:
        q = metrics.bed_quality(np.array([c], dtype=float), [0.5 * D], RHO, region,
                                cell_size=(2.5 * D, 0.5 * D))
        assert q["mass"] == pytest.approx(frac * full, rel=1e-7, abs=1e-30)


def test_grid_mass_matches_a_cell_by_cell_reference_on_a_random_bed():
    rng = np.random.default_rng(5)
    psd = SizeDistribution.normal(D, 0.2 * D)
    lo, hi = np.array([0, 0, 0.0]), np.array([12 * D, 8 * D, 4 * D])
    pos, rad = random_packing(lo - 0.5 * D, hi + 0.5 * D, 0.5 * psd.sample(200, rng), rng)
    dens = rng.uniform(900, 1100, rad.size)
    region = (lo, hi)
    s1 = 1.3 * D  # smaller than a diameter: spheres span up to 3 cells per side
    out = metrics.density_map(pos, rad, dens, region, cell_size=(s1, None), cells_z=2)
    nx, ny, nz = out["mass"].shape
    xe, ye, ze = out["x_edges"], out["y_edges"], out["z_edges"]
    ref = np.zeros((nx, ny, nz))
    for i in range(nx):
        for j in range(ny):
            for k in range(nz):
                v = metrics.sphere_box_volume(pos, rad, (xe[i], ye[j], ze[k]), (xe[i + 1], ye[j + 1], ze[k + 1]))
                ref[i, j, k] = np.sum(v * dens)
    np.testing.assert_allclose(out["mass"], ref, rtol=1e-9, atol=1e-12 * ref.max())


# ---------------------------------------------------------------------------------------------
# synthetic beds
# ---------------------------------------------------------------------------------------------
def test_simple_cubic_lattice():
    pos, rad = sc_lattice(20, 10, 3)
    region = ((0, 0, 0), (20 * D, 10 * D, 3 * D))
    q = metrics.bed_quality(pos, rad, RHO, region)
    # default S1 = 2.5 d_max: 8 x 4 columns of exactly 2.5 d, each holding 2.5 lattice columns' mass
    assert q["cell_size"] == pytest.approx((2.5 * D, 0.5 * D))
    assert q["cell_shape"] == (8, 4, 1)
    assert q["apparent_density"] == pytest.approx(RHO * math.pi / 6, rel=1e-5)  # brief: 0.5 %
    assert q["density_std"] < 1e-5 * q["apparent_density"]
    # the S2 = d/2 raster samples each top sphere at the same offset: a flat profile (to round-off)
    assert q["roughness_ra"] < 1e-12
    # touching discs on a square lattice cover pi/4 of the platform (sampling error ~1e-3)
    assert q["coverage"] == pytest.approx(math.pi / 4, abs=4e-3)
    assert q["filled_cell_fraction"] == 1.0
    assert q["n_particles"] == 600


def test_two_offset_layers_cover_the_platform():
    a, r = sc_lattice(24, 24, 1)
    b, _ = sc_lattice(24, 24, 1, origin=(-0.5 * D, -0.5 * D, D))  # centres over the gaps of layer a
    pos = np.concatenate([a, b])
    rad = np.full(pos.shape[0], 0.5 * D)
    region = ((2 * D, 2 * D, 0), (22 * D, 22 * D, 2 * D))
    q = metrics.bed_quality(pos, rad, RHO, region)
    assert q["coverage"] > 0.997


def test_half_covered_platform():
    pos, rad = sc_lattice(10, 10, 2)  # covers x < 10 d of a 20 d platform
    region = ((0, 0, 0), (20 * D, 10 * D, 2 * D))
    q = metrics.bed_quality(pos, rad, RHO, region, profile=True)
    rho_sc = RHO * math.pi / 6
    assert q["coverage"] == pytest.approx(0.5 * math.pi / 4, abs=4e-3)  # half of the full-lattice value
    assert q["filled_cell_fraction"] == 0.5
    assert q["apparent_density"] == pytest.approx(0.5 * rho_sc, rel=1e-5)
    cells = q["density_map"]["density"][:, :, 0]  # 8 x 4 cells of 2.5 d; the edge at x = 10 d
    assert cells.shape == (8, 4)
    np.testing.assert_allclose(cells[:4], rho_sc, rtol=1e-5)  # density of the covered half
    np.testing.assert_allclose(cells[4:], 0.0, atol=1e-9)
    n = cells.size
    assert q["density_std"] == pytest.approx(0.5 * rho_sc * math.sqrt(n / (n - 1)), rel=1e-5)


def test_half_of_the_platform_fully_covered():
    # two offset layers cover every point of x < 10 d (see the test above) except the strip
    # 9.5 d < x < 10 d, where only the right halves of the last column of discs lie
    a, _ = sc_lattice(10, 12, 1)
    b, _ = sc_lattice(10, 13, 1, origin=(-0.5 * D, -0.5 * D, D))
    pos = np.concatenate([a, b])
    rad = np.full(pos.shape[0], 0.5 * D)
    region = ((0, 2 * D, 0), (20 * D, 10 * D, 2 * D))
    q = metrics.bed_quality(pos, rad, RHO, region)
    expected = 0.5 - (1 - math.pi / 4) * 0.5 / 20
    assert q["coverage"] == pytest.approx(expected, abs=3e-3)


def test_one_layer_step_roughness():
    lower, _ = sc_lattice(40, 8, 1)
    upper, _ = sc_lattice(20, 8, 1, origin=(0, 0, D))  # a second layer on x < 20 d
    pos = np.concatenate([lower, upper])
    rad = np.full(pos.shape[0], 0.5 * D)
    region = ((0, 0, 0), (40 * D, 8 * D, 2 * D))
    q = metrics.bed_quality(pos, rad, RHO, region, profile=True)
    h = q["profile"]["height"]
    assert h.shape == (80, 16)
    # each line is a step of one diameter; the Ra of a step of height H about its least-squares line is
    # 5 H / 24 (continuum; 0.1 % above for 80 samples)
    x = q["profile"]["x"]
    step = D * (x < 20 * D)
    discrete = np.mean(np.abs(step - np.polyval(np.polyfit(x, step, 1), x)))
    assert q["roughness_ra"] == pytest.approx(discrete, rel=1e-9)
    assert q["roughness_ra"] == pytest.approx(5 * D / 24, rel=2e-3)
    np.testing.assert_allclose(q["profile"]["ra_lines"], q["roughness_ra"], rtol=1e-9)
    assert q["roughness_sa"] == pytest.approx(q["roughness_ra"], rel=1e-9)  # the step runs along x only


def test_least_squares_centre_line_removes_a_uniform_slope():
    # a monolayer whose columns climb 0.2 d each: sampled at d/4 and 3d/4 of every column, the profile is a
    # staircase of 0.2 d steps about a centre line of slope ~0.2, with residuals of ~+-0.05 d
    pos, rad = sc_lattice(40, 8, 1)
    pos[:, 2] += 0.2 * (pos[:, 0] - 0.5 * D)
    region = ((0, 0, 0), (40 * D, 8 * D, 10 * D))
    q = metrics.bed_quality(pos, rad, RHO, region, profile=True)
    prof = q["profile"]
    x = prof["x"]
    col = np.floor(x / D)
    expected = 0.5 * D + 0.2 * col * D + math.sqrt((0.5 * D) ** 2 - 2 * (0.25 * D) ** 2)
    np.testing.assert_allclose(prof["height"], np.repeat(expected[:, None], 16, axis=1), rtol=0, atol=1e-15)
    slope, icpt = np.polyfit(x, expected, 1)
    ra_ref = np.mean(np.abs(expected - (slope * x + icpt)))
    np.testing.assert_allclose(prof["centre_line"][:, 3], slope * x + icpt, rtol=0, atol=1e-15)
    assert slope == pytest.approx(0.2, rel=1e-3)
    assert q["roughness_ra"] == pytest.approx(ra_ref, rel=1e-9)
    assert q["roughness_ra"] == pytest.approx(0.05 * D, rel=0.01)  # the slope (8 d over the bed) is removed


def test_height_map_matches_brute_force():
    rng = np.random.default_rng(11)
    psd = SizeDistribution.normal(D, 0.25 * D)
    lo, hi = np.array([0, 0, 0.0]), np.array([16 * D, 8 * D, 3 * D])
    pos, rad = random_packing(lo, hi, 0.5 * psd.sample(110, rng), rng)
    prof = metrics.surface_profile(pos, rad, (lo, hi), cell_size=(None, 0.3 * D))
    X, Y = np.meshgrid(prof["x"], prof["y"], indexing="ij")
    dx2 = (X[..., None] - pos[:, 0]) ** 2 + (Y[..., None] - pos[:, 1]) ** 2
    top = np.where(dx2 < rad ** 2, pos[:, 2] + np.sqrt(np.maximum(rad ** 2 - dx2, 0)), -np.inf).max(axis=-1)
    ref = np.maximum(top, 0.0)  # bare platform at z0 = 0
    np.testing.assert_allclose(prof["height"], ref, rtol=0, atol=1e-15)
    ra_ref = np.mean([np.mean(np.abs(ref[:, j] - np.polyval(np.polyfit(prof["x"], ref[:, j], 1), prof["x"])))
                      for j in range(ref.shape[1])])
    assert prof["roughness_ra"] == pytest.approx(ra_ref, rel=1e-9)


def test_coverage_of_polydisperse_discs_matches_brute_force():
    rng = np.random.default_rng(12)
    psd = SizeDistribution.lognormal(D, 0.35)  # radii from 17 to 143 um: nearest centre != covering disc
    lo, hi = np.array([0, 0, 0.0]), np.array([30 * D, 15 * D, 3 * D])
    pos, rad = random_packing(lo, hi, 0.5 * psd.sample(120, rng), rng)
    cov = metrics.coverage_fraction(pos, rad, (lo, hi))
    X, Y = np.meshgrid((np.arange(600) + 0.5) / 600 * 30 * D, (np.arange(300) + 0.5) / 300 * 15 * D,
                       indexing="ij")  # a 0.05 d raster
    inside = ((X[..., None] - pos[:, 0]) ** 2 + (Y[..., None] - pos[:, 1]) ** 2 < rad ** 2).any(axis=-1)
    assert 0.2 < inside.mean() < 0.95
    assert cov == pytest.approx(inside.mean(), abs=4e-3)


# ---------------------------------------------------------------------------------------------
# grid-size dependence (paper Figures 3-4)
# ---------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def random_bed():
    rng = np.random.default_rng(2024)
    psd = SizeDistribution.normal(D, 0.16 * D)
    lo, hi = np.array([0.0, 0.0, 0.0]), np.array([2.4e-3, 1.2e-3, 0.2e-3])
    n = int(0.2 * np.prod(hi - lo) / (math.pi / 6 * psd.moment(3)))
    pos, rad = random_packing(lo, hi, 0.5 * psd.sample(n, rng), rng)
    return pos, rad, (lo, hi), psd


def test_density_std_rises_as_cells_shrink_and_mean_density_does_not_move(random_bed):
    pos, rad, region, psd = random_bed
    std, mean = [], []
    for f in (10.0, 5.0, 2.5, 1.5, 1.0):
        q = metrics.bed_quality(pos, rad, RHO, region, cell_size=(f * psd.d_max, None), d_min=psd.d_min,
                                d_max=psd.d_max, coverage_samples=1000)
        std.append(q["density_std"])
        mean.append(q["apparent_density"])
    assert np.all(np.diff(std) > 0), std  # Figure 3: more, smaller cells -> larger std
    assert std[-1] > 2.5 * std[0]
    np.testing.assert_allclose(mean, mean[0], rtol=1e-9)  # the split is exact, so eq. 15 is grid-free
    # the default follows the rule S1 >= 2.5 d_max
    q = metrics.bed_quality(pos, rad, RHO, region, d_min=psd.d_min, d_max=psd.d_max, coverage_samples=1000)
    assert q["cell_dims"][0] >= 2.5 * psd.d_max and q["cell_dims"][1] >= 2.5 * psd.d_max
    assert q["cell_dims"][0] < 2.5 * psd.d_max * 1.1


def test_roughness_converges_as_profile_spacing_shrinks_default_on_plateau(random_bed):
    pos, rad, region, psd = random_bed
    ra = {}
    for f in (4.0, 2.0, 1.0, 0.5, 0.25, 0.125):
        ra[f] = metrics.surface_profile(pos, rad, region, cell_size=(None, f * psd.d_min))["roughness_ra"]
    finest = ra[0.125]
    assert abs(ra[0.5] - finest) < 0.02 * finest  # the default S2 = 0.5 d_min is on the plateau (Figure 4)
    assert abs(ra[0.25] - finest) < 0.01 * finest
    assert abs(ra[4.0] - finest) > abs(ra[0.5] - finest)  # a coarse profile misses the gaps
    default = metrics.bed_quality(pos, rad, RHO, region, d_min=psd.d_min, d_max=psd.d_max)
    assert default["cell_size"][1] == pytest.approx(0.5 * psd.d_min)
    assert default["roughness_ra"] == pytest.approx(ra[0.5], rel=1e-12)


# ---------------------------------------------------------------------------------------------
# options, inputs, speed
# ---------------------------------------------------------------------------------------------
def test_periodic_y_counts_a_wrapped_sphere_once_in_full():
    pos, rad = sc_lattice(20, 10, 2)
    region = ((0, 0, 0), (20 * D, 10 * D, 2 * D))
    ref = metrics.bed_quality(pos, rad, RHO, region)
    shifted = pos.copy()
    shifted[:, 1] = np.mod(shifted[:, 1] + 0.3 * D, 10 * D)  # spheres now cut by y = 0 and y = 10 d
    no_period = metrics.bed_quality(shifted, rad, RHO, region)
    q = metrics.bed_quality(shifted, rad, RHO, region, period_y=10 * D)
    assert no_period["apparent_density"] < 0.99 * ref["apparent_density"]
    assert q["apparent_density"] == pytest.approx(ref["apparent_density"], rel=1e-6)
    assert q["coverage"] == pytest.approx(ref["coverage"], abs=5e-3)


def test_density_array_and_scalar_agree_and_mass_scales():
    pos, rad = sc_lattice(10, 10, 2)
    region = ((0, 0, 0), (10 * D, 10 * D, 2 * D))
    a = metrics.bed_quality(pos, rad, RHO, region)
    b = metrics.bed_quality(pos, rad, np.full(rad.size, RHO), region)
    c = metrics.bed_quality(pos, rad, 2 * RHO, region)
    assert a["apparent_density"] == b["apparent_density"]
    assert c["apparent_density"] == pytest.approx(2 * a["apparent_density"], rel=1e-12)


def test_cell_size_forms_and_bad_input():
    pos, rad = sc_lattice(10, 10, 1)
    region = ((0, 0, 0), (10 * D, 10 * D, D))
    q = metrics.bed_quality(pos, rad, RHO, region, cell_size=5 * D)
    assert q["cell_shape"][:2] == (2, 2) and q["cell_size"] == pytest.approx((5 * D, 0.5 * D))
    q = metrics.bed_quality(pos, rad, RHO, region, cell_size=(5 * D, 0.25 * D))
    assert q["profile_shape"] == (40, 40)
    with pytest.raises(ValueError, match="region"):
        metrics.bed_quality(pos, rad, RHO, ((0, 0, 0), (0, 1, 1)))
    with pytest.raises(ValueError, match="radius"):
        metrics.bed_quality(pos, rad[:-1], RHO, region)
    with pytest.raises(ValueError, match="density"):
        metrics.bed_quality(pos, rad, np.ones(3), region)
    one = metrics.bed_quality(pos, rad, RHO, region, cell_size=20 * D)
    assert one["cell_shape"] == (1, 1, 1) and math.isnan(one["density_std"])


def test_does_not_import_taichi():
    import subprocess
    import sys

    code = ("import sys, taichi_dem.metrics, taichi_dem.insertion, taichi_dem.io; "
            "print('taichi' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_two_hundred_thousand_particles_in_seconds():
    rng = np.random.default_rng(0)
    psd = SizeDistribution.normal(D, 0.16 * D)
    pos, rad = lattice_heap((0, 0, 0), (20e-3, 4e-3, 1.2e-3), psd, rng)
    pos, rad = pos[:200_000], rad[:200_000]
    assert rad.size == 200_000
    t0 = time.perf_counter()
    q = metrics.bed_quality(pos, rad, RHO, ((0, 0, 0), (20e-3, 4e-3, 1.2e-3)))
    elapsed = time.perf_counter() - t0
    assert elapsed < 30.0, elapsed  # ~1 s on an idle 2-core machine; loose so a loaded CI does not flake
    assert q["n_particles"] == 200_000 and 0 < q["apparent_density"] < RHO
