"""The benchmark suite (benchmarks/) runs at tiny sizes and writes its CSV; benchmarks themselves never assert.

Each subcommand runs in its own process (``python -m benchmarks ...``, as users run it): the benchmarks
re-initialise Taichi between cases, which must not reset the session Taichi of the other tests.  The quick,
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


@pytest.fixture(scope="module")
def out(tmp_path_factory):
    return tmp_path_factory.mktemp("bench_out")


def bench(*args, timeout=240):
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
    assert used == {"epsd": "colored", "none": "colored", "epsd+full+noteam": "full"}, used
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
        return {"apparent_density_kg_m3": d, "density_std_kg_m3": 30.0, "roughness_um": r, "coverage": c,
                "pass_wall_time_s": 10.0}

    res = []
    for s in range(8):
        base = 300.0 * (1 + 0.1 * rng.standard_normal())
        res.append((s, False, metrics(base, 30.0, 0.9)))
        res.append((s, True, metrics(base * (1.001 + 0.0005 * rng.standard_normal()), 31.5 + 0.01 * s,
                                     0.9 * (1.001 + 0.1 * rng.standard_normal()))))
    rows_, timing = sleep.analyse(res)
    verdict = {r["index"]: r["verdict"] for r in rows_}
    assert verdict == {"density": "within 1 %", "density std": "within 1 %", "Ra": "differs",
                       "coverage": "not resolved"}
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


def test_sleep_pool_pairs_each_seed_once_within_one_tree(tmp_path):
    """The cross-session ensemble: a seed counts once, with both arms from one tree; other ensembles, lone
    arms and a second tree's run of the same seed are left out; the CSV round-trips."""
    from benchmarks import sleep

    def row(ens, tree, seed, on, d=300.0, shifted=0):
        m = {"apparent_density_kg_m3": d, "density_std_kg_m3": 30.0, "roughness_um": 31.0, "coverage": 0.96,
             "pass_wall_time_s": (50.0 if on else 60.0) + (0.25 if tree == "B" else 0.0) + 0.125 * shifted,
             "n_particles": 900}
        p = {"seed": seed, "sleep_speed_mm_s": 0.2 if on else 0.0, "chaos_shift_nm": 1.0 if shifted else None}
        return sleep.pool_row(ens, tree, p, m)

    rows_ = [row("E", "A", 0, True, 301.0), row("E", "A", 0, False), row("E", "A", 1, True),  # seed 1: A lone arm
             row("E", "B", 1, True, 303.0), row("E", "B", 1, False), row("E", "B", 0, True, 999.0),
             row("E", "B", 0, False, 999.0), row("E", "B", 2, False), row("F", "A", 7, True),
             row("F", "A", 7, False), row("E", "A", 0, False, 300.0, shifted=1)]
    merged = sleep.merge_pool(rows_[:5], rows_)
    assert len(merged) == len(rows_)
    assert sleep.merge_pool(merged, rows_) == merged  # nothing twice
    relabelled = [dict(r, tree="C") for r in rows_[:2]]  # the same runs collected again from a later tree
    assert sleep.merge_pool(merged, relabelled) == merged
    assert len(sleep.merge_pool(merged, [dict(relabelled[0], pass_wall_time_s=51.0)])) == len(merged) + 1
    path = sleep.write_pool(tmp_path / "pool.csv", merged)
    back = sleep.read_pool(path)
    assert len(back) == len(merged) and back[3]["apparent_density_kg_m3"] == 303.0 and back[3]["tree"] == "B"
    cases, trees = sleep.pooled_cases(back, "E")
    assert trees == ["A", "B"]
    assert sorted((s, on, sh) for s, on, _, sh in cases) == [(0, False, False), (0, False, True), (0, True, False),
                                                            (1, False, False), (1, True, False)]
    dens = {(s, on): m["apparent_density_kg_m3"] for s, on, m, sh in cases if not sh}
    assert dens == {(0, True): 301.0, (0, False): 300.0, (1, True): 303.0, (1, False): 300.0}
    assert sleep.next_seed(back, "E") == 3 and sleep.next_seed(back, "F") == 8 and sleep.next_seed(back, "G") == 0
    rows_a, timing = sleep.analyse(cases)
    assert rows_a[0]["diff_pct"] == pytest.approx(100 * 2.0 / 300.0 / 1.0) and timing["pairs"] == 2


