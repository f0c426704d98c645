"""``python -m benchmarks paper-scale``: one pass of the default spreading case at the paper's particle count.

The default spreading case with one layer (``--set`` overrides any SpreadConfig field), its periodic width
widened so that the supply holds ``--particles`` spheres (Table 1: 215 000), run end to end: the supply
thrown down and settled, the pass, the indices. Reported: the wall time of each phase and in all, peak
resident memory, the share of spheres asleep over the pass (mean of its chunks) and at its end, the pass's
particle-steps/s, and the indices. ``before_pass_s`` is the wall time to the pass's first chunk (compiling,
the supply thrown down and settled).

``--budget-s S`` stops the run after S s of wall time (its checkpoint is written: ``taichi-dem spread
--resume OUT/run`` continues it) and reports what was reached: the phase, the pass fraction done, the rates
so far and, within the pass, the projected pass time. ``--dry-run`` prints the case's size only.
"""
from __future__ import annotations

import argparse
import json
import math
import resource
import signal
import time

from benchmarks import common

NAME = "paper-scale"
PAPER_PARTICLES = 215_000  # Table 1


def add_arguments(p: argparse.ArgumentParser):
    p.add_argument("--particles", type=int, default=PAPER_PARTICLES, help="spheres in the supply (Table 1: 215000)")
    p.add_argument("--set", default="", help="SpreadConfig overrides, key=value,... (layers=1 unless given)")
    p.add_argument("--budget-s", type=float, default=0.0, help="stop after this many seconds of wall time (0: none)")
    p.add_argument("--out", default=None)
    p.add_argument("--dry-run", action="store_true", help="print the case's size only")
    p.add_argument("--record", action="store_true", help="write the section of RESULTS.md")
    p.add_argument("--results", default=None)


def sized_config(particles: int, overrides: dict):
    """The SpreadConfig whose supply holds about ``particles`` spheres: the width scaled (the count goes with
    it), everything else from ``overrides`` and the defaults."""
    from taichi_dem.scenes.spread_run import supply_count
    from taichi_dem.scenes.spreading import Layout, SpreadConfig

    if particles < 10:
        raise common.ArgumentError(f"--particles must be >= 10, got {particles}")
    base = dict(dict(layers=1), **overrides)
    c0 = SpreadConfig.from_dict(base)
    lay0 = Layout.of(c0)
    n0 = supply_count(c0, lay0)
    width_mm = lay0.width * 1e3 * particles / n0
    c = SpreadConfig.from_dict(dict(base, width_mm=width_mm))
    return c, supply_count(c, Layout.of(c))


def peak_rss_gib() -> float:
    """Peak resident memory of this process (Linux: ru_maxrss in KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20


class _Budget(KeyboardInterrupt):
    """The wall-time budget ran out (taken as Ctrl-C: the run writes its checkpoint)."""


def run(args, argv=None) -> int:
    from benchmarks.sleep import parse_overrides

    c, n = sized_config(args.particles, parse_overrides(args.set))
    print(f"paper-scale: supply of about {n} spheres, width {c.width_mm:.3f} mm, {c.layers} layer(s), "
          f"D50 {c.d50_um:g} µm, roller {c.roller_diameter_mm:g} mm at {c.vs_mm_s:g} mm/s", flush=True)
    if args.dry_run:
        return 0
    from taichi_dem.scenes.spread_run import run_spread
    from taichi_dem.scenes.spreading import Layout

    out = common.out_dir(args.out)
    x_end = Layout.of(c).x_end
    chunks = []  # per pass chunk: (wall s since the start, step, asleep fraction, pass fraction, spheres)
    t0 = time.perf_counter()

    def on_chunk(sim, roller, k):
        x0 = roller.start_x
        frac = (roller.axis_x(sim.time) - x0) / max(x_end - x0, 1e-30)
        chunks.append((time.perf_counter() - t0, sim.step, sim.n_asleep() / max(sim.n_particles, 1), frac,
                       sim.n_particles))

    if args.budget_s > 0:
        def _stop(signum, frame):
            raise _Budget(f"wall-time budget of {args.budget_s:g} s")

        signal.signal(signal.SIGALRM, _stop)
        signal.setitimer(signal.ITIMER_REAL, args.budget_s)
    metrics, stopped = None, False
    try:
        metrics = run_spread(c, str(out / "run"), progress=True, on_chunk=on_chunk)
    except _Budget:
        stopped = True
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
    wall = time.perf_counter() - t0
    row = dict(particles=n, width_mm=c.width_mm, layers=c.layers, finished=not stopped, wall_s=wall,
               peak_rss_gib=peak_rss_gib(), pass_chunks=len(chunks))
    if chunks:
        (w0, s0, _, f0, _), (w1, s1, a1, f1, n1) = chunks[0], chunks[-1]
        row.update(before_pass_s=w0, pass_fraction=f1, asleep_mean=sum(x[2] for x in chunks) / len(chunks),
                   asleep_end=a1)
        if s1 > s0 and w1 > w0:
            row.update(pass_mps=n1 * (s1 - s0) / (w1 - w0) / 1e6,
                       pass_projected_s=(w1 - w0) / max(f1 - f0, 1e-9) if f1 > f0 else math.nan)
    if metrics is not None:
        row.update({k: metrics[k] for k in ("bulk_density_kg_m3", "apparent_density_kg_m3", "density_std_kg_m3",
                                            "roughness_um", "coverage", "supply_left_fraction", "n_particles",
                                            "pass_wall_time_s", "particle_steps_per_s")})
        row["pass_projected_s"] = metrics["pass_wall_time_s"]
    common.write_csv(out / "paper_scale.csv", [row])
    (out / "paper_scale.json").write_text(json.dumps(row, indent=2))
    state = "finished" if metrics is not None else ("stopped at the budget" if stopped else "failed")
    print(f"paper-scale: {state} after {common.hms(wall)}; peak memory {row['peak_rss_gib']:.2f} GiB", flush=True)
    for k, v in row.items():
        print(f"  {k}: {common.fmt(v)}")
    if args.record:
        cols = [(k, k, ".4g") for k in row]
        body = (f"One pass of the default spreading case ({c.layers} layer) widened to a supply of {n} spheres; "
                f"{state}.\n\n" + common.markdown_table([row], cols))
        common.update_results(NAME, "The paper's particle count", body, common.machine_info(),
                              common.command_line(NAME, argv or []), args.results)
    return 0 if (metrics is not None or stopped) else 1
