"""The spreading scene: roller kinematics, config validation, supply sizing, the platform step between
layers, the bulk density of a built bed, the starvation warning, and a tiny two-layer spread end to end."""
import json
import math
import os
import warnings

import numpy as np
import pytest

import taichi_dem as td

TABLE2 = dict(vs_mm_s=(60, 320), ratio=(0.16, 2.63), roller_diameter_mm=(4, 40), d50_um=(30, 100))
TABLE3 = dict(vs_mm_s=(68.93, 281.07), d50_um=(39.46, 110.36))


def test_roller_surface_velocity_both_senses(table1):
    _, steel = table1
    vs, ratio, R = 0.1, 0.5, 20e-3
    for counter, sign in ((True, +1), (False, -1)):
        roller = td.Roller(radius=R, gap=200e-6, start_x=0.0, translational_velocity=vs,
                           surface_velocity_ratio=ratio, material=steel, counter_rotating=counter,
                           start_time=0.0)
        bottom = [0.0, 0.0, 200e-6]
        v = roller.surface_velocity(bottom, t=0.0)
        # counter-rotating: the lowest line moves forward relative to the axis (V_s + V_r)
        assert v[0] == pytest.approx(vs + sign * ratio * vs)
        assert v[2] == pytest.approx(0.0, abs=1e-15)
        top = [0.0, 0.0, 200e-6 + 2 * R]
        assert roller.surface_velocity(top)[0] == pytest.approx(vs - sign * ratio * vs)
        assert roller.axis_x(0.01) == pytest.approx(vs * 0.01)


def test_spread_config_errors_name_the_key_and_the_range():
    from taichi_dem.scenes.spreading import SpreadConfig

    with pytest.raises(ValueError, match=r"vs_mm_s must be in \[1, 1000\] mm/s, got -5"):
        SpreadConfig(vs_mm_s=-5).validate()
    with pytest.raises(ValueError, match="unknown config key"):
        SpreadConfig.from_dict({"speed": 3})
    with pytest.raises(ValueError, match=r"layers must be in \[1, 100\]"):
        SpreadConfig(layers=0).validate()
    with pytest.raises(ValueError, match="layers must be a whole number"):
        SpreadConfig(layers=2.5).validate()
    with pytest.raises(ValueError, match="layer_thickness_um must be >= 1.5 x d50_um = 150 µm, got 120"):
        SpreadConfig(d50_um=100, layer_thickness_um=120).validate()
    with pytest.raises(ValueError, match="name the same thing"):
        SpreadConfig(layer_thickness_um=150, gap_um=200).validate()
    assert SpreadConfig(gap_um=150).thickness_um == 150.0  # the older name still works
    assert SpreadConfig.from_dict({"layers": 4.0}).layers == 4  # TOML/JSON floats
    for corner in _corners(TABLE2):
        SpreadConfig(**corner).validate()


def test_cli_bad_flag_exits_2(capsys):
    from taichi_dem.cli import main

    assert main(["spread", "--ratio", "9"]) == 2
    assert "--ratio (ratio) must be in" in capsys.readouterr().err
    assert main(["spread", "--layers", "0"]) == 2
    assert "--layers (layers) must be in [1, 100]" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:  # argparse choices
        main(["spread", "--pair-list", "fastest"])
    assert exc.value.code == 2
    assert "--pair-list" in capsys.readouterr().err


def test_spread_config_rejects_unknown_choices():
    from taichi_dem.scenes.spreading import SpreadConfig

    with pytest.raises(ValueError, match="pair_list must be one of auto, full, half, colored, slabs"):
        SpreadConfig(pair_list="fastest").validate()
    with pytest.raises(ValueError, match="cpu_path must be one of team, serial, auto"):
        SpreadConfig(cpu_path="gpu").validate()
    with pytest.raises(ValueError, match="counter_rotating must be true or false"):
        SpreadConfig(counter_rotating="yes").validate()
    with pytest.raises(ValueError, match="psd must be one of pa12, normal, lognormal"):
        SpreadConfig(psd="gaussian").validate()


def _corners(ranges):
    keys = list(ranges)
    for bits in range(2 ** len(keys)):
        yield {k: ranges[k][(bits >> i) & 1] for i, k in enumerate(keys)}


