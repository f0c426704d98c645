"""Executes the paper-replication notebook (a jupytext percent script) as a script."""
import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
NOTEBOOK = os.path.join(ROOT, "studies", "paper_replication.py")


def test_notebook_is_a_jupytext_percent_notebook():
    jupytext = pytest.importorskip("jupytext")
    nb = jupytext.read(NOTEBOOK)
    kinds = [c.cell_type for c in nb.cells]
    assert kinds.count("markdown") >= 5 and kinds.count("code") >= 5


def test_paper_replication_notebook_runs(tmp_path):
    env = dict(os.environ, MPLBACKEND="Agg")
    env["PYTHONPATH"] = os.pathsep.join([ROOT, env.get("PYTHONPATH", "")])
    r = subprocess.run(
        [sys.executable, NOTEBOOK, "--gen", "25", "--pop", "60", "--out", str(tmp_path)],
        capture_output=True, text=True, env=env, cwd=str(tmp_path), timeout=120,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    out = r.stdout
    assert "design points equal Table 4's (to 0.01): True" in out
    assert "eq. 24 reproduced to its printed digits: True" in out
    line = next(l for l in out.splitlines() if l.startswith("max |Table 5 deviation| = "))
    assert float(line.split("=")[1].split()[0]) < 0.005
    assert "all Pareto points non-dominated: True" in out
    for f in ("pareto.csv", "choices.csv", "fig5_residuals_normal.png", "fig6_surface_density.png", "pareto_3d.png"):
        assert (tmp_path / f).exists(), f
