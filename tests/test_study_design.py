"""Designs (paper section 2.4, Tables 3 and 4): CCD geometry, Box-Behnken, coding, seeds."""
import math
import os

import numpy as np
import pandas as pd
import pytest

from taichi_dem.study.design import (
    Factor,
    box_behnken,
    central_composite,
    make_design,
    rotatable_alpha,
    to_coded,
    to_natural,
)

DATA = os.path.join(os.path.dirname(__file__), "data", "table4.csv")
VS = Factor("vs", 100.0, 250.0, units="mm/s", param="vs_mm_s")
D50 = Factor("d50", 50.0, 100.0, units="µm", param="d50_um")


def test_ccd_two_factors_is_the_papers_13_run_design():
    d = central_composite([VS, D50])
    assert d.n_runs == 13 and d.n_center == 5
    assert d.alpha == pytest.approx(math.sqrt(2.0), abs=1e-15)
    assert list(d.point_type).count("factorial") == 4 and list(d.point_type).count("axial") == 4
    lv = d.levels()
    assert lv["vs"] == pytest.approx([175 - 75 * math.sqrt(2), 100, 175, 250, 175 + 75 * math.sqrt(2)], abs=1e-12)
    assert lv["d50"] == pytest.approx([75 - 25 * math.sqrt(2), 50, 75, 100, 75 + 25 * math.sqrt(2)], abs=1e-12)


def test_ccd_levels_match_table4_to_printed_digits():
    # Table 3 prints 39.46 µm; Table 4 (and the rotatable design) have 39.64.
    table = pd.read_csv(DATA)
    d = central_composite([VS, D50])
    for name in ("vs", "d50"):
        ours = sorted({round(v, 2) for v in d.natural[:, d.names.index(name)]})
        theirs = sorted(set(table[name].round(2)))
        assert ours == pytest.approx(theirs, abs=0.01 + 1e-9)
    assert round(75 - 25 * math.sqrt(2), 2) == 39.64 and round(75 + 25 * math.sqrt(2), 2) == 110.36
    assert round(175 - 75 * math.sqrt(2), 2) == 68.93 and round(175 + 75 * math.sqrt(2), 2) == 281.07
    # and the multiset of design points is Table 4's (run order aside)
    ours = np.array(sorted(map(tuple, np.round(d.natural, 2))))
    theirs = np.array(sorted(map(tuple, table[["vs", "d50"]].to_numpy())))
    np.testing.assert_allclose(ours, theirs, rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("k", [2, 3, 4])
def test_rotatable_ccd_has_equal_prediction_variance_on_spheres(k):
    from taichi_dem.study.rsm import _term_matrix, model_terms

    factors = [Factor(f"x{i}", -1.0, 1.0) for i in range(k)]
    d = central_composite(factors)
    assert d.alpha == pytest.approx((2.0**k) ** 0.25) == rotatable_alpha(k)
    assert d.n_runs == 2**k + 2 * k + 5
    terms = model_terms(k)
    X = _term_matrix(d.coded, terms)
    M = np.linalg.inv(X.T @ X)
    rng = np.random.default_rng(0)
    for r in (0.5, 1.0, 1.3):
        u = rng.standard_normal((20, k))
        pts = r * u / np.linalg.norm(u, axis=1, keepdims=True)
        F = _term_matrix(pts, terms)
        v = np.einsum("ij,jk,ik->i", F, M, F)
        assert np.ptp(v) < 1e-10 * v.mean()  # rotatable: variance depends on the radius only
    # the face-centred design is not rotatable
    dfc = central_composite(factors, face="centred")
    assert dfc.alpha == 1.0 and np.abs(dfc.coded).max() == 1.0


def test_box_behnken_three_factors():
    f = [Factor(n, 0.0, 2.0) for n in "abc"]
    d = box_behnken(f, n_center=3)
    assert d.n_runs == 15
    non_centre = d.coded[np.array(d.point_type) != "center"]
    assert np.all(np.sum(non_centre != 0, axis=1) == 2)  # edge midpoints: two factors at ±1
    assert len({tuple(r) for r in non_centre}) == 12
    with pytest.raises(ValueError):
        box_behnken(f[:2])
    assert make_design("box-behnken", f).n_runs == 17


def test_coded_natural_round_trip_and_seeds():
    d = central_composite([VS, D50], seed=10)
    assert np.allclose(to_coded(d.factors, d.natural), d.coded)
    assert np.allclose(to_natural(d.factors, d.coded), d.natural)
    assert VS.to_coded(250.0) == 1.0 and D50.to_natural(-1.0) == 50.0
    centre_seeds = [s for s, t in zip(d.seeds, d.point_type) if t == "center"]
    assert len(set(centre_seeds)) == 5  # centre replicates differ in their packing
    assert len(set(d.seeds)) == d.n_runs
    cases = d.cases({"ratio": 0.5})
    assert cases[0]["ratio"] == 0.5 and {"vs_mm_s", "d50_um", "seed"} <= set(cases[0])
    assert [c["seed"] for c in cases] == list(d.seeds)


def test_randomized_order_is_a_permutation():
    a = central_composite([VS, D50])
    b = central_composite([VS, D50], randomize=True, seed=3)
    assert sorted(map(tuple, a.coded)) == sorted(map(tuple, b.coded))
    assert not np.array_equal(a.coded, b.coded)


def test_invalid_factor_and_kind():
    with pytest.raises(ValueError):
        Factor("vs", 2.0, 1.0)
    with pytest.raises(ValueError):
        Factor("a*b", 0.0, 1.0)
    with pytest.raises(ValueError):
        make_design("plackett", [VS, D50])


def test_replicated_design_repeats_every_point_with_its_own_seeds():
    from taichi_dem.study.design import replicates_for

    d = central_composite([VS, D50], n_center=5, seed=3)
    r = d.replicated(3)
    assert r.n_runs == 39 and r.replicates == 3 and d.replicates == 1
    assert np.array_equal(r.coded, np.vstack([d.coded] * 3)) and r.point_type == d.point_type * 3
    assert r.seeds[:13] == d.seeds and len(set(r.seeds)) == 39  # replicate 0 is the design itself
    assert r.to_frame().replicate.tolist() == [0] * 13 + [1] * 13 + [2] * 13
    assert "replicate" not in d.to_frame()
    assert [c["seed"] for c in r.cases()] == list(r.seeds)
    with pytest.raises(ValueError, match="replicates must be an integer >= 1"):
        d.replicated(0)
    # standard error sd / sqrt(k) at most 1 % of the mean
    assert replicates_for(20.0, 500.0) == 16  # (20 / 5)^2
    assert replicates_for(21.0, 500.0) == 18  # 17.64 -> 18
    assert replicates_for(0.0, 500.0) == 1
    k = replicates_for(34.6, 466.0, target=0.01)
    assert 34.6 / np.sqrt(k) <= 0.01 * 466.0 < 34.6 / np.sqrt(k - 1)
    with pytest.raises(ValueError, match="mean must be"):
        replicates_for(1.0, 0.0)


def test_study_config_replicates_round_trip_and_range():
    from taichi_dem.study.pipeline import ConfigError, StudyConfig

    c = StudyConfig.from_dict({"replicates": 3})
    assert c.replicates == 3 and StudyConfig.from_dict(c.to_dict()).replicates == 3
    assert StudyConfig().replicates == 1
    with pytest.raises(ConfigError, match="replicates: must be an integer >= 1, got 0"):
        StudyConfig.from_dict({"replicates": 0})