def test_supply_plan_holds_margin_times_the_demand():
    """L_s from supply_plan makes HEAP_PACKING h L_s equal margin x LAYER_PACKING t (L_s + rest) exactly;
    a heap too low to hold it is refused with the height it needs."""
    from taichi_dem.scenes.spreading import HEAP_PACKING, LAYER_PACKING, supply_plan

    t, h, rest = 200e-6, 1e-3, 4e-3
    for margin in (2.0, 3.0):
        p = supply_plan(t, h, rest, margin)
        assert p["supply"] == pytest.approx(margin * p["demand"], rel=1e-12)
        assert HEAP_PACKING * h * p["supply_length"] == pytest.approx(
            margin * LAYER_PACKING * t * (p["supply_length"] + rest), rel=1e-12)
    with pytest.raises(ValueError, match="heap_height_um = 400 µm cannot hold the supply: it must exceed 504 µm"):
        supply_plan(t, 400e-6, rest, 2.0)


@pytest.mark.parametrize("ranges", [TABLE2, TABLE3], ids=["table2", "table3"])
def test_default_layout_is_unstarved_and_measurable_at_every_corner(ranges):
    """At every corner of Table 2 (and Table 3): the supply holds >= 2 x what the pass lays over its whole
    length; the zone gives >= 3 x 8 density cells of S1 >= 2.5 d_max; the width is >= 10 D50; the pass ends
    with the roller's surface gap + d_max above the zone's end; the roller's first contact with a full
    heap is behind the back wall (it starts clear of the heap)."""
    from taichi_dem.scenes.spreading import HEAP_PACKING, LAYER_PACKING, Layout, SpreadConfig, reach

    for corner in _corners(ranges):
        if corner.get("d50_um", 50) * 1.5 > 200:
            corner["layer_thickness_um"] = 1.5 * corner["d50_um"] + 10
        c = SpreadConfig(**corner).validate()
        lay = Layout.of(c)
        laid = LAYER_PACKING * lay.gap * (lay.x_end - 0.0)
        held = HEAP_PACKING * lay.heap_h * lay.x_h1
        assert held >= 2.0 * laid * (1 - 1e-9), corner
        assert lay.width >= 10 * lay.d50 and math.floor(lay.width / lay.cell) >= 3, corner
        assert math.floor((lay.x_f1 - lay.x_f0) / lay.cell) >= 8 and lay.cell >= 2.5 * lay.d_max, corner
        s = lay.x_end - lay.x_f1  # the roller's surface above the zone's end when the pass ends
        assert lay.R - math.sqrt(lay.R**2 - s**2) >= lay.d_max, corner
        assert lay.x_hi > lay.x_end + reach(lay.R, lay.gap, lay.heap_h), corner


def test_pa12_size_distribution_has_the_datasheet_quantiles_in_volume():
    """The "pa12" preset: volume-basis D10/D50/D90 = 0.70/1/1.45 D50 before the cuts (Hatch-Choate
    conversion to the number basis the engine samples); the cut tails bound every sample."""
    from taichi_dem.scenes.spreading import PA12_D10_OVER_D50, PA12_D90_OVER_D50, SpreadConfig, size_distribution

    c = SpreadConfig(d50_um=50, psd_fine_cut=0.05, psd_coarse_cut=5.0)
    psd = size_distribution(c)
    v = np.array([psd.volume_quantile(q) for q in (0.1, 0.5, 0.9)]) / 50e-6
    assert v == pytest.approx([PA12_D10_OVER_D50, 1.0, PA12_D90_OVER_D50], rel=0.01)
    cut = size_distribution(SpreadConfig(d50_um=50))
    d = cut.sample(20000, 1)
    assert d.min() >= 25e-6 * (1 - 1e-12) and d.max() <= 100e-6 * (1 + 1e-12)


