"""Compile time against run time and bits: Taichi's compile options on the engine's kernels.

Each option set runs in a fresh process with Taichi's offline cache off (every kernel compiled cold): a
falling lattice of ``--n`` spheres (Table 1 powder, cohesion x 0.007, EPSD rolling, with and without
sleeping (``--sleep``), steel floor, periodic in x and y) runs 10 steps and ``--steps`` steps (every kernel is
built at its first launch; the list rebuild's first comes in those steps), then ``--steps`` timed steps.
"compile" is the first 10 steps plus the first block's time over the timed block's; "front end" the part of it in
Taichi's Python front end (each kernel's AST to its IR). Besides ``ti.init``'s options,
``source_info=taichi`` builds Taichi's per-node source text at every node instead of once per position
(:func:`taichi_dem.runtime.memoize_source_info`). The rounds alternate the option
sets, so that a shared machine's drift falls on all of them. The final positions are compared bit for
bit with the first option set's.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

from benchmarks import common

NAME = "compile"
OPTION_SETS = "default;cfg_optimization=False;advanced_optimization=False"

CASE = r"""
import json, sys, time
import numpy as np
import taichi as ti
opts = json.loads(sys.argv[1])
source_info = opts.pop("source_info", "memo")
n, steps, out, sleep = int(sys.argv[2]), int(sys.argv[3]), sys.argv[4], sys.argv[5] == "on"
ti.init(arch=ti.cpu, default_fp=ti.f64, log_level=ti.ERROR, offline_cache=False, **opts)
import taichi_dem as td
import taichi_dem.simulation
if source_info == "taichi":  # Taichi's own per-node source text, built at every node (taichi_dem.runtime)
    from taichi.lang.ast import ast_transformer_utils as utils
    utils.ASTTransformerContext.get_pos_info = utils.ASTTransformerContext.get_pos_info.original
from taichi.lang import kernel_impl
front = [0.0]  # seconds in Taichi's Python front end (a kernel's AST to its IR, ti.funcs inlined)
_materialize = kernel_impl.Kernel.materialize
def materialize(self, *a, **kw):
    t = time.perf_counter()
    try:
        return _materialize(self, *a, **kw)
    finally:
        front[0] += time.perf_counter() - t
kernel_impl.Kernel.materialize = materialize
from taichi_dem.materials import table1_model
powder, steel, model = table1_model(cohesion=True, hamaker_scale=0.007)
model.pair_table()  # the host-side restitution solve, outside the compile time
side = int(np.ceil(np.sqrt(n / 20)))
a, L = 84e-6, side * 84e-6
g = (np.arange(side) + 0.5) * a
layers = int(np.ceil(n / side**2))
pos = np.array([(x, y, (k + 0.5) * a) for k in range(layers) for x in g for y in g])[:n]
pos += np.random.default_rng(0).uniform(-5e-6, 5e-6, pos.shape)
sim = td.Simulation(domain=td.Box(lo=(0, 0, 0), hi=(L, L, (layers + 20) * a), periodic=(True, True, False)),
                    model=model, gravity=(0, 0, -9.81), dt=1e-7,
                    sleep=td.Sleep(speed=2e-4, steps=2000, wake_distance=5e-5) if sleep else None)
sim.add_wall(td.Plane(point=(0, 0, 0), normal=(0, 0, 1), material=steel))
sim.add_particles(position=pos, radius=np.full(len(pos), 2e-5), material=powder,
                  velocity=np.tile([0.0, 0.0, -0.5], (len(pos), 1)))
