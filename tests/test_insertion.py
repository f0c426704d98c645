"""Size distributions, non-overlapping insertion and charge assignment (taichi_dem.insertion)."""
import math
import warnings

import numpy as np
import pytest
from scipy import stats
from scipy.spatial import cKDTree

from taichi_dem.insertion import (
    SizeDistribution,
    charge_from_generation_factor,
    lattice_heap,
    random_packing,
)

D50 = 50e-6
N = 100_000


def min_gap(pos, rad, period=(0.0, 0.0, 0.0)):
    """Smallest surface gap between any two spheres (negative = overlap); minimum image along the
    sides with a period > 0."""
    L = np.asarray(period, dtype=float)
    per = L > 0
    Lsafe = np.where(per, L, 1.0)
    q = np.where(per, np.mod(pos, Lsafe), pos - pos.min(axis=0))
    box = np.where(per, L, 10 * (np.ptp(pos, axis=0) + 1.0))
    pairs = cKDTree(q, boxsize=box).query_pairs(2 * rad.max() * 1.0001, output_type="ndarray")
    if pairs.size == 0:
        return np.inf
    d = pos[pairs[:, 0]] - pos[pairs[:, 1]]
    d = np.where(per, d - L * np.round(d / Lsafe), d)
    return float((np.linalg.norm(d, axis=1) - rad[pairs[:, 0]] - rad[pairs[:, 1]]).min())


# ---------------------------------------------------------------------------------------------
# size distributions
# ---------------------------------------------------------------------------------------------
def test_normal_sampler_reproduces_d50_and_spread():
    dist = SizeDistribution.normal(D50, 8e-6)
    d = dist.sample(N, np.random.default_rng(1))
    assert d.shape == (N,)
    assert d.min() >= dist.d_min and d.max() <= dist.d_max
    assert dist.d_min == pytest.approx(D50 - 24e-6) and dist.d_max == pytest.approx(D50 + 24e-6)
    se_median = 1.2533 * 8e-6 / math.sqrt(N)
    assert abs(np.median(d) - D50) < 5 * se_median
    assert dist.d50 == pytest.approx(D50, rel=1e-12)
    truncated_std = 8e-6 * stats.truncnorm(-3, 3).std()  # 0.9866 sigma
    assert dist.std == pytest.approx(truncated_std, rel=1e-9)
    assert np.std(d) == pytest.approx(truncated_std, rel=0.01)  # s.e. of a std ~0.25 % at 1e5
    assert np.mean(d) == pytest.approx(D50, abs=5 * 8e-6 / math.sqrt(N))
    # the CDF matches the empirical one
    for q in (0.1, 0.25, 0.75, 0.9):
        assert np.mean(d <= dist.quantile(q)) == pytest.approx(q, abs=0.005)


def test_lognormal_sampler_reproduces_d50_and_sigma():
    sigma = 0.25
    dist = SizeDistribution.lognormal(D50, sigma)
    d = dist.sample(N, np.random.default_rng(2))
    assert d.min() >= dist.d_min and d.max() <= dist.d_max
    assert dist.d_min == pytest.approx(D50 * math.exp(-3 * sigma))
    se = 1.2533 * sigma / math.sqrt(N)
    assert abs(np.log(np.median(d) / D50)) < 5 * se
    assert np.std(np.log(d)) == pytest.approx(sigma * stats.truncnorm(-3, 3).std(), rel=0.01)
    assert dist.std == pytest.approx(np.std(d), rel=0.01)


def test_custom_bounds_are_respected_and_validated():
    dist = SizeDistribution.normal(D50, 15e-6, d_min=30e-6, d_max=80e-6)
    d = dist.sample(20_000, 3)
    assert d.min() >= 30e-6 and d.max() <= 80e-6
    assert np.mean(d < 35e-6) > 0.01  # the truncation really is at 30 um, not at d50 - 3 sigma
    with pytest.raises(ValueError, match="d_min"):
        SizeDistribution.normal(D50, 5e-6, d_min=60e-6)
    with pytest.raises(ValueError, match="std"):
        SizeDistribution.normal(D50, -1.0)
    mono = SizeDistribution.monodisperse(D50)
    assert np.all(mono.sample(10, 0) == D50) and mono.d_min == mono.d_max == D50