def _settled_pile(ti_cpu, n=60, seed=0):
    from taichi_dem.materials import table1_model

    powder, steel, model = table1_model()
    rng = np.random.default_rng(seed)
    sim = td.Simulation(domain=td.Box(lo=(0, 0, 0), hi=(1e-3, 4e-4, 2e-3), periodic=(False, True, False)),
                        model=model)
    sim.add_wall(td.Plane(point=(0, 0, 0), normal=(0, 0, 1), material=steel))
    from taichi_dem.insertion import random_packing

    pos, rad = random_packing((0, 0, 0), (1e-3, 4e-4, 6e-4), rng.uniform(20e-6, 30e-6, n), rng,
                              periodic=(False, True, False))
    sim.add_particles(position=pos, radius=rad, material=powder)
    sim.run(steps=3000)
    return sim, powder, steel, model


def test_platform_step_keeps_the_bed_its_springs_and_its_mass(ti_cpu):
    """bed.select drops the surplus and the contacts with it, keeps every other spring with its pair
    (partners renumbered); bed.append adds spheres with no contacts; the edited checkpoint restores into a
    new Simulation and runs on with the kept bed's mass and positions unchanged."""
    from taichi_dem.scenes import bed

    sim, powder, steel, model = _settled_pile(ti_cpu)
    ck = sim.checkpoint()
    n = len(ck["radius"])
    keep = ck["position"][:, 0] <= 0.6e-3
    new = bed.select(ck, keep)
    idx = np.flatnonzero(keep)
    assert len(new["radius"]) == keep.sum()
    assert new["mass"].sum() == pytest.approx(ck["mass"][keep].sum(), rel=1e-15)
    # every surviving contact keeps its spring, under the partner's new index
    old_pairs = {}
    for i in idx:
        for s in range(ck["nb_count"][i]):
            j = ck["nb"][i, s]
            if keep[j]:
                old_pairs[(i, j)] = ck["xi"][i, s]
    remap = {o: k for k, o in enumerate(idx)}
    got = {}
    for a in range(len(idx)):
        for s in range(new["nb_count"][a]):
            got[(idx[a], idx[new["nb"][a, s]])] = new["xi"][a, s]
    assert set(got) == set(old_pairs) and len(got) > 0
    for k in got:
        np.testing.assert_array_equal(got[k], old_pairs[k])
    assert all(remap[idx[new["nb"][a, s]]] == new["nb"][a, s]
               for a in range(len(idx)) for s in range(new["nb_count"][a]))
    # add 3 spheres well above, restore into a new Simulation, run on
    pos = np.array([[2e-4, 1e-4, 1.5e-3], [5e-4, 2e-4, 1.5e-3], [8e-4, 3e-4, 1.5e-3]])
    rad = np.full(3, 25e-6)
    new = bed.append(new, pos, rad, int(new["material"][0]), powder.density * 4 / 3 * np.pi * rad**3)
    assert len(new["radius"]) == keep.sum() + 3 and np.all(new["nb_count"][-3:] == 0)
    sim2 = td.Simulation(domain=sim.domain, model=model)
    sim2.add_wall(td.Plane(point=(0, 0, 0), normal=(0, 0, 1), material=steel))
    sim2.add_particles(position=new["position"], radius=new["radius"], material=powder)
    sim2.restore(new)
    sim2.run(steps=200)
    s = sim2.state()
    assert s["mass"].sum() == pytest.approx(ck["mass"][keep].sum() + new["mass"][-3:].sum(), rel=1e-12)
    bed_moved = np.abs(s["position"][: keep.sum()] - ck["position"][keep]).max()
    assert bed_moved < 1e-6  # the kept bed stays put (it was at rest, its springs kept)
    assert np.all(s["position"][:, 2] > 0) and n > keep.sum()


