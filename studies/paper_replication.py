# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Replicating the paper's statistics from its own data
#
# *Investigation of the Effects of Roller Spreading Parameters on Powder Bed Quality in SLS*,
# sections 2.4, 2.5, 3.1 and 3.3: the authors ran a rotatable central composite design (Table 3,
# 13 DEM runs, Table 4) in Design-Expert 8, fitted quadratic response surfaces (eq. 20), printed
# the reduced models eq. 24-26, and ran MATLAB's `gamultiobj` (NSGA-II) on the surfaces
# (Table 5).  This notebook redoes all of it with `taichi_dem.study` (statsmodels + pymoo) from
# the Table 4 numbers alone -- no DEM is needed.
#
# Run it as a script (`python studies/paper_replication.py [--gen N] [--out DIR]`) or open it
# with jupytext.

# %%
import argparse
import os
from pathlib import Path

import numpy as np
import pandas as pd

from taichi_dem.study import optimize as opt
from taichi_dem.study import rsm
from taichi_dem.study.design import Factor, central_composite

parser = argparse.ArgumentParser(description=__doc__)
parser.add_argument("--gen", type=int, default=200, help="NSGA-II generations (paper: 200)")
parser.add_argument("--pop", type=int, default=100, help="NSGA-II population (paper: 100)")
parser.add_argument("--out", default=os.path.join("runs", "paper_replication"), help="folder for the figures and CSVs")
args, _ = parser.parse_known_args()  # tolerate a Jupyter kernel's own arguments

try:
    HERE = Path(__file__).resolve().parent
except NameError:  # inside Jupyter
    HERE = Path.cwd()
candidates = [HERE.parent / "tests" / "data" / "table4.csv", HERE / "tests" / "data" / "table4.csv", Path.cwd() / "tests" / "data" / "table4.csv"]
TABLE4 = next(p for p in candidates if p.exists())
OUT = Path(args.out)
OUT.mkdir(parents=True, exist_ok=True)
RESP = ["density", "density_std", "roughness"]

# %% [markdown]
# ## 1. The design (Table 3, Table 4)
#
# A rotatable CCD for two factors has α = (2²)^¼ = √2.  With the factorial levels
# 100/250 mm/s and 50/100 µm, the axial levels are 175 ± 75√2 mm/s and 75 ± 25√2 µm.
# Table 3 prints 39.46 µm; Table 4 (and the design) have 39.64.

# %%
factors = [Factor("vs", 100, 250, units="mm/s", param="vs_mm_s"), Factor("d50", 50, 100, units="µm", param="d50_um")]
design = central_composite(factors, n_center=5)
print(design.summary())
table4 = pd.read_csv(TABLE4)
ours = sorted(map(tuple, np.round(design.natural, 2)))
theirs = sorted(map(tuple, table4[["vs", "d50"]].to_numpy()))
print("design points equal Table 4's (to 0.01):", np.allclose(ours, theirs, atol=0.0051))
table4

# %% [markdown]
# ## 2. Full quadratic surfaces and ANOVA
#
# Fitted in coded units, as Design-Expert does.  The table prints rounded axial values; the fit
# snaps them back to the exact design levels ±√2 (this matters at the 4th printed digit of
# eq. 24).  The five centre runs of Table 4 are identical, so pure error is zero and the
# lack-of-fit test is not estimable -- which the study layer's seeded replicates fix.

# %%
full = rsm.fit_all(table4, ["vs", "d50"], RESP)
for res in full.values():
    print(res.summary())
    print()

# %% [markdown]
# ## 3. Eq. 24-26 by hierarchical backward elimination at p > 0.05
#
# Design-Expert's backward elimination: refit after each step, remove the term with the
# largest p-value above 0.05 among those no other term contains.  One term goes from each
# model (vs·d50, vs·d50, d50²).  The paper's typos are corrected in the reference: eq. 25's
# −0.33340 is −0.3340 and eq. 26's "0.0002 d v_s²" is 0.0002 v_s².

# %%
PRINTED = {  # eq. 24-26 as printed (typos corrected), natural units
    "density": {"1": 716.3832, "vs": -0.3129, "d50": -3.7645, "vs^2": 0.0008, "d50^2": 0.0234},
    "density_std": {"1": 149.1053, "vs": -0.3340, "d50": -2.0568, "vs^2": 0.0011, "d50^2": 0.0194},
    "roughness": {"1": 57.6460, "vs": -0.1181, "d50": -0.1330, "vs^2": 0.0002, "vs*d50": 0.0006},
}
reduced = rsm.fit_all(table4, ["vs", "d50"], RESP, reduce=0.05)
rows = []
for r, res in reduced.items():
    print(res.equation(), "   removed:", ", ".join(f"{t} (p = {p:.3f})" for t, p in res.eliminated))
    for term, printed in PRINTED[r].items():
        ours_v = res.natural_params.get(term, float("nan"))
        rows.append(dict(response=r, term=term, printed=printed, ours=ours_v, ours_rounded=round(ours_v, 4), match=round(ours_v, 4) == printed))