def test_description_is_json_and_distinguishes_distributions(tmp_path):
    import json

    a = SizeDistribution.normal(D50, 8e-6)
    b = SizeDistribution.normal(D50, 9e-6)
    assert json.loads(json.dumps(a.to_dict())) == a.to_dict()
    assert a.to_dict() != b.to_dict()
    t = SizeDistribution.tabulated([20e-6, 50e-6, 90e-6], [0, 0.5, 1.0])
    assert json.dumps(t.to_dict())


def test_sampling_is_reproducible_with_a_seed():
    dist = SizeDistribution.lognormal(D50, 0.2)
    np.testing.assert_array_equal(dist.sample(100, 7), dist.sample(100, np.random.default_rng(7)))
    assert not np.array_equal(dist.sample(100, 7), dist.sample(100, 8))


def test_csv_round_trip_number_basis(tmp_path):
    table = SizeDistribution.tabulated([20e-6, 30e-6, 40e-6, 60e-6, 90e-6], [0, 0.1, 0.45, 0.9, 1.0])
    path = tmp_path / "psd.csv"
    table.to_csv(path)
    back = SizeDistribution.from_csv(path, basis="number")
    np.testing.assert_allclose(back.table_d, table.table_d, rtol=1e-15)
    np.testing.assert_allclose(back.table_cdf, table.table_cdf, rtol=1e-15)
    assert back.d_min == 20e-6 and back.d_max == 90e-6
    # linear between table points: the median is at 40 + 20 * (0.05 / 0.45) um
    assert back.d50 == pytest.approx(40e-6 + 20e-6 * 0.05 / 0.45, rel=1e-12)
    d = back.sample(N, 4)
    assert np.mean(d <= 30e-6) == pytest.approx(0.1, abs=0.005)
    assert np.mean(d <= 60e-6) == pytest.approx(0.9, abs=0.005)


def test_csv_percent_micrometres_and_parametric_round_trip(tmp_path):
    dist = SizeDistribution.lognormal(D50, 0.3)
    path = tmp_path / "psd_pct.csv"
    dist.to_csv(path, n=301, percent=True, diameter_unit="um")
    text = path.read_text().splitlines()
    assert text[0] == "diameter_um,cumulative_percent"
    assert float(text[-1].split(",")[1]) == pytest.approx(100.0)
    back = SizeDistribution.from_csv(path, basis="number", diameter_unit="um")  # 0-100 detected
    assert back.d50 == pytest.approx(D50, rel=2e-3)
    assert back.d_min == pytest.approx(dist.d_min, rel=1e-9) and back.d_max == pytest.approx(dist.d_max, rel=1e-9)
    for q in (0.1, 0.9):
        assert back.quantile(q) == pytest.approx(dist.quantile(q), rel=5e-3)


def test_csv_volume_basis_converts_to_number(tmp_path):
    sigma = 0.3
    dist = SizeDistribution.lognormal(D50, sigma)
    path = tmp_path / "psd_q3.csv"
    dist.to_csv(path, n=401, basis="volume")
    back = SizeDistribution.from_csv(path)  # basis="volume" is the default
    # the table's volume median is the Hatch-Choate value (truncation at 3 sigma moves it a little)
    assert dist.volume_quantile(0.5) == pytest.approx(D50 * math.exp(3 * sigma ** 2), rel=0.01)
    # read back as volume, turned into the number distribution: the number median is recovered
    assert back.d50 == pytest.approx(D50, rel=0.01)
    assert back.volume_quantile(0.5) == pytest.approx(dist.volume_quantile(0.5), rel=0.005)
    # reading the same Q3 table as if it were by number gives the (larger) volume median instead
    wrong = SizeDistribution.from_csv(path, basis="number")
    assert wrong.d50 == pytest.approx(dist.volume_quantile(0.5), rel=0.005)


