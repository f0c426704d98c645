"""``taichi-dem fit | optimize | study`` (the command-line contract) and the no-Taichi rule."""
import argparse
import json
import os
import re
import subprocess
import sys

import pandas as pd
import pytest

from taichi_dem.errors import UsageError
from taichi_dem.study import cli as study_cli

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TESTS = os.path.join(ROOT, "tests")
DATA = os.path.join(TESTS, "data", "table4.csv")
RESP = ["density", "density_std", "roughness"]
TERMS = {"1", "vs", "d50", "vs^2", "d50^2", "vs*d50"}


def run(argv):
    """Parse with a parser holding only this package's subcommands and dispatch like main()."""
    parser = argparse.ArgumentParser(prog="taichi-dem")
    study_cli.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(argv)
    return args.func(args)


def _env():
    env = dict(os.environ, MPLBACKEND="Agg")
    env["PYTHONPATH"] = os.pathsep.join([ROOT, TESTS, env.get("PYTHONPATH", "")])
    return env


MAIN = "import sys; from taichi_dem.cli import main; sys.exit(main(sys.argv[1:]))"


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    out = tmp_path_factory.mktemp("fit")
    assert run(["fit", DATA, "--factors", "vs,d50", "--responses", ",".join(RESP), "--out", str(out)]) == 0
    return out


def test_register_adds_the_three_subcommands():
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(dest="command")
    study_cli.register(sub)
    assert {"fit", "optimize", "study"} <= set(sub.choices)
    for name in ("fit", "optimize", "study"):
        assert callable(sub.choices[name].get_default("func"))


def test_fit_writes_rsm_json_with_the_documented_keys(fitted):
    d = json.loads((fitted / "rsm.json").read_text())
    assert set(d) == set(RESP)
    for r in RESP:
        block = d[r]
        assert {"terms", "r2", "adj_r2", "pred_r2", "anova"} <= set(block)
        assert set(block["terms"]) == TERMS
        assert 0 < block["pred_r2"] < block["adj_r2"] < block["r2"] < 1
        sources = [row["source"] for row in block["anova"]]
        assert sources[0] == "Model" and {
            "vs",
            "d50",
            "vs^2",
            "d50^2",
            "vs*d50",
            "Residual",
            "Lack of Fit",
            "Pure Error",
            "Cor Total",
        } <= set(sources)
        assert all({"sum_sq", "df", "F", "p"} <= set(row) for row in block["anova"])
    assert d["density"]["terms"]["vs^2"] == pytest.approx(7.8667e-4, rel=1e-3)
    text = (fitted / "anova.md").read_text()
    assert "## density" in text and "Lack of Fit" in text and "not estimable" in text
    assert (fitted / "residuals_normal.png").exists() and (fitted / "surface_roughness.png").exists()


def test_fit_reduce_gives_eq24(tmp_path):
    assert (
        run(
            [
                "fit",
                DATA,
                "--factors",
                "vs,d50",
                "--responses",
                "density",
                "--out",
                str(tmp_path),
                "--reduce",
                "0.05",
                "--no-figures",
            ]
        )
        == 0
    )
    t = json.loads((tmp_path / "rsm.json").read_text())["density"]["terms"]
    assert {k: round(v, 4) for k, v in t.items()} == {
        "1": 716.3832,
        "vs": -0.3129,
        "d50": -3.7645,
        "vs^2": 0.0008,
        "d50^2": 0.0234,
    }