def test_bulk_density_of_a_synthetic_three_layer_bed():
    """A simple-cubic lattice (packing pi/6) filling three layers of thickness t = 4 r exactly: the bulk
    density over the zone is rho pi/6, and so are the bed between t and 2t and the top layer's eq. 15, for a
    zone that cuts spheres (the mass split is exact); the top surface (sphere caps) lies between 3r and 4r
    above the second layer. Without the top layer's spheres the bulk density is 2/3 of it and the top
    layer's eq. 15 zero."""
    from types import SimpleNamespace

    from taichi_dem.scenes.spreading import measure_bed

    r, rho = 25e-6, 1000.0
    t = 4 * r
    g = np.mgrid[0:40, 0:6, 0:6].reshape(3, -1).T
    pos = (g * 2 * r + r).astype(float)
    lay = SimpleNamespace(x_f0=7 * r, x_f1=67 * r, width=12 * r, gap=t, d_min=2 * r, d_max=2 * r)
    m = measure_bed(pos, np.full(len(pos), r), rho, lay, 3)
    lattice = rho * np.pi / 6
    assert m["bulk_density_kg_m3"] == pytest.approx(lattice, rel=1e-6)
    assert m["bed_density_kg_m3"] == pytest.approx(lattice, rel=1e-6)
    assert m["apparent_density_kg_m3"] == pytest.approx(lattice, rel=1e-6)
    assert m["density_std_kg_m3"] == pytest.approx(0.0, abs=1e-6 * lattice)
    assert 3 * r * 1e6 < m["layer_height_um"] < 4 * r * 1e6
    low = pos[:, 2] < 2 * t
    m2 = measure_bed(pos[low], np.full(low.sum(), r), rho, lay, 3)
    assert m2["bulk_density_kg_m3"] == pytest.approx(lattice * 2 / 3, rel=1e-6)
    assert m2["apparent_density_kg_m3"] == pytest.approx(0.0, abs=1e-9)


def test_a_starved_run_says_so_and_names_the_flag():
    from types import SimpleNamespace

    from taichi_dem.scenes.spread_run import _summary
    from taichi_dem.scenes.spreading import SpreadConfig

    layer = dict(bulk_density_kg_m3=300.0, bed_density_kg_m3=None, apparent_density_kg_m3=250.0,
                 density_std_kg_m3=30.0, roughness_um=20.0, coverage=0.9, layer_height_um=150.0,
                 supply_left_fraction=0.05, layer=1, n_particles=100, pass_steps=10, pass_wall_time_s=1.0)
    lay = SimpleNamespace(x_f0=0.0, x_f1=1e-3, width=5e-4)
    sim = SimpleNamespace(n_particles=100, dt=1e-7)
    with pytest.warns(RuntimeWarning, match=r"starved: supply_left_fraction 0.05 < 0.2 .*--supply-margin"):
        out = _summary(SpreadConfig(layers=1), lay, sim, dict(layers=[layer]), 1.0)
    assert out["starved_layers"] == [1] and "not trustworthy" in out["warning"]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = _summary(SpreadConfig(layers=1), lay, sim, dict(layers=[dict(layer, supply_left_fraction=0.4)]), 1.0)
    assert out["starved_layers"] == [] and "warning" not in out


TINY = dict(vs_mm_s=300, roller_diameter_mm=4, psd="normal", d50_um=50, layer_thickness_um=100, layers=2,
            width_mm=0.3, length_mm=0.45, frames=2, checkpoint_interval=0, settle_energy=1e-3, dt_fraction=0.35)


# ------------------------------------------------------------------------------ resume
PHYSICAL_KEYS = ("bulk_density_kg_m3", "apparent_density_kg_m3", "density_std_kg_m3", "roughness_um",
                 "coverage", "n_particles", "pass_steps", "supply_left_fraction")


def interrupt_at(monkeypatch, step, mid_chunk=False):
    """Make Simulation.run raise KeyboardInterrupt (as Ctrl-C would) once the step counter reaches
    ``step``: after the chunk that gets there, or (mid_chunk) inside the chunk, right at ``step``."""
    original = td.Simulation.run

    def run(self, steps=None, time=None, **kw):
        if mid_chunk and steps is not None and self.step < step < self.step + steps:
            original(self, steps=step - self.step, **kw)
            raise KeyboardInterrupt
        out = original(self, steps=steps, time=time, **kw)
        if self.step >= step:
            raise KeyboardInterrupt
        return out

    monkeypatch.setattr(td.Simulation, "run", run)


def load_ck(path):
    from taichi_dem import io

    return io.load_npz(os.path.join(path, "checkpoint.npz"))


@pytest.fixture(scope="module")
def straight_run(ti_cpu, tmp_path_factory):
    """The tiny two-layer case run once, uninterrupted; a copy of its run folder as it stood when the
    second layer's pass began (on disk: the checkpoint written when layer 1 ended) goes to ``after_layer_1``."""
    import shutil

    from taichi_dem.scenes.spread_run import run_spread
    from taichi_dem.scenes.spreading import SpreadConfig

    base = tmp_path_factory.mktemp("spread")
    c = SpreadConfig(**TINY, cache_dir=str(base / "cache"))
    out = base / "straight"

    def keep_layer_1(sim, roller, layer):
        if layer == 1 and not (base / "after_layer_1").exists():
            shutil.copytree(out, base / "after_layer_1")

    metrics = run_spread(c, str(out), progress=False, init_taichi=False, on_chunk=keep_layer_1)
    return c, base, out, metrics