def test_csv_errors_name_the_column(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("diameter,cumulative\n1e-5,0\n2e-5,0.5\n3e-5,0.8\n")
    with pytest.raises(ValueError, match="cumulative"):
        SizeDistribution.from_csv(bad, basis="number")
    bad.write_text("diameter,cumulative\n1e-5,0\n2e-5,0.6\n3e-5,0.5\n4e-5,1\n")
    with pytest.raises(ValueError, match="cumulative"):
        SizeDistribution.from_csv(bad, basis="number")
    bad.write_text("diameter,cumulative\n1e-5,0\n2e-5,1\n")
    with pytest.raises(ValueError, match="basis"):
        SizeDistribution.from_csv(bad, basis="mass")


# ---------------------------------------------------------------------------------------------
# random packing
# ---------------------------------------------------------------------------------------------
def test_random_packing_places_all_without_overlap_inside_the_box():
    rng = np.random.default_rng(10)
    dist = SizeDistribution.normal(D50, 10e-6)
    radii = 0.5 * dist.sample(2000, rng)
    lo, hi = np.zeros(3), np.array([1.5e-3, 1.0e-3, 0.8e-3])
    pos, rad = random_packing(lo, hi, radii, rng)
    assert pos.shape == (2000, 3) and rad.shape == (2000,)
    np.testing.assert_allclose(np.sort(rad), np.sort(radii))
    assert min_gap(pos, rad) >= 0.0
    assert np.all(pos - rad[:, None] >= lo) and np.all(pos + rad[:, None] <= hi)
    phi = np.sum(4 / 3 * np.pi * rad ** 3) / np.prod(hi - lo)
    assert phi > 0.1


def test_random_packing_periodic_side_has_no_overlap_across_it():
    rng = np.random.default_rng(11)
    radii = np.full(1500, 25e-6)
    lo, hi = np.zeros(3), np.array([1e-3, 0.5e-3, 1e-3])
    pos, rad = random_packing(lo, hi, radii, rng, periodic=(False, True, False))
    assert rad.size == 1500
    L = np.array([0.0, 0.5e-3, 0.0])
    assert min_gap(pos, rad, period=L) >= 0.0
    assert min_gap(pos, rad) >= 0.0
    assert np.all((pos[:, 1] >= 0) & (pos[:, 1] < 0.5e-3))
    crossing = np.count_nonzero((pos[:, 1] < 25e-6) | (pos[:, 1] > 0.5e-3 - 25e-6))
    assert crossing > 0  # spheres do sit across the periodic boundary


def test_random_packing_too_full_raises_or_returns_fewer():
    rng = np.random.default_rng(12)
    radii = np.full(1000, 25e-6)  # solid fraction 0.39 > the random-insertion jamming limit
    lo, hi = np.zeros(3), np.full(3, 0.55e-3)
    with pytest.raises(ValueError, match=r"radii: placed \d+ of 1000.*lo/hi"):
        random_packing(lo, hi, radii, rng, max_attempts=100)
    with pytest.warns(RuntimeWarning, match="placed"):
        pos, rad = random_packing(lo, hi, radii, np.random.default_rng(12), max_attempts=100, allow_fewer=True)
    assert 400 < rad.size < 1000
    assert min_gap(pos, rad) >= 0.0
    with pytest.raises(ValueError, match="radii"):
        random_packing(lo, hi, [1e-3], rng)  # larger than the box


def test_random_packing_is_reproducible():
    radii = np.full(300, 20e-6)
    a = random_packing((0, 0, 0), (1e-3, 1e-3, 1e-3), radii, 5)
    b = random_packing((0, 0, 0), (1e-3, 1e-3, 1e-3), radii, 5)
    np.testing.assert_array_equal(a[0], b[0])


# ---------------------------------------------------------------------------------------------
# lattice heap
# ---------------------------------------------------------------------------------------------
def test_lattice_heap_fills_bottom_up_without_overlap():
    rng = np.random.default_rng(20)
    dist = SizeDistribution.normal(D50, 8e-6)
    radii = 0.5 * dist.sample(5000, rng)
    lo, hi = np.zeros(3), np.array([2e-3, 1e-3, 2e-3])
    pos, rad = lattice_heap(lo, hi, radii, rng)
    assert rad.size == 5000
    np.testing.assert_array_equal(rad, radii)
    assert min_gap(pos, rad) >= 0.0
    assert np.all(pos - rad[:, None] >= lo) and np.all(pos + rad[:, None] <= hi)
    pitch = 2 * radii.max() * 1.001
    layers = np.floor(pos[:, 2] / (2e-3 / np.floor(2e-3 / pitch))).astype(int)
    per_layer = np.bincount(layers)
    full_layer = int(np.floor(2e-3 / pitch) * np.floor(1e-3 / pitch))
    assert np.all(per_layer[:-1] == full_layer)  # every layer but the top one is full
    assert np.std(pos[:, 0] - np.round(pos[:, 0] / pitch) * pitch) > 0  # it is jittered


def test_lattice_heap_from_distribution_fills_every_site_and_is_periodic_safe():
    rng = np.random.default_rng(21)
    dist = SizeDistribution.normal(D50, 8e-6)
    lo, hi = np.zeros(3), np.array([1e-3, 0.6e-3, 0.5e-3])
    pos, rad = lattice_heap(lo, hi, dist, rng, periodic=(False, True, False))
    pitch = dist.d_max * 1.001
    assert rad.size == int(np.prod(np.floor((hi - lo) / pitch)))
    assert np.all(2 * rad >= dist.d_min) and np.all(2 * rad <= dist.d_max)
    assert min_gap(pos, rad, period=(0.0, 0.6e-3, 0.0)) >= 0.0


def test_lattice_heap_too_many_and_fast():
    with pytest.raises(ValueError, match="radii: 1000 spheres asked"):
        lattice_heap((0, 0, 0), (0.5e-3, 0.5e-3, 0.5e-3), np.full(1000, 25e-6), 0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pos, rad = lattice_heap((0, 0, 0), (0.5e-3, 0.5e-3, 0.5e-3), np.full(1000, 25e-6), 0, allow_fewer=True)
    assert rad.size == 9 ** 3
    import time

    t0 = time.perf_counter()
    pos, rad = lattice_heap((0, 0, 0), (10e-3, 5e-3, 1e-3), np.full(200_000, 25e-6), 0)
    assert time.perf_counter() - t0 < 2.0 and rad.size == 200_000


# ---------------------------------------------------------------------------------------------
# charge
# ---------------------------------------------------------------------------------------------
def test_charge_formula_value_and_sign_options():
    q = charge_from_generation_factor(25e-6)
    assert float(q) == pytest.approx(6.258656561894271e-15, rel=1e-9)  # 0.03 * 4 pi eps0 r^2 * 3 MV/m
    r = np.array([10e-6, 20e-6, 40e-6])
    qs = charge_from_generation_factor(r, factor=0.1, breakdown_field=1e6)
    np.testing.assert_allclose(qs / r ** 2, qs[0] / r[0] ** 2)  # scales as r^2
    assert qs[1] == pytest.approx(0.1 * 4 * math.pi * 8.8541878128e-12 * (20e-6) ** 2 * 1e6, rel=1e-12)
    assert np.all(charge_from_generation_factor(r, sign=-1) < 0)
    rr = np.full(10_000, 25e-6)
    qr = charge_from_generation_factor(rr, sign="random", rng=3)
    assert set(np.unique(np.sign(qr))) == {-1.0, 1.0}
    assert abs(np.mean(qr > 0) - 0.5) < 0.03
    np.testing.assert_array_equal(qr, charge_from_generation_factor(rr, sign="random", rng=3))
    np.testing.assert_allclose(np.abs(qr), float(q))
    with pytest.raises(ValueError, match="sign"):
        charge_from_generation_factor(r, sign=2)