def test_optimize_writes_pareto_and_choices(fitted, tmp_path):
    rc = run(
        [
            "optimize",
            str(fitted / "rsm.json"),
            "--bounds",
            "vs=100:300,d50=50:100",
            "--maximize",
            "density",
            "--minimize",
            "density_std,roughness",
            "--pop",
            "30",
            "--gen",
            "15",
            "--seed",
            "1",
            "--out",
            str(tmp_path),
        ]
    )
    assert rc == 0
    p = pd.read_csv(tmp_path / "pareto.csv")
    assert list(p.columns) == ["vs", "d50", "density", "density_std", "roughness"]
    assert len(p) > 5 and p.vs.between(100, 300).all() and p.d50.between(50, 100).all()
    c = pd.read_csv(tmp_path / "choices.csv")
    assert c["choice"].tolist() == ["max density", "min density_std", "min roughness", "compromise"]
    assert c.loc[0, "density"] == pytest.approx(p.density.max())
    for f in ("pareto_pairs.png", "pareto_3d.png"):
        assert (tmp_path / f).stat().st_size > 10_000


@pytest.mark.parametrize(
    "argv, flag, hint",
    [
        (["fit", DATA, "--factors", "vs,d50", "--responses", "density", "--reduce", "1.5"], "--reduce", "(0, 1)"),
        (["fit", DATA, "--factors", "vs,speed", "--responses", "density"], "--factors", "speed"),
        (["fit", DATA, "--factors", "vs,d50", "--responses", "dens"], "--responses", "dens"),
        (["optimize", "RSM", "--bounds", "vs=300:100,d50=50:100", "--maximize", "density"], "--bounds", "LOW < HIGH"),
        (["optimize", "RSM", "--bounds", "vs=100:300", "--maximize", "density"], "--bounds", "d50"),
        (["optimize", "RSM", "--maximize", "density", "--pop", "2"], "--pop", ">= 4"),
        (["optimize", "RSM", "--maximize", "density", "--gen", "x"], "--gen", ">= 1"),
        (["optimize", "RSM", "--maximize", "speed"], "--maximize", "speed"),
        (["optimize", "RSM", "--maximize", "density", "--weights", "1,2"], "--weights", "1 positive"),
        (["study", "--workers", "0"], "--workers", ">= 1"),
        (["study", "--simulate", "nope_module_xyz:f"], "--simulate", "nope_module_xyz"),
    ],
)
def test_bad_flags_raise_usage_error_naming_the_flag(argv, flag, hint, fitted, tmp_path):
    argv = [str(fitted / "rsm.json") if a == "RSM" else a for a in argv] + ["--out", str(tmp_path)]
    with pytest.raises(UsageError) as e:
        run(argv)
    msg = str(e.value)
    assert msg.startswith(flag) and hint in msg and "\n" not in msg


