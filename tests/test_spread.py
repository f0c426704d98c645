"""Roller kinematics, spreading config validation and a tiny end-to-end spread."""
import json
import os

import numpy as np
import pytest

import taichi_dem as td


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


def test_spread_config_errors_name_the_key():
    from taichi_dem.scenes.spreading import SpreadConfig

    with pytest.raises(ValueError, match=r"vs_mm_s must be in \[1, 1000\]"):
        SpreadConfig(vs_mm_s=-5).validate()
    with pytest.raises(ValueError, match="unknown config key"):
        SpreadConfig.from_dict({"speed": 3})
    for vs in (60, 320):  # Table 2 extremes are accepted
        for ratio in (0.16, 2.63):
            for dia in (4, 40):
                for d50 in (30, 100):
                    SpreadConfig(vs_mm_s=vs, ratio=ratio, roller_diameter_mm=dia, d50_um=d50).validate()


def test_cli_bad_flag_exits_2(capsys):
    from taichi_dem.cli import main

    assert main(["spread", "--ratio", "9"]) == 2
    assert "--ratio (ratio) must be in" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:  # argparse choices
        main(["spread", "--pair-list", "fastest"])
    assert exc.value.code == 2
    assert "--pair-list" in capsys.readouterr().err


def test_spread_config_rejects_an_unknown_pair_list():
    from taichi_dem.scenes.spreading import SpreadConfig

    with pytest.raises(ValueError, match="pair_list must be one of auto, full, half, colored"):
        SpreadConfig(pair_list="fastest").validate()


def test_spread_config_rejects_an_unknown_cpu_path_and_non_boolean_switches():
    from taichi_dem.scenes.spreading import SpreadConfig

    with pytest.raises(ValueError, match="cpu_path must be one of team, serial, auto"):
        SpreadConfig(cpu_path="gpu").validate()
    with pytest.raises(ValueError, match="counter_rotating must be true or false"):
        SpreadConfig(counter_rotating="yes").validate()
    for path in ("team", "serial", "auto"):
        SpreadConfig(cpu_path=path).validate()


@pytest.mark.slow
def test_tiny_spread_end_to_end(ti_cpu, tmp_path):
    from taichi_dem.scenes.spread_run import run_spread
    from taichi_dem.scenes.spreading import SpreadConfig

    c = SpreadConfig(vs_mm_s=300, roller_diameter_mm=4, length_mm=0.3, supply_length_mm=0.5,
                     heap_height_um=300, settle_steps=4000, frames=2, checkpoint_interval=0,
                     cache_dir=str(tmp_path / "cache"))
    out = str(tmp_path / "run")
    m = run_spread(c, out, progress=False, init_taichi=False)
    for f in ("metrics.json", "config.toml", "particles.pvd", "roller.pvd", "roller.csv",
              "side_view.png", "surface_profile.png", "density_map.png", "checkpoint.npz"):
        assert os.path.getsize(os.path.join(out, f)) > 0, f
    assert len([f for f in os.listdir(os.path.join(out, "frames")) if f.endswith(".vtp")]) >= 4
    saved = json.load(open(os.path.join(out, "metrics.json")))
    for k in ("apparent_density_kg_m3", "density_std_kg_m3", "roughness_um", "coverage", "n_particles",
              "steps", "simulated_time_s", "wall_time_s", "particle_steps_per_s", "layer_height_um",
              "layer_density_kg_m3"):
        assert k in saved
    # mass below the mean surface <= mass below the gap
    assert 0 < m["layer_height_um"] and m["layer_density_kg_m3"] * m["layer_height_um"] <= \
        m["apparent_density_kg_m3"] * c.gap_um * (1 + 1e-9)
    assert m["coverage"] > 0.5           # the pass left a layer in the formation zone
    assert 100 < m["apparent_density_kg_m3"] < 1000 * np.pi / 6 * 1.2
    assert len(os.listdir(tmp_path / "cache")) == 1  # settled supply cached