t0 = time.perf_counter(); sim.run(steps=10); t1 = time.perf_counter()
sim.run(steps=steps); t2 = time.perf_counter()  # the list rebuild's kernels compile at its first launch
sim.run(steps=steps); t3 = time.perf_counter()
np.save(out, sim.state()["position"])
print(json.dumps(dict(compile_s=(t1 - t0) + (t2 - t1) - (t3 - t2), run_s=t3 - t2, front_s=front[0])))
"""


def add_arguments(p: argparse.ArgumentParser):
    p.add_argument("--n", type=int, default=3000, help="spheres")
    p.add_argument("--steps", type=int, default=12000, help="steps of the warm-up block and of the timed block")
    p.add_argument("--rounds", type=int, default=3, help="alternating rounds of all option sets")
    p.add_argument("--options", default=OPTION_SETS,
                   help="option sets separated by ';', each 'default' or comma-separated ti.init key=value "
                        "(and source_info=taichi: Taichi's own per-node source text)")
    p.add_argument("--sleep", default="on,off", help="sleeping on, off or both (on,off)")
    p.add_argument("--out", default=None)
    p.add_argument("--record", action="store_true", help="write the section of RESULTS.md")
    p.add_argument("--results", default=None)


def parse_options(text: str) -> list[tuple[str, dict]]:
    sets = []
    for item in (s.strip() for s in text.split(";")):
        if not item:
            continue
        if item == "default":
            sets.append((item, {}))
            continue
        opts = {}
        for kv in item.split(","):
            k, sep, v = kv.partition("=")
            if not sep or not k.strip():
                raise common.ArgumentError(f"--options: {kv!r} is not key=value")
            v = v.strip()
            opts[k.strip()] = {"true": True, "false": False}.get(v.lower(), int(v) if v.isdigit() else v)
        sets.append((item, opts))
    if not sets:
        raise common.ArgumentError("--options: no option set given")
    return sets


def run(args, argv=None) -> int:
    import numpy as np

    sets = parse_options(args.options)
    sleeps = [s.strip() for s in args.sleep.split(",") if s.strip()]
    if not sleeps or any(s not in ("on", "off") for s in sleeps):
        raise common.ArgumentError(f"--sleep: give on, off or on,off, got {args.sleep!r}")
    out = common.out_dir(args.out)
    root = Path(__file__).resolve().parents[1]
    env = dict(os.environ, PYTHONPATH=str(root) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    rows = []
    for r in range(args.rounds):
        for sleep in sleeps:
            for k, (label, opts) in enumerate(sets):
                npy = out / f"compile_positions_{sleep}_{k}.npy"
                proc = subprocess.run([sys.executable, "-c", CASE, json.dumps(opts), str(args.n), str(args.steps),
                                       str(npy), sleep], capture_output=True, text=True, env=env)
                if proc.returncode != 0:
                    raise RuntimeError(f"{label}: {proc.stderr[-2000:]}")
                res = json.loads(proc.stdout.strip().splitlines()[-1])
                same = bool(np.array_equal(np.load(out / f"compile_positions_{sleep}_0.npy"), np.load(npy)))
                rows.append(dict(round=r + 1, sleep=sleep, options=label, compile_s=res["compile_s"],
                                 front_s=res["front_s"], run_s=res["run_s"], same_bits=same))
                print(f"round {r + 1}, sleeping {sleep}: {label}: compile {res['compile_s']:.1f} s (front end "
                      f"{res['front_s']:.1f} s), {args.steps} "
                      f"steps {res['run_s']:.2f} s, same bits as '{sets[0][0]}': {same}", flush=True)
    common.write_csv(out / "compile.csv", rows)
    summary = []
    for sleep in sleeps:
        base = None
        for label, _ in sets:
            mine = [x for x in rows if x["options"] == label and x["sleep"] == sleep]
            row = dict(sleep=sleep, options=label, compile_s=statistics.median(x["compile_s"] for x in mine),
                       front_s=statistics.median(x["front_s"] for x in mine),
                       run_s=statistics.median(x["run_s"] for x in mine),
                       same_bits="yes" if all(x["same_bits"] for x in mine) else "no")
            base = base or row
            row["compile_ratio"], row["run_ratio"] = row["compile_s"] / base["compile_s"], row["run_s"] / base["run_s"]
            summary.append(row)
    cols = [("sleep", "sleeping", "s"), ("options", "ti.init options", "s"),
            ("compile_s", "compile s (median)", ".3g"),
            ("compile_ratio", "compile / default", ".2f"), ("front_s", "of it front end s", ".3g"),
            ("run_s", f"{args.steps} steps s (median)", ".3g"),
            ("run_ratio", "run / default", ".2f"), ("same_bits", "same bits", "s")]
    common.print_table(summary, cols, title=f"{args.n} spheres, {args.rounds} rounds")
    if args.record:
        body = (f"{args.n} spheres, {args.rounds} alternating rounds, each option set in a fresh process with "
                "the offline cache off.\n\n" + common.markdown_table(summary, cols))
        common.update_results(NAME, "Compile options", body, common.machine_info(),
                              common.command_line(NAME, argv or []), args.results)
    return 0