def test_bad_flag_exits_2_through_main(tmp_path):
    r = subprocess.run(
        [
            sys.executable,
            "-c",
            MAIN,
            "fit",
            DATA,
            "--factors",
            "vs,d50",
            "--responses",
            "density",
            "--reduce",
            "7",
            "--out",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        env=_env(),
        cwd=ROOT,
        timeout=120,
    )
    assert r.returncode == 2
    assert "--reduce" in r.stderr and "(0, 1)" in r.stderr and "Traceback" not in r.stderr


def test_bad_config_key_exits_2(tmp_path):
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[optimize]\npop = 1\n")
    with pytest.raises(UsageError, match=r"^--config: optimize.pop"):
        run(["study", "--config", str(cfg), "--simulate", "study_standin:quadratic_case", "--out", str(tmp_path)])
    cfg.write_text("desing = 'ccd-face'\n")
    with pytest.raises(UsageError, match=r"^--config: unknown key"):
        run(["study", "--config", str(cfg), "--out", str(tmp_path)])


SMALL = """
seed = 7
[fit]
bootstrap = 30
[optimize]
pop = 24
gen = 12
"""


def test_study_end_to_end_with_a_stand_in_and_resume(tmp_path, capsys):
    cfg = tmp_path / "small.toml"
    cfg.write_text(SMALL)
    out = tmp_path / "study"
    argv = [
        "study",
        "--config",
        str(cfg),
        "--simulate",
        "study_standin:quadratic_case",
        "--workers",
        "2",
        "--out",
        str(out),
    ]
    assert run(argv) == 0
    # stdout is not a terminal here (captured, as in `taichi-dem study > log`): one plain line per finished case
    lines = [ln for ln in capsys.readouterr().out.splitlines() if " ETA " in ln]
    design = [ln for ln in lines if ln.startswith("design cases: case ")]
    assert len(design) == 13 and len(lines) == 13 + 4, lines
    assert sorted(int(ln.split()[3]) for ln in design) == list(range(1, 14))  # each case once, by its number
    assert [ln.split("; ")[1].split()[0] for ln in design] == [f"{k}/13" for k in range(1, 14)]
    assert all(re.search(r"\[[0-9a-f]{16}\] vs_mm_s=\S+ d50_um=\S+ seed=\d+: done in \d+\.\d s;", ln) for ln in design)
    assert all(re.search(r"ETA \d+m\d\ds$", ln) for ln in lines)
    assert sum(ln.startswith("verification: case ") and "/4 finished" in ln for ln in lines) == 4
    for f in (
        "report.md",
        "rsm.json",
        "anova.md",
        "design.csv",
        "results.csv",
        "pareto.csv",
        "choices.csv",
        "verification.csv",
        "study.toml",
    ):
        assert (out / f).exists(), f
    results = pd.read_csv(out / "results.csv")
    assert len(results) == 13 and (results.status == "done").all()
    centre = results[results.point_type == "center"]
    assert centre.seed.nunique() == 5 and centre.density.nunique() == 5  # replicates differ
    rsmj = json.loads((out / "rsm.json").read_text())
    assert rsmj["density"]["lack_of_fit"]["estimable"] is True
    ver = pd.read_csv(out / "verification.csv")
    assert len(ver) == 12 and set(ver.response) == set(RESP) and ver.simulated.notna().all()
    # the stand-in is an exact quadratic plus noise: the surrogate's error is of the noise's size
    assert (ver.error.abs() < 8 * ver.response.map({"density": 1.5, "density_std": 1.0, "roughness": 0.15})).all()
    report = (out / "report.md").read_text()
    for section in (
        "## Design",
        "## Cases",
        "## Response surfaces",
        "## Multi-objective optimisation",
        "## Verification",
    ):
        assert section in report
    assert "figures/surface_density.png" in report and "bootstrap band" in report
    n_case_dirs = len(os.listdir(out / "cases"))
    assert n_case_dirs == 13 + 4
    # rerun: everything cached, nothing recomputed
    assert run(argv) == 0
    assert " ETA " not in capsys.readouterr().out  # no case ran
    results2 = pd.read_csv(out / "results.csv")
    assert (results2.status == "cached").all() and results2.density.tolist() == results.density.tolist()
    assert len(os.listdir(out / "cases")) == n_case_dirs
    # every point twice: the first replicate is the study above (cached), the second gets new seeds; the data CSV
    # is the results table, and refitting it gives the study's surfaces
    data = tmp_path / "data" / "study.csv"
    assert run(argv + ["--replicates", "2", "--data", str(data)]) == 0
    results3 = pd.read_csv(out / "results.csv")
    assert len(results3) == 26 and results3.replicate.tolist() == [0] * 13 + [1] * 13
    assert (results3.status[:13] == "cached").all() and (results3.status[13:] == "done").all()
    assert results3.seed.nunique() == 26 and results3.density[:13].tolist() == results.density.tolist()
    for r in (0, 1):
        same = results3[results3.replicate == r][["vs", "d50"]].to_numpy()
        assert (same == results[["vs", "d50"]].to_numpy()).all()
    assert (results3.wall_time_s > 0).all()
    assert pd.read_csv(data).equals(results3)
    rsm3 = json.loads((out / "rsm.json").read_text())
    lof = rsm3["density"]["lack_of_fit"]
    assert lof["df_pure_error"] == 26 - 9  # 9 distinct points of the CCD
    refit = tmp_path / "refit"
    assert run(["fit", str(data), "--factors", "vs,d50", "--responses", ",".join(RESP), "--out", str(refit),
                "--no-figures"]) == 0
    again = json.loads((refit / "rsm.json").read_text())
    for name in RESP:
        assert again[name]["terms"] == pytest.approx(rsm3[name]["terms"], rel=1e-9), name
    with pytest.raises(UsageError, match="--replicates: must be an integer >= 1"):
        run(argv + ["--replicates", "0"])


def test_study_through_a_dask_scheduler(tmp_path):
    from distributed import LocalCluster

    cfg = tmp_path / "small.toml"
    cfg.write_text(SMALL + "\n[verify]\nenabled = false\n")
    with LocalCluster(
        n_workers=1, processes=False, protocol="tcp", host="127.0.0.1", dashboard_address=None
    ) as cluster:
        rc = run(
            [
                "study",
                "--config",
                str(cfg),
                "--simulate",
                "study_standin:quadratic_case",
                "--scheduler",
                cluster.scheduler_address,
                "--out",
                str(tmp_path / "s"),
                "--no-progress",
            ]
        )
    assert rc == 0
    report = (tmp_path / "s" / "report.md").read_text()
    assert "dask scheduler tcp://127.0.0.1" in report and "## Verification" not in report


def test_study_layer_never_imports_taichi(tmp_path):
    code = (
        "import sys, pandas as pd\n"
        "import taichi_dem.study as s\n"
        "from taichi_dem.study import design, rsm, optimize, runner, pipeline, report, cli\n"
        f"fits = rsm.fit_all(pd.read_csv({DATA!r}), ['vs', 'd50'], ['density', 'roughness'])\n"
        "optimize.optimize(fits, maximize=['density'], minimize=['roughness'], pop=10, gen=3)\n"
        "pipeline.StudyConfig()\n"
        "bad = [m for m in sys.modules if m == 'taichi' or m.startswith('taichi.')]\n"
        "assert not bad, bad\n"
        "print('ok')\n"
    )
    r = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=_env(), cwd=str(tmp_path), timeout=120
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "ok"


def test_study_with_a_failing_case_still_fits_and_reports_it(tmp_path, capsys):
    cfg = tmp_path / "small.toml"
    cfg.write_text(SMALL + "\n[verify]\nenabled = false\n")
    out = tmp_path / "s"
    rc = run(
        [
            "study",
            "--config",
            str(cfg),
            "--simulate",
            "study_standin:failing_case",
            "--workers",
            "1",
            "--out",
            str(out),
            "--no-progress",
        ]
    )
    assert rc == 1  # a failed case makes the command fail, after writing everything else
    assert " ETA " not in capsys.readouterr().out  # --no-progress: no progress lines either
    results = pd.read_csv(out / "results.csv")
    assert (results.status == "failed").sum() == 1 and results.density.isna().sum() == 1
    rsmj = json.loads((out / "rsm.json").read_text())
    assert all(rsmj[r]["n_obs"] == 12 for r in RESP)
    report = (out / "report.md").read_text()
    assert "FAILED" in report and "stand-in failure" in report and (out / "pareto.csv").exists()


def test_the_dask_benchmark_study_config_loads():
    """benchmarks/study_tiny.toml (RESULTS, the study through Dask) is a valid study of 13 smoke cases whose
    base parameters are spreading-case fields."""
    from pathlib import Path

    from taichi_dem.scenes.spreading import SpreadConfig
    from taichi_dem.study.pipeline import StudyConfig

    cfg = StudyConfig.from_toml(Path(__file__).resolve().parents[1] / "benchmarks" / "study_tiny.toml")
    assert [f.param for f in cfg.factors] == ["vs_mm_s", "d50_um"] and not cfg.verify
    SpreadConfig.from_dict(dict(cfg.base, vs_mm_s=300.0, d50_um=50.0))  # raises on an unknown or bad field