def _pool_row(ens, tree, seed, v, d=300.0, n=900):
    from benchmarks import sleep

    m = {"apparent_density_kg_m3": d, "density_std_kg_m3": 30.0, "roughness_um": 31.0, "coverage": 0.96,
         "pass_wall_time_s": 60.0 - 10.0 * v, "n_particles": n}
    return sleep.pool_row(ens, tree, {"seed": seed, "sleep_speed_mm_s": v}, m)


def test_sleep_tree_classes_link_trees_only_by_identical_reruns():
    """Two trees are one class when every case both ran gave the same bits; one differing re-run keeps
    them apart, and a tree with no re-run stays alone."""
    from benchmarks import sleep

    rows_ = [_pool_row("E", "A", 0, 0.0), _pool_row("E", "A", 1, 0.0, 310.0), _pool_row("E", "B", 0, 0.0),
             _pool_row("E", "C", 1, 0.0, 310.0), _pool_row("E", "C", 2, 0.0), _pool_row("E", "D", 1, 0.0, 311.0),
             _pool_row("E", "D", 0, 0.0), _pool_row("E", "F", 5, 0.0)]
    cls, conflicts = sleep.tree_classes(rows_)
    assert cls == {"A": "A", "B": "A", "C": "A", "D": "D", "F": "F"}
    assert conflicts == [("A", "D"), ("C", "D")]  # D agrees with A on seed 0 but not on seed 1
    assert sleep.tree_classes([_pool_row("E", "A", 0, 0.0), _pool_row("E", "B", 0, 0.0, n=901)])[1] == [("A", "B")]


def test_sleep_other_threshold_pairs_with_pooled_no_sleep_runs_of_a_linked_tree():
    """--arms sleep: a second threshold (ensemble H) run on tree T pairs with the no-sleep runs of
    threshold 0.2's ensemble (G) from tree A once a re-run on T matched A's bits, and not before;
    the dose table scales each difference by 0.2 / threshold."""
    from benchmarks import sleep

    base = [_pool_row("G", "A", s, v, 300.0 + s + (3.0 * v if v else 0.0)) for s in range(4) for v in (0.2, 0.0)]
    high = [_pool_row("H", "T", s, 2.0, 300.0 + s + 6.0 + 0.5 * (s % 2)) for s in range(4)]
    cases, trees = sleep.pooled_cases(base + high, "H", reference=("G", "H"))
    assert cases == [] and trees == []  # T not shown to give A's bits
    check = _pool_row("H", "T", 0, 0.0, 300.0)
    cases, trees = sleep.pooled_cases(base + high + [check], "H", reference=("G", "H"))
    assert trees == ["A", "T"] and sorted((s, on) for s, on, _, _ in cases) == [(s, on) for s in range(4)
                                                                               for on in (False, True)]
    assert sleep.pooled_cases(base + high + [check], "G", reference=("G", "H"))[1] == ["A"]
    assert sleep.check_seeds(base + high, ("G", "H"), "T", 1) == [0]
    assert sleep.reference_seeds(base, ("G",)) == [0, 1, 2, 3]
    assert sleep.next_seed(base + high + [check], "H", sleeping_only=True) == 4
    dose = {(r["threshold"], r["index"]): r for r in sleep.dose_table(base + high + [check], {0.2: "G", 2.0: "H"},
                                                                          0.2)}
    lo = dose[(0.2, "density")]
    assert lo["seeds"] == 4 and lo["scaled_pct"] == pytest.approx(lo["diff_pct"])
    hi = dose[(2.0, "density")]
    assert hi["scaled_pct"] == pytest.approx(hi["diff_pct"] / 10) and hi["scaled_lo_pct"] == pytest.approx(
        hi["ci_lo_pct"] / 10)
    assert hi["diff_pct"] == pytest.approx(100 * 6.25 / 301.5) and hi["timed"] == "4/1"
    assert hi["speedup"] == pytest.approx(60.0 / 40.0)  # T's runs only: A's ran in another session
    assert hi["bound_pct"] == pytest.approx(max(abs(hi["scaled_lo_pct"]), abs(hi["scaled_hi_pct"])))


def test_sleep_ensemble_key_ignores_seed_arm_and_how_a_case_runs():
    from benchmarks import sleep

    on, off = sleep.case_params(1, {})
    key = sleep.ensemble_key(on)
    assert sleep.ensemble_key({**on, "seed": 5, "cpu_path": "serial", "cache_dir": "x", "arch": "gpu"}) == key
    assert sleep.ensemble_key(off) != key  # the sleeping arm's threshold is part of the ensemble
    assert sleep.ensemble_key({**on, "vs_mm_s": 120.0}) != key
    assert [p["seed"] for p in sleep.case_params(2, {}, first_seed=4)] == [4, 4, 5, 5]