@pytest.mark.slow
def test_tiny_two_layer_spread_end_to_end(straight_run):
    """Two layers on a tiny strip: outputs written, each layer unstarved, the second layer spread on the
    first (the zone holds more mass), the bulk density physical, the first settled supply cached."""
    c, base, out, m = straight_run
    for f in ("metrics.json", "config.toml", "particles.pvd", "roller.pvd", "roller.csv", "supply.npz",
              "side_view.png", "surface_profile.png", "density_map.png", "checkpoint.npz"):
        assert os.path.getsize(os.path.join(out, f)) > 0, f
    saved = json.load(open(os.path.join(out, "metrics.json")))
    assert [L["layer"] for L in saved["layers"]] == [1, 2]
    for L in saved["layers"]:
        assert L["supply_left_fraction"] > 0.2, L
    one, two = saved["layers"]
    assert two["bulk_density_kg_m3"] * 2 > one["bulk_density_kg_m3"] * 1.5  # a second layer's worth of mass
    assert 100 < m["bulk_density_kg_m3"] < 1000 * np.pi / 6 * 1.25
    assert m["coverage"] > 0.5
    assert m["supply_left_fraction"] == min(one["supply_left_fraction"], two["supply_left_fraction"])
    assert len(os.listdir(base / "cache")) == 1


@pytest.mark.slow
def test_resumed_spread_equals_uninterrupted_run(straight_run):
    """Resumed from the checkpoint layer 1 ended with, then Ctrl-C inside a chunk of the second layer's
    pass (after the bed was edited and the second supply settled), then resumed again: positions,
    velocities and spins bit for bit, and the same metrics, as the uninterrupted run."""
    from taichi_dem.scenes.spread_run import run_spread

    c, base, out, metrics = straight_run
    step = metrics["layers"][1]["pass_start_step"] + 5000
    other = base / "after_layer_1"
    assert load_ck(other)["meta"]["layer"] == 1  # the copy holds layer 1's end, nothing of layer 2
    with pytest.MonkeyPatch.context() as mp:
        interrupt_at(mp, step, mid_chunk=True)
        with pytest.raises(KeyboardInterrupt):
            run_spread(c, str(other), resume=True, progress=False, init_taichi=False)
    assert int(load_ck(other)["step"]) == step  # Ctrl-C left a usable checkpoint, at the step it stopped
    assert not os.path.exists(os.path.join(other, "metrics.json"))
    m = run_spread(c, str(other), resume=True, progress=False, init_taichi=False)
    a, b = load_ck(out), load_ck(other)
    assert int(a["step"]) == int(b["step"])
    for key in ("position", "velocity", "angular_velocity"):
        assert np.array_equal(a[key], b[key]), key
    for key in PHYSICAL_KEYS:
        assert np.array_equal(metrics[key], m[key], equal_nan=True), key


# ------------------------------------------------------------------------------ calibration (no Taichi)
def test_calibration_crossing_is_linear_in_log_scale_and_says_when_nothing_brackets():
    from taichi_dem.scenes.calibrate import crossing

    s, ok = crossing([0.001, 0.01, 0.1], [620.0, 580.0, 500.0], 600.0)
    assert ok and s == pytest.approx(10 ** (-3 + 0.5))  # halfway between 620 and 580 in log(scale)
    s, ok = crossing([0.001, 0.01], [560.0, 520.0], 579.8)  # even the least cohesive packs below the target
    assert not ok and s == 0.001


