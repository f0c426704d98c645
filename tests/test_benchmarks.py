"""The benchmark suite (benchmarks/) runs at tiny sizes and writes its CSV; benchmarks themselves never assert.

Each subcommand runs in its own process (``python -m benchmarks ...``, as users run it): the benchmarks
re-initialise Taichi between cases, which must not reset the Taichi of the other tests in this process.  The quick,
test-only settle (``--settle-scale``) is shared by the throughput and stress runs through one output folder.
"""
import csv
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # benchmarks/ is not an installed package


#: the smallest spreading case that lays a layer: a 4 mm roller at 300 mm/s, one 100 µm layer of
#: D50 = 50 µm (normal PSD) on a 0.3 mm strip, dt 0.35 t_R, settled to 1e-2 M g D50
TINY_SPREAD = ("vs_mm_s=300,roller_diameter_mm=4,psd=normal,layers=1,layer_thickness_um=100,width_mm=0.3,"
               "length_mm=0.3,settle_energy=0.01,dt_fraction=0.35,frames=0")


@pytest.fixture(scope="module")
def out(tmp_path_factory):
    return tmp_path_factory.mktemp("bench_out")


def bench(*args, timeout=600):
    env = dict(os.environ, MPLBACKEND="Agg", TI_LOG_LEVEL="error")
    proc = subprocess.run([sys.executable, "-m", "benchmarks", *map(str, args)], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc.stdout


def rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_throughput_tiny(out):
    results = out / "RESULTS.md"
    text = bench("throughput", "--n", 500, "--steps", 20, "--warmup", 10, "--precision", "f64",
                 "--variants", "epsd", "--term-variants", "none,epsd+full+noteam", "--phase-reps", 2,
                 "--settle-scale", 0.1,
                 "--peers", "--peer-rounds", 2, "--out", out, "--record", "--results", results)
    assert "expected duration" in text
    r = rows(out / "throughput.csv")
    ours = [x for x in r if x["code"] == "taichi_dem"]
    assert {x["variant"] for x in ours} == {"epsd", "none", "epsd+full+noteam"}
    assert all(x["status"] == "ok" for x in ours), [x["status"] for x in ours]
    used = {x["variant"]: x["pair_list"] for x in ours}  # each variant's terms reach the Simulation
    assert used == {"epsd": "slabs", "none": "slabs", "epsd+full+noteam": "full"}, used
    for x in ours:
        assert float(x["particle_steps_per_s"]) > 0 and float(x["bytes_per_particle"]) > 100
        assert float(x["t_forces_us"]) > 0 and 0.0 <= float(x["phi_after"]) < 0.75
    assert (out / "throughput_scaling.png").exists()
    md = results.read_text()
    assert md.count("<!-- bench:throughput-cpu:begin -->") == 1 and "Machine:" in md
    if "LIGGGHTS is not installed" not in text:  # paired rounds: one row per round, ratio of the two speeds
        paired = rows(out / "throughput_paired.csv")
        assert [int(x["round"]) for x in paired] == [1, 2], paired
        for x in paired:
            assert x["status"] == "ok", x
            assert math.isclose(float(x["ratio"]), float(x["taichi_Mps"]) / float(x["liggghts2_Mps"]), rel_tol=1e-9)
        assert "Paired rounds" in md and any(f"| {k} of 2 |" in md for k in range(3)), md[-2000:]


def test_paired_summary_counts_rounds_at_the_target():
    from benchmarks.throughput import paired_summary

    rounds = [{"N": 10, "variant": "epsd", "round": k + 1, "ratio": q, "status": "ok"}
              for k, q in enumerate([1.2, 1.6, 1.5, 2.0])] + [{"N": 10, "variant": "epsd", "round": 5,
                                                                "ratio": math.nan, "status": "error: x"}]
    (s,) = paired_summary(rounds)
    assert s["rounds"] == 4 and s["reached"] == "3 of 4"
    assert s["median"] == pytest.approx(1.55) and s["min"] == 1.2 and s["max"] == 2.0


@pytest.mark.skipif(not Path("/proc/cpuinfo").exists(), reason="no /proc/cpuinfo")
def test_machine_line_names_the_cpu_with_its_family_and_caches():
    from benchmarks.common import cpu_model

    text = Path("/proc/cpuinfo").read_text()
    name = next((ln.split(":", 1)[1].strip() for ln in text.splitlines() if ln.lower().startswith("model name")), None)
    got = cpu_model()
    if name:
        assert got.startswith(name), got
    fam = next((ln.split(":", 1)[1].strip() for ln in text.splitlines() if ln.lower().startswith("cpu family")), None)
    if fam:
        assert f"family {fam} model " in got, got
    l3 = Path("/sys/devices/system/cpu/cpu0/cache/index3/size")
    if l3.exists():
        assert f"L3 {l3.read_text().strip()}" in got, got


def test_accuracy_two_point_sweep(out):
    bench("accuracy", "--dt-fractions", "0.1,0.3", "--g-scales", 1, "--precision", "f64", "--ref-fraction", 0.05,
          "--out", out)
    r = rows(out / "accuracy_impacts.csv")
    assert len(r) == 3 * 8  # reference + two dt, eight impact cases each
    ok = [x for x in r if x["status"] == "ok"]
    assert len(ok) == len(r)
    elastic = [x for x in ok if x["case"] == "pw-e1-v1" and x["knob"] == "reference"][0]
    assert float(elastic["restitution"]) == pytest.approx(1.0, abs=1e-3)
    assert float(elastic["contact_time"]) == pytest.approx(float(elastic["t_hertz"]), rel=1e-2)
    assert len(rows(out / "accuracy_knees.csv")) == 8
    assert (out / "accuracy_pp-e0.11-v1.png").exists()


def test_stress_tiny(out):
    text = bench("stress", "--n", 500, "--settle-scale", 0.1, "--steps", 400, "--chunk", 200,
                 "--dt-sweep", "0.15", "--dt-past", "3", "--overlaps", "0.05", "--ratio-n", 300, "--ratio-steps", 400,
                 "--gas-n", 200, "--gas-steps", 800, "--rest-steps", 800,
                 "--roller-set", "length_mm=0.2,supply_length_mm=0.2,settle_steps=200", "--roller-max-steps", 400,
                 "--out", out)
    r = rows(out / "stress.csv")
    assert {x["case"] for x in r} == {"dt", "overlap", "roller", "cohesion", "ratio", "gas", "rest"}
    assert all(x["result"] in ("PASS", "FAIL", "INFO") for x in r)
    assert "crashed" not in {x["figure"] for x in r}, [x["detail"] for x in r if x["figure"] == "crashed"]
    refusal = [x for x in r if x["setting"] == "dt = 1.01 t_R"][0]
    assert refusal["result"] == "PASS"  # Simulation refuses dt above critical_dt()
    assert list(out.glob("last_good_step*.npz"))  # the run past the limit left its last good state in --out
    assert "PASS" in text or "FAIL" in text


def test_cli_registration_and_results_section(tmp_path):
    from benchmarks import common
    from benchmarks.cli import build_parser
    from taichi_dem.cli import build_parser as td_parser

    for name in ("throughput", "accuracy", "stress"):
        assert build_parser().parse_args([name]).bench_command == name
    args = td_parser().parse_args(["bench", "stress", "--cases", "gas"])
    assert args.bench_command == "stress" and callable(args.func)
    info = {"cpu": "x", "cores": 2, "taichi": "1.7.4", "arch": "x64", "python": "3", "date": "d", "load": "0"}
    path = tmp_path / "R.md"
    path.write_text("# Benchmark results\n\nhand-written text\n")
    for k in range(2):
        common.update_results("demo", "Demo", f"body {k}", info, "cmd", path)
    text = path.read_text()
    assert text.count("bench:demo:begin") == 1 and "body 1" in text and "body 0" not in text
    assert "hand-written text" in text


def test_sleep_analysis_verdicts():
    """Paired differences: a 0.1 % offset with 0.05 % scatter is "within 1 %", a 5 % one "differs",
    a 0.1 % offset under 10 % scatter is "not resolved"."""
    from benchmarks import sleep

    rng = np.random.default_rng(1)

    def metrics(d, r, c):
        return {"bulk_density_kg_m3": d, "apparent_density_kg_m3": d, "density_std_kg_m3": 30.0,
                "roughness_um": r, "coverage": c, "pass_wall_time_s": 10.0}

    res = []
    for s in range(8):
        base = 300.0 * (1 + 0.1 * rng.standard_normal())
        res.append((s, False, metrics(base, 30.0, 0.9)))
        res.append((s, True, metrics(base * (1.001 + 0.0005 * rng.standard_normal()), 31.5 + 0.01 * s,
                                     0.9 * (1.001 + 0.1 * rng.standard_normal()))))
    rows_, timing = sleep.analyse(res)
    verdict = {r["index"]: r["verdict"] for r in rows_}
    assert verdict == {"bulk density": "within 1 %", "density": "within 1 %", "density std": "within 1 %",
                       "Ra": "differs", "coverage": "not resolved"}
    assert timing["pairs"] == 8 and timing["speedup"] == pytest.approx(1.0)
    need = {r["index"]: r["seeds_for_1pct"] for r in rows_}
    assert need["density"] <= 2 and need["Ra"] <= 2 and need["coverage"] > 8
    fit = {r["index"]: r["seeds_to_fit_1pct"] for r in rows_}
    assert fit["Ra"] == math.inf  # a 5 % mean difference never fits inside ±1 %
    assert need["density"] <= fit["density"] <= 2  # a 0.1 % mean leaves 0.9 % of room


def test_seeds_to_fit_at_mean():
    """(1.96 sd / (tol - |mean|))²: the room left inside ±1 % by a mean of 0.5 % is 0.5 %, so 4x the seeds
    that narrow the interval to ±1 %; a mean of 1.1 % never fits."""
    from benchmarks import sleep

    diff = np.array([0.5 - 5.0, 0.5 + 5.0])  # mean 0.5 %, sd 5 sqrt(2) %
    sd = float(diff.std(ddof=1))
    assert sleep.seeds_for(diff, 1.0) == math.ceil((1.96 * sd) ** 2)
    assert sleep.seeds_for(diff, 1.0, at_mean=True) == math.ceil((1.96 * sd / 0.5) ** 2)
    assert sleep.seeds_for(diff + 0.6, 1.0, at_mean=True) == math.inf


def test_sleep_case_params_pair_every_threshold_with_one_run_without():
    """Seed by seed: one sleeping run per threshold, one run without sleeping, the shifted run if asked."""
    from benchmarks import sleep

    assert [p["seed"] for p in sleep.case_params(2, {}, first_seed=4)] == [4, 4, 5, 5]
    ps = sleep.case_params(2, {}, chaos_nm=0.001, chaos_seeds=1, thresholds=[0.2, 2.0])
    arms = [(p["seed"], p["sleep_speed_mm_s"], p.get("chaos_shift_nm", 0.0)) for p in ps]
    assert arms == [(0, 0.2, 0.0), (0, 2.0, 0.0), (0, 0.0, 0.0), (0, 0.0, 0.001), (1, 0.2, 0.0), (1, 2.0, 0.0),
                    (1, 0.0, 0.0)]
    assert sleep.no_sleep_params({}, 3) == sleep.case_params(1, {}, first_seed=3)[1]
    assert sleep.parse_thresholds(None, {}) == [0.2] and sleep.parse_thresholds("2,20", {}) == [2.0, 20.0]
    assert sleep.parse_thresholds(None, {"sleep_speed_mm_s": 6.0}) == [6.0]
    for bad in ("0", "2,2", "x", "-1"):
        with pytest.raises(sleep.common.ArgumentError):
            sleep.parse_thresholds(bad, {})


def test_sleep_dose_table_scales_each_threshold_to_the_default():
    """Two thresholds against the same runs without sleeping: each threshold's rows pair with every seed's
    run without sleeping; the dose table scales the difference and its interval by 0.2 / threshold."""
    from benchmarks import sleep

    def m(d, t):
        return {"bulk_density_kg_m3": d, "apparent_density_kg_m3": d, "density_std_kg_m3": 30.0,
                "roughness_um": 31.0, "coverage": 0.96, "pass_wall_time_s": t}

    done = []
    for s in range(4):
        base = 300.0 + s
        done += [(s, 0.0, m(base, 60.0), False), (s, 0.2, m(base + 0.3, 50.0), False),
                 (s, 2.0, m(base + 6.0 + 0.5 * (s % 2), 40.0), False)]
    rows = sleep.threshold_rows(done, [0.2, 2.0])
    by = {(r["threshold"], r["index"]): r for r in rows}
    assert by[(0.2, "density")]["seeds"] == 4 and by[(2.0, "density")]["seeds"] == 4
    assert by[(0.2, "density")]["speedup"] == pytest.approx(60.0 / 50.0)
    assert by[(2.0, "density")]["speedup"] == pytest.approx(60.0 / 40.0)
    hi = by[(2.0, "density")]
    assert hi["diff_pct"] == pytest.approx(100 * 6.25 / 301.5)
    dose = {(r["threshold"], r["index"]): r for r in sleep.dose_table(rows, 0.2)}
    assert dose[(0.2, "density")]["scaled_pct"] == pytest.approx(by[(0.2, "density")]["diff_pct"])
    d2 = dose[(2.0, "density")]
    assert d2["scaled_pct"] == pytest.approx(hi["diff_pct"] / 10)
    assert d2["scaled_lo_pct"] == pytest.approx(hi["ci_lo_pct"] / 10)
    assert d2["bound_pct"] == pytest.approx(max(abs(d2["scaled_lo_pct"]), abs(d2["scaled_hi_pct"])))


def test_sleep_tiny(out):
    tiny = TINY_SPREAD + f",checkpoint_interval=0,cache_dir={out / 'spread_cache'}"
    text = bench("sleep", "--seeds", 2, "--workers", 1, "--out", out, "--set", tiny, "--case-dir", out / "cases",
                 timeout=900)
    r = rows(out / "sleep_cases.csv")
    assert sorted((int(x["seed"]), float(x["sleep_speed_mm_s"])) for x in r) == [(0, 0.0), (0, 0.2), (1, 0.0),
                                                                                 (1, 0.2)]
    assert all(float(x["coverage"]) > 0.1 for x in r)  # a layer was laid
    assert "paired diff" in text and "speed-up" in text
    table = rows(out / "sleep.csv")
    assert [x["index"] for x in table] == ["bulk density", "density", "density std", "Ra", "coverage"]
    assert all(int(x["seeds"]) == 2 for x in table)
    # collecting the same finished cases again runs nothing and gives the same table
    bench("sleep", "--seeds", 2, "--out", out, "--set", tiny, "--case-dir", out / "cases", "--collect")
    assert rows(out / "sleep.csv") == table
    assert "seeds 2..3" in bench("sleep", "--seeds", 2, "--first-seed", 2, "--set", tiny, "--dry-run")


def test_accuracy_spread_sweep_tiny(out):
    tiny = TINY_SPREAD
    bench("accuracy", "--spread", "--no-impacts", "--spread-dt", "0.25,0.35", "--spread-precision", "f64",
          "--spread-set", tiny, "--workers", 1, "--out", out, timeout=900)
    r = [x for x in rows(out / "accuracy_spread.csv")] if (out / "accuracy_spread.csv").exists() else []
    assert len(r) == 2 and all(x["status"] == "ok" for x in r), r
    ref = [x for x in r if x["reference"] == "True"]
    assert len(ref) == 1 and float(ref[0]["dt_fraction"]) == 0.25


def test_tiled_bed_has_the_small_beds_neighbours():
    """A bed tiled m x m over the periodic footprint: every sphere has the neighbours (minimum image)
    it had in the small bed, so the pair-distance list is the small one's, m² times."""
    import numpy as np

    from benchmarks import bed
    from benchmarks.peers import bed_scene as scene

    n0, m = 200, 3
    L0 = scene.box_length(n0)
    rng = np.random.default_rng(0)
    p0 = np.column_stack([rng.uniform(0, L0, (n0, 2)), rng.uniform(0, 4 * L0, n0)])
    p = bed.tile_bed(p0, n0, m)
    L = scene.box_length(n0 * m * m)
    assert p.shape == (n0 * m * m, 3) and np.all((p[:, :2] >= 0) & (p[:, :2] < L))
    cut = 0.3 * L0
    _, d0 = bed.pairs_xy(p0, L0, cut)
    _, d = bed.pairs_xy(p, L, cut)
    r0 = np.sort(np.linalg.norm(d0, axis=1))
    r = np.sort(np.linalg.norm(d, axis=1))
    assert len(r) == m * m * len(r0) > 0
    np.testing.assert_allclose(r, np.repeat(r0, m * m), rtol=0, atol=1e-12 * L)


def test_knobs_pair_each_setting_with_the_default_of_its_seed():
    """A setting's run pairs with the default's run of the same seed; a seed without the default's run
    does not pair; the cost is the ratio of the medians of the pass times."""
    from benchmarks import knobs, sleep

    def m(d, t):
        return {"bulk_density_kg_m3": d, "apparent_density_kg_m3": d, "density_std_kg_m3": 30.0,
                "roughness_um": 31.0, "coverage": 0.96, "pass_wall_time_s": t}

    runs = [("default", 0, m(300.0, 60.0)), ("default", 1, m(320.0, 62.0)), ("default", 2, m(330.0, 90.0)),
            ("k", 0, m(303.0, 30.0)), ("k", 1, m(316.8, 31.0)), ("k", 5, m(999.0, 29.0))]
    pairs = knobs.pairs_for(runs, "k")
    assert [(a["apparent_density_kg_m3"], b["apparent_density_kg_m3"]) for a, b in pairs] == [(303.0, 300.0),
                                                                                           (316.8, 320.0)]
    assert knobs.cost_ratio(runs, "k") == (pytest.approx(30.0 / 62.0), 3, 3)
    assert math.isnan(knobs.cost_ratio(runs, "other")[0])
    p = sleep._paired(pairs, "apparent_density_kg_m3")
    assert p["diff_pct"] == pytest.approx(100 * (3.0 - 3.2) / 310.0 / 2)
    from taichi_dem.scenes.spreading import DEFAULT_DT_FRACTION as f0

    params, settings = knobs.plan({}, [{"dt_fraction": 0.35}], range(2, 4))
    assert settings == ["default", "dt_fraction=0.35"] * 2
    assert [(p["seed"], p["dt_fraction"], p["sleep_speed_mm_s"]) for p in params] == [
        (2, f0, 0.0), (2, 0.35, 0.0), (3, f0, 0.0), (3, 0.35, 0.0)]


def test_knobs_dt_bound_and_parse():
    from benchmarks import knobs

    assert knobs.dt_bound_factor({"dt_fraction": 0.35}, 0.15) == pytest.approx(0.75)
    assert knobs.dt_bound_factor({"dt_fraction": 0.1}, 0.15) == pytest.approx(3.0)
    assert math.isnan(knobs.dt_bound_factor({"precision": "f32"}, 0.15))
    assert math.isnan(knobs.dt_bound_factor({"dt_fraction": 0.35, "precision": "f32"}, 0.15))
    assert knobs.parse_knobs("dt_fraction=0.35; precision=f32") == [{"dt_fraction": 0.35}, {"precision": "f32"}]


def test_knobs_tiny(out):
    # the supplies and the default arm's cases of test_sleep_tiny (same store: its sleeping arm is the default)
    tiny = TINY_SPREAD + f",checkpoint_interval=0,cache_dir={out / 'spread_cache'}"
    text = bench("knobs", "--seeds", 2, "--knobs", "dt_fraction=0.3", "--workers", 1, "--out", out,
                 "--set", tiny, "--case-dir", out / "cases", timeout=900)
    cases = rows(out / "knobs_cases.csv")
    assert sorted((x["setting"], int(x["seed"])) for x in cases) == [
        ("default", 0), ("default", 1), ("dt_fraction=0.3", 0), ("dt_fraction=0.3", 1)]
    r = rows(out / "knobs_spread.csv")
    assert [x["index"] for x in r] == ["bulk density", "density", "density std", "Ra", "coverage"]
    assert all(int(x["seeds"]) == 2 for x in r) and float(r[0]["cost"]) > 0.0
    assert math.isfinite(float(r[0]["bound_pct"]))  # a dt setting carries a bound
    assert "paired diff" in text and (out / "knobs_spread.png").exists()
    layers = rows(out / "knobs_layers.csv")  # one layer: the bulk density is the top layer's eq. 15
    assert [(x["setting"], int(x["runs"])) for x in layers] == [("default", 2), ("dt_fraction=0.3", 2)]
    for x in layers:
        assert float(x["bulk_density_kg_m3"]) == pytest.approx(float(x["apparent_density_kg_m3"]), rel=1e-9)
        assert 0 < float(x["layer_height_um"]) < 100 + 60


@pytest.mark.parametrize("grounded", [False, True])
def test_cutoffs_reference_gives_the_charged_sheets_gauss_field(grounded):
    """Two like-charged square-lattice layers (sigma = q / a^2) at z1 and z2 over the floor. The untruncated
    host sum (near pairs within R0 plus the far layer as a continuum) must give each sphere the field of
    infinite sheets, 2 pi k sigma per sheet, signed by the side it lies on. Own image only (eq. 14):
    layer 1 gets -1 sheet and its point image, layer 2 +1 sheet and its point image. Grounded floor (each
    layer's image sheet -sigma at -z): layer 1 gets -3 sheets, layer 2 -1 (the field is 0 above the
    slab and -sigma/eps0 between the layers, by Gauss)."""
    from benchmarks.cutoffs import K_COULOMB, coulomb_host

    r, a, m = 25e-6, 100e-6, 16
    z1, z2 = 2.0 * a, 3.5 * a
    g = (np.arange(m) + 0.5) * a
    xy = np.array([(x, y) for x in g for y in g])
    pos = np.vstack([np.column_stack([xy, np.full(m * m, z)]) for z in (z1, z2)])
    q = np.full(len(pos), 1e-14)
    L = m * a
    sheet = 2.0 * math.pi * K_COULOMB * q[0] * q[0] / (a * a)
    f = coulomb_host(pos, q, np.full(len(pos), r), L, 0.49 * L, grounded=grounded)
    lower, upper = f[: m * m], f[m * m:]
    if grounded:
        want1, want2 = -3.0 * sheet, -1.0 * sheet
    else:
        point = lambda z: K_COULOMB * q[0] ** 2 / (2.0 * z) ** 2  # noqa: E731
        want1, want2 = -sheet - point(z1), sheet - point(z2)
    assert np.allclose(lower[:, 2], want1, rtol=0.02, atol=0) and np.allclose(upper[:, 2], want2, rtol=0.02, atol=0)
    assert np.abs(f[:, :2]).max() < 1e-6 * sheet  # x and y cancel on the lattice
    # a cutoff inside the lattice keeps none of the sheets' field: what the benchmark's error measures
    near = coulomb_host(pos, q, np.full(len(pos), r), L, 0.49 * L, cutoff=1.01 * a)
    assert np.abs(near[:, 2]).max() < 0.1 * sheet


def test_cutoffs_tiny(out):
    """The kernel's truncated Coulomb force equals the host's to round-off, the error columns are filled, and the
    long-range sum over a grounded floor is within 2 % of the host's tight-setting sum (like and random signs)
    and of the grounded reference for like charges."""
    text = bench("cutoffs", "--n", 500, "--settle-scale", 0.1, "--coulomb", "3", "--vdw", "auto,0.26",
                 "--signs", "same,random", "--long-range", "grounded", "--steps", 5, "--out", out, "--record",
                 "--results", out / "R.md")
    assert "expected duration" in text
    r = rows(out / "cutoffs.csv")
    assert all(x["status"] == "ok" for x in r), [x["status"] for x in r]
    cut = [x for x in r if x["term"] == "coulomb" and x["cutoff"] != "reference"]
    assert len(cut) == 2 and all(float(x["kernel_vs_host"]) < 1e-9 for x in cut)
    for x in cut + [x for x in r if x["term"] == "vdw"]:
        assert float(x["us_per_step"]) > 0 and float(x["err_mg"]) >= 0 and math.isfinite(float(x["err_rel"]))
    assert all(math.isfinite(float(x["err_layer_mg"])) for x in cut)
    far = {x["charges"]: x for x in r if x["term"] == "long range"}
    assert sorted(far) == ["random", "same"] and all(float(x["err_conv_rel"]) < 0.02 for x in far.values())
    assert float(far["same"]["err_rel"]) < 0.02
    assert "bench:cutoffs:begin" in (out / "R.md").read_text() and (out / "cutoffs.png").exists()


def test_compile_options_tiny(out):
    """Two option sets, one round: both compile and run, the CSV has their rows, and the engine's own CPU
    option (Taichi's CFG pass off) gives the default's bits."""
    from benchmarks.compile import parse_options

    assert parse_options("default; cfg_optimization=False") == [("default", {}),
                                                               ("cfg_optimization=False", {"cfg_optimization": False})]
    with pytest.raises(Exception, match="key=value"):
        parse_options("cfg_optimization")
    text = bench("compile", "--n", 200, "--steps", 50, "--rounds", 1, "--options", "default;cfg_optimization=False",
                 "--sleep", "off", "--out", out)  # (sleeping off: the smaller engine, compiled twice)
    r = rows(out / "compile.csv")
    assert [x["options"] for x in r] == ["default", "cfg_optimization=False"]
    assert all(float(x["compile_s"]) > float(x["front_s"]) > 0 and float(x["run_s"]) > 0 for x in r)
    assert r[1]["same_bits"] == "True", text


def test_paper_scale_tiny(out):
    """The supply is sized to --particles by the width; a finished run reports its phases, memory, sleeping
    share and indices; a run stopped at its wall-time budget leaves a checkpoint to resume."""
    from benchmarks.paper_scale import sized_config

    c, n = sized_config(215_000, {})
    assert abs(n - 215_000) < 2000 and c.layers == 1
    tiny = ("vs_mm_s=300,roller_diameter_mm=4,psd=normal,layer_thickness_um=100,length_mm=0.3,settle_steps=3000,"
            f"dt_fraction=0.35,frames=0,cache_dir={out / 'cache'}")
    text = bench("paper-scale", "--particles", 800, "--set", tiny, "--out", out / "full")
    assert "finished" in text
    row = rows(out / "full" / "paper_scale.csv")[0]
    assert row["finished"] == "True" and abs(int(row["particles"]) - 800) <= 8
    assert float(row["pass_fraction"]) == pytest.approx(1.0, abs=0.05) and 0 <= float(row["asleep_mean"]) <= 1
    assert 0 < float(row["peak_rss_gib"]) < 4 and float(row["pass_mps"]) > 0
    assert 0 < float(row["bulk_density_kg_m3"]) < 1000 and float(row["supply_left_fraction"]) > 0.2
    bench("paper-scale", "--particles", 800, "--set", tiny, "--out", out / "cut", "--budget-s", 5)
    assert rows(out / "cut" / "paper_scale.csv")[0]["finished"] == "False"
    assert (out / "cut" / "run" / "checkpoint.npz").exists()