eq_table = pd.DataFrame(rows)
print(eq_table.to_string(index=False))
print("eq. 24 reproduced to its printed digits:", bool(eq_table[eq_table.response == "density"].match.all()))
no_snap = rsm.fit(table4, ["vs", "d50"], "density", reduce=0.05, snap=False)
print("without snapping (rounded table values):", no_snap.equation())

# %% [markdown]
# ## 4. Table 5 from the full quadratics
#
# Table 5's objective values are the *full* quadratics (not eq. 24-26) evaluated at its
# solutions; f(1) is minus the density.

# %%
TABLE5 = pd.DataFrame(
    [
        (100.000, 50.000, -566.332, 71.509, 44.637), (145.201, 52.547, -555.438, 69.179, 43.021),
        (124.124, 100.000, -545.108, 113.938, 41.099), (153.701, 55.058, -551.242, 69.371, 42.750),
        (122.961, 50.120, -562.044, 69.813, 43.759), (105.078, 50.003, -565.348, 71.035, 44.424),
        (126.765, 97.187, -542.746, 108.696, 41.219), (151.930, 68.351, -539.267, 74.025, 42.255),
        (109.506, 50.645, -563.553, 70.626, 44.202), (129.048, 88.767, -538.274, 95.260, 41.578),
        (120.959, 99.525, -544.970, 113.299, 41.123), (118.713, 98.379, -544.272, 111.400, 41.182),
        (146.365, 91.364, -538.048, 98.421, 41.471), (139.111, 50.677, -558.840, 69.282, 43.257),
        (114.194, 87.017, -539.307, 93.891, 41.798), (124.878, 95.907, -542.035, 106.622, 41.277),
        (104.755, 100.000, -546.880, 115.748, 41.181), (133.703, 50.750, -559.483, 69.377, 43.396),
        (139.166, 90.231, -538.007, 96.921, 41.494), (152.929, 66.994, -540.043, 73.241, 42.296),
    ],
    columns=["vs", "d50", "f1", "f2", "f3"],
)
X5 = TABLE5[["vs", "d50"]].to_numpy()
pred = pd.DataFrame({"f1": -full["density"].predict(X5), "f2": full["density_std"].predict(X5), "f3": full["roughness"].predict(X5)})
dev = (pred - TABLE5[["f1", "f2", "f3"]]).abs()
print(pd.concat([TABLE5, pred.add_prefix("ours_"), dev.add_prefix("dev_")], axis=1).round(4).to_string(index=False))
print(f"max |Table 5 deviation| = {dev.to_numpy().max():.5f}  (f1 {dev.f1.max():.5f}, f2 {dev.f2.max():.5f}, f3 {dev.f3.max():.5f})")

# %% [markdown]
# ## 5. NSGA-II (section 3.1 settings) and the preferred solutions
#
# Population 100, 200 generations, crossover probability 0.8, 100 ≤ vs ≤ 300 mm/s,
# 50 ≤ d50 ≤ 100 µm; maximise density, minimise its standard deviation and the roughness.

# %%
pareto = opt.optimize(full, opt.PAPER_BOUNDS, maximize=["density"], minimize=["density_std", "roughness"], pop=args.pop, gen=args.gen, seed=1)
choices = opt.choose(pareto)
print(pareto.summary())
chosen = opt.choices_frame(choices)
print(chosen.to_string(index=False, float_format=lambda v: f"{v:.3f}"))
print("all Pareto points non-dominated:", bool(opt.is_nondominated(pareto.F).all()))
for label, row in (("max density", 0), ("min density_std", 1), ("min roughness", 2)):
    c = next(c for c in choices if c.label == label)
    ref = TABLE5.iloc[row]
    print(f"{label:>16}: ours ({c.x['vs']:.3f}, {c.x['d50']:.3f})   Table 5 solution {row + 1}: ({ref.vs:.3f}, {ref.d50:.3f})")
pareto.to_frame().to_csv(OUT / "pareto.csv", index=False)
chosen.to_csv(OUT / "choices.csv", index=False)

# %% [markdown]
# ## 6. Figures 5 and 6, and the Pareto front

# %%
figs = [rsm.plot_normal_residuals(list(full.values()), OUT / "fig5_residuals_normal.png")]
for r, res in full.items():
    band = rsm.bootstrap_band(res, n_boot=100, seed=0, n_grid=15)
    print(band.summary())
    figs.append(rsm.plot_surface(res, OUT / f"fig6_surface_{r}.png", band=band, units={"vs": "(mm/s)", "d50": "(µm)"}))
figs += opt.plot_pareto(pareto, str(OUT), choices)
print("figures:", ", ".join(os.path.basename(str(f)) for f in figs))