def test_calibration_csv_round_trip_and_summary(tmp_path):
    """Rows appended to the CSV read back as written; the summary brackets the target, and the hold-out
    stage gives each speed's mean with its t interval and the paired change per seed."""
    from taichi_dem.scenes import calibrate as cal

    path = str(tmp_path / "cal.csv")
    rows = []
    for scale, rho in ((0.002, 600.0), (0.02, 560.0)):
        for seed, e in enumerate((-2.0, 0.0, 2.0)):
            rows.append(dict(stage="calibrate", vs_mm_s=100.0, hamaker_scale=scale, seed=seed,
                             bulk_density_kg_m3=rho + e, config_hash="abc"))
    for seed, (a, b) in enumerate(((580.0, 550.0), (582.0, 549.0), (578.0, 551.0))):
        rows.append(dict(stage="holdout", vs_mm_s=100.0, hamaker_scale=0.0063, seed=seed, bulk_density_kg_m3=a,
                         config_hash="abc"))
        rows.append(dict(stage="holdout", vs_mm_s=140.0, hamaker_scale=0.0063, seed=seed, bulk_density_kg_m3=b,
                         config_hash="abc"))
    for r in rows:
        cal.append_row(path, r)
    back = cal.read_rows(path)
    assert len(back) == len(rows) and back[0]["stage"] == "calibrate" and back[0]["bulk_density_kg_m3"] == 598.0
    res = cal.summarize(back, target=579.8)
    assert res["bracketed"] and 0.002 < res["calibrated_scale"] < 0.02
    assert res["scales"][0]["seeds"] == 3 and res["scales"][0]["bulk_density_kg_m3"] == pytest.approx(600.0)
    h = res["holdout"]
    assert h["by_speed"][100.0]["bulk_density_kg_m3"]["mean"] == pytest.approx(580.0)
    assert h["by_speed"][140.0]["error_pct"] == pytest.approx(100 * (550.0 / 543.1 - 1))
    changes = [100 * (b / a - 1) for a, b in ((580.0, 550.0), (582.0, 549.0), (578.0, 551.0))]
    assert h["paired_change_pct"]["mean"] == pytest.approx(np.mean(changes)) and h["paired_change_pct"]["pairs"] == 3
    assert "calibrated hamaker_scale" in cal.report(res)


def test_calibration_resumes_without_rerunning_finished_runs(tmp_path, monkeypatch):
    """An ensemble interrupted after some runs continues with the missing ones only (rows in the CSV are
    not rerun), then runs the hold-out at the calibrated scale on the same seeds."""
    from types import SimpleNamespace

    from taichi_dem.scenes import calibrate as cal
    from taichi_dem.scenes import spread_run

    calls = []

    def fake_run(c, out, **kw):  # denser with less cohesion and at lower speed, as the physics says
        calls.append((c.vs_mm_s, c.hamaker_scale, c.seed))
        rho = 600.0 - 40.0 * math.log10(c.hamaker_scale / 0.002) - 0.5 * (c.vs_mm_s - 100.0) + c.seed
        return dict(bulk_density_kg_m3=rho, apparent_density_kg_m3=rho, n_particles=10)

    monkeypatch.setattr(spread_run, "run_spread", fake_run)
    args = SimpleNamespace(set={}, first_seed=0, seeds=2, csv=str(tmp_path / "cal.csv"), speed=100.0,
                           holdout_speed=140.0, target=579.8, scales=[0.002, 0.02], out=str(tmp_path / "runs"),
                           no_holdout=True)
    cal.run(args)
    assert len(calls) == 4
    calls.clear()
    args.no_holdout = False
    res = cal.run(args)
    assert all(stage_scale != 0.002 and stage_scale != 0.02 for _, stage_scale, _ in calls)  # only the hold-out
    assert sorted((v, s) for v, _, s in calls) == [(100.0, 0), (100.0, 1), (140.0, 0), (140.0, 1)]
    assert res["bracketed"] and res["holdout"]["paired_change_pct"]["pairs"] == 2
    calls.clear()
    cal.run(args)
    assert calls == []  # everything is in the CSV


def test_settle_progress_lines_come_at_each_multiple_of_the_interval_from_any_start():
    """A supply on a bed settles from the step the last pass ended at, so its chunk ends are off any grid: the
    progress line still comes once at each multiple of the interval."""
    from taichi_dem.scenes.spread_run import crossed

    due = crossed(20000)
    counts = (1500, 19999, 21500, 23500, 41000, 41500, 99000)
    assert [due(n) for n in counts] == [False, False, True, False, True, False, True]