def test_layer_density_recovers_a_lattice_that_the_gap_density_dilutes():
    """Two simple-cubic layers (packing pi/6) under a gap twice their height: eq. 15 over the gap gives half
    the lattice's density exactly; over the layer's mean surface height it gives the lattice's density,
    raised a little because the caps above the mean surface are sparser than the layer's mean, and at most
    by the ratio of the layer's top to that height (mass below it <= all the mass)."""
    from types import SimpleNamespace

    from taichi_dem.scenes.spreading import measure

    r, rho = 25e-6, 1000.0
    L, W = 40 * r, 4 * r
    g = np.mgrid[0:20, 0:2, 0:2].reshape(3, -1).T
    pos = (g * 2 * r + r).astype(float)
    sim = SimpleNamespace(state=lambda: {"position": pos, "radius": np.full(len(pos), r),
                                         "material": np.zeros(len(pos), int)},
                          model=SimpleNamespace(materials=[SimpleNamespace(density=rho)]))
    lay = SimpleNamespace(x_f0=0.0, x_f1=L, width=W, gap=8 * r)
    m = measure(sim, lay)
    lattice = rho * np.pi / 6
    assert m["apparent_density_kg_m3"] == pytest.approx(lattice / 2, rel=1e-6)
    h = m["layer_height_um"] * 1e-6
    assert 3 * r < h < 4 * r
    assert lattice < m["layer_density_kg_m3"] < lattice * 4 * r / h


def test_shear_modulus_scale_softens_the_powder_and_stretches_the_default_dt(ti_cpu, tmp_path):
    """Stiffness scaling: G x 0.01 gives the powder 0.61 MPa and, at the same fraction of the Rayleigh
    time (which goes as G^-1/2), a dt 10 times longer; the walls keep their modulus; out of range refused."""
    from taichi_dem.scenes.spreading import SpreadConfig, build, supply_key

    tiny = dict(vs_mm_s=300, roller_diameter_mm=4, length_mm=0.3, supply_length_mm=0.5, heap_height_um=300,
                cache_dir=str(tmp_path))
    sims = [build(SpreadConfig(**tiny, shear_modulus_scale=s).validate(), str(tmp_path))[0] for s in (None, 0.01)]
    assert [m.shear_modulus for m in sims[1].model.materials] == pytest.approx([0.61e6, 80e9])
    assert sims[1].dt / sims[0].dt == pytest.approx(10.0, rel=1e-9)
    assert supply_key(SpreadConfig(**tiny)) != supply_key(SpreadConfig(**tiny, shear_modulus_scale=0.01))
    with pytest.raises(ValueError, match=r"shear_modulus_scale must be in \[0.0001, 10\]"):
        SpreadConfig(shear_modulus_scale=0.0).validate()


def test_skin_and_vdw_cutoff_knobs_reach_the_simulation(ti_cpu, tmp_path):
    """skin_fraction sets the Verlet skin in units of the largest radius, vdw_cutoff_um the vdW cutoff;
    left at None the Simulation's defaults hold (skin 0.2 r_max, cutoff at 1 % of the weight)."""
    from taichi_dem.scenes.spreading import SpreadConfig, build, supply_key
    from taichi_dem.simulation import DEFAULT_SKIN_FRACTION

    tiny = dict(vs_mm_s=300, roller_diameter_mm=4, length_mm=0.3, supply_length_mm=0.5, heap_height_um=300,
                cache_dir=str(tmp_path))
    base = build(SpreadConfig(**tiny).validate(), str(tmp_path))[0]
    sim = build(SpreadConfig(**tiny, skin_fraction=0.5, vdw_cutoff_um=0.26).validate(), str(tmp_path))[0]
    r_max = float(sim.state()["radius"].max())
    assert base._sizes()[0] == pytest.approx(DEFAULT_SKIN_FRACTION * r_max)
    assert sim._sizes()[0] == pytest.approx(0.5 * r_max) and sim.vdw_cutoff() == pytest.approx(0.26e-6)
    assert 2 * 0.4e-9 <= base.vdw_cutoff() < 0.1e-6  # the default: well below the knob's 0.26 µm
    keys = {supply_key(SpreadConfig(**tiny, **kw)) for kw in ({}, {"skin_fraction": 0.5}, {"vdw_cutoff_um": 0.26})}
    assert len(keys) == 3
    for field, bad in (("skin_fraction", 0.0), ("vdw_cutoff_um", 1e3)):
        with pytest.raises(ValueError, match=f"{field} must be in"):
            SpreadConfig(**{field: bad}).validate()