def test_sleep_tiny(out):
    tiny = ("vs_mm_s=300,roller_diameter_mm=4,length_mm=0.3,supply_length_mm=0.5,heap_height_um=300,"
            f"settle_steps=4000,checkpoint_interval=0,cache_dir={out / 'sleep_cache'}")
    pool = out / "sleep_pool.csv"
    text = bench("sleep", "--seeds", 2, "--workers", 2, "--out", out, "--set", tiny, "--pool", pool,
                 "--first-seed", "auto", "--tree", "t1", timeout=900)
    r = rows(out / "sleep_cases.csv")
    assert sorted((int(x["seed"]), int(x["sleeping"])) for x in r) == [(0, 0), (0, 1), (1, 0), (1, 1)]
    assert all(float(x["coverage"]) > 0.5 for x in r)
    assert "paired diff" in text and "speed-up" in text
    pooled = rows(pool)
    assert sorted((int(x["seed"]), int(x["sleeping"]), x["tree"]) for x in pooled) == [
        (0, 0, "t1"), (0, 1, "t1"), (1, 0, "t1"), (1, 1, "t1")]
    # collecting the same finished cases again adds nothing; the next run would start at seed 2
    text = bench("sleep", "--seeds", 2, "--first-seed", 0, "--out", out, "--set", tiny, "--pool", pool,
                 "--tree", "t1", "--collect")
    assert "0 cases added" in text and len(rows(pool)) == 4
    assert "seeds 2..3" in bench("sleep", "--seeds", 2, "--set", tiny, "--pool", pool, "--first-seed", "auto",
                                 "--dry-run")


def test_accuracy_spread_sweep_tiny(out):
    tiny = ("vs_mm_s=300,roller_diameter_mm=4,length_mm=0.3,supply_length_mm=0.5,heap_height_um=300,"
            "settle_steps=4000")
    bench("accuracy", "--spread", "--no-impacts", "--spread-dt", "0.15,0.3", "--spread-precision", "f64",
          "--spread-set", tiny, "--workers", 2, "--out", out, timeout=900)
    r = [x for x in rows(out / "accuracy_spread.csv")] if (out / "accuracy_spread.csv").exists() else []
    assert len(r) == 2 and all(x["status"] == "ok" for x in r), r
    ref = [x for x in r if x["reference"] == "True"]
    assert len(ref) == 1 and float(ref[0]["dt_fraction"]) == 0.15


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


def _knob_row(ens, tree, seed, d=300.0, t=60.0, n=900, sleeping=False):
    from benchmarks import sleep

    m = {"apparent_density_kg_m3": d, "density_std_kg_m3": 30.0, "roughness_um": 31.0, "coverage": 0.96,
         "pass_wall_time_s": t, "n_particles": n}
    return sleep.pool_row(ens, tree, {"seed": seed, "sleep_speed_mm_s": 0.2 if sleeping else 0.0}, m)


def test_knobs_pair_setting_runs_with_the_default_of_a_linked_tree_only():
    """A setting's run (ensemble K, tree T) pairs with the pooled default's no-sleep run of its seed only
    when T is shown to give the pooled tree's bits (a re-run of the default on T); the sleeping arm and
    other seeds never pair; the cost compares runs of one tree only."""
    from benchmarks import knobs

    pooled = [_knob_row("E", "A", 0, 300.0), _knob_row("E", "A", 0, 310.0, sleeping=True),
              _knob_row("E", "A", 1, 320.0), _knob_row("E", "A", 2, 330.0)]
    runs = [_knob_row("K", "T", 0, 303.0, t=30.0), _knob_row("K", "T", 1, 316.8, t=30.0),
            _knob_row("K", "T", 5, 999.0, t=30.0)]
    assert knobs.pairs_for(pooled + runs, "K", "E") == []  # T not linked to A
    check = _knob_row("E", "T", 2, 330.0, t=60.0)  # the default re-run on T: the same bits as A's
    pairs = knobs.pairs_for(pooled + runs + [check], "K", "E")
    assert [(k["seed"], d["seed"], d["tree"]) for k, d in pairs] == [(0, 0, "A"), (1, 1, "A")]
    assert knobs.cost_ratio(pooled + runs + [check], "K", "E") == (0.5, 3, 1)
    bad = _knob_row("E", "T", 2, 331.0)  # a re-run that differs: T stays alone
    assert knobs.pairs_for(pooled + runs + [bad], "K", "E") == []
    from benchmarks import sleep

    p = sleep._paired(pairs, "apparent_density_kg_m3")
    assert p["diff_pct"] == pytest.approx(100 * (3.0 - 3.2) / 310.0 / 2)


def test_knobs_dt_bound_and_check_seeds():
    from benchmarks import knobs

    assert knobs.dt_bound_factor({"dt_fraction": 0.35}, 0.15) == pytest.approx(0.75)
    assert knobs.dt_bound_factor({"dt_fraction": 0.1}, 0.15) == pytest.approx(3.0)
    assert math.isnan(knobs.dt_bound_factor({"precision": "f32"}, 0.15))
    assert math.isnan(knobs.dt_bound_factor({"dt_fraction": 0.35, "precision": "f32"}, 0.15))
    assert knobs.check_seeds(range(0, 40), 5) == [0, 8, 16, 24, 32]
    assert knobs.check_seeds(range(3, 5), 5) == [3, 4] and knobs.check_seeds(range(9), 0) == []
    assert knobs.parse_knobs("dt_fraction=0.35; precision=f32") == [{"dt_fraction": 0.35}, {"precision": "f32"}]


def test_knobs_tiny(out):
    tiny = ("vs_mm_s=300,roller_diameter_mm=4,length_mm=0.3,supply_length_mm=0.5,heap_height_um=300,"
            f"settle_steps=4000,checkpoint_interval=0,cache_dir={out / 'knob_cache'}")
    pool = out / "knob_pool.csv"
    text = bench("knobs", "--seeds", 2, "--check", 2, "--knobs", "dt_fraction=0.3", "--workers", 2, "--out", out,
                 "--set", tiny, "--pool", pool, "--tree", "t1", timeout=900)
    pooled = rows(pool)
    assert sorted((int(x["seed"]), x["ensemble"] == pooled[0]["ensemble"]) for x in pooled) == [
        (0, False), (0, True), (1, False), (1, True)]
    r = rows(out / "knobs_spread.csv")
    assert [x["index"] for x in r] == ["density", "density std", "Ra", "coverage"]
    assert all(int(x["seeds"]) == 2 for x in r) and float(r[0]["cost"]) > 0.0  # timed: one tree ran both
    assert math.isfinite(float(r[0]["bound_pct"]))  # a dt setting carries a bound
    assert "paired diff" in text and (out / "knobs_spread.png").exists()
    layers = rows(out / "knobs_layers.csv")  # from the final checkpoints: mass below the mean surface <= all
    assert [(x["setting"], int(x["runs"])) for x in layers] == [("default", 2), ("dt_fraction=0.3", 2)]
    for x in layers:
        h, rho_layer, rho_gap = (float(x[k]) for k in ("layer_height_um", "layer_density_kg_m3",
                                                        "apparent_density_kg_m3"))
        assert 0 < h < 200 and rho_layer * h <= rho_gap * 200 * (1 + 1e-9)


def test_new_scene_knobs_left_at_none_keep_the_pooled_default_ensemble():
    """The pooled default runs (benchmarks/data/sleep_ensemble.csv) pair with new runs only while the
    default case's ensemble key stays what it was: a SpreadConfig field added at None must not enter it."""
    from benchmarks import knobs, sleep

    pooled = {r["ensemble"] for r in sleep.read_pool(sleep.POOL) if r["seed"] == 0 and not r["sleeping"]}
    assert knobs.default_ensemble({}) in pooled
    assert knobs.default_ensemble({}) != knobs.default_ensemble({"skin_fraction": 0.2})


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
    """The kernel's truncated Coulomb force equals the host's to round-off, and the error columns are filled."""
    text = bench("cutoffs", "--n", 500, "--settle-scale", 0.1, "--coulomb", "1.5,3", "--vdw", "auto,0.26",
                 "--signs", "same,random", "--steps", 5, "--out", out, "--record", "--results", out / "R.md")
    assert "expected duration" in text
    r = rows(out / "cutoffs.csv")
    assert all(x["status"] == "ok" for x in r), [x["status"] for x in r]
    cut = [x for x in r if x["term"] == "coulomb" and x["cutoff"] != "reference"]
    assert len(cut) == 4 and all(float(x["kernel_vs_host"]) < 1e-9 for x in cut)
    for x in cut + [x for x in r if x["term"] == "vdw"]:
        assert float(x["us_per_step"]) > 0 and float(x["err_mg"]) >= 0 and math.isfinite(float(x["err_rel"]))
    assert all(math.isfinite(float(x["err_layer_mg"])) for x in cut)
    assert "bench:cutoffs:begin" in (out / "R.md").read_text() and (out / "cutoffs.png").exists()
