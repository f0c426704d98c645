"""``python -m benchmarks rest``: what a resting (sleeping) particle costs against an awake one.

The settled bed of ``--n`` spheres (``benchmarks/peers/bed_scene.py``; Table 1 powder, EPSD rolling, vdW
cohesion x ``--vdw-scale`` as in the spreading case) runs in three arms, each ``--steps`` timed steps after a
warm-up, in alternating ``--rounds``:

* ``off``: sleeping compiled out;
* ``awake``: sleeping compiled in, nobody sleeps (a sleep speed of 1e-12 m/s): the bookkeeping's cost
  to awake particles (each stamps its cells, :meth:`NeighborList.stamp`);
* ``asleep``: every sphere asleep (a sleep speed of 5 cm/s for 50 steps puts the resting bed to sleep in
  the warm-up; nothing moves, so no list is rebuilt). A sleeper whose neighbourhood is at rest skips its
  list row and walls and is not integrated: what remains is its sleep checks and a look at three cell stamps.

Reported: ns per particle-step (median over rounds) and the ratios asleep / awake (target <= 0.1) and
awake / off. ``--serial``: one thread (``cpu_serial``); otherwise the CPU team on every thread.
"""
from __future__ import annotations

import argparse
import statistics
import time

from benchmarks import common

NAME = "rest"
ARMS = ("off", "awake", "asleep")


def add_arguments(p: argparse.ArgumentParser):
    p.add_argument("--n", type=int, default=10000, help="spheres of the settled bed")
    p.add_argument("--steps", type=int, default=2000, help="timed steps per arm and round")
    p.add_argument("--rounds", type=int, default=3, help="alternating rounds of the three arms")
    p.add_argument("--vdw-scale", type=float, default=0.007, help="vdW (Hamaker) scale, as the spreading case")
    p.add_argument("--serial", action="store_true", help="one thread (cpu_serial) instead of the CPU team")
    p.add_argument("--scale", type=float, default=1.0, help="settling scale of the bed (< 1: a quick, test-only bed)")
    p.add_argument("--out", default=None)
    p.add_argument("--record", action="store_true", help="write the section of RESULTS.md")
    p.add_argument("--results", default=None)


def arm_simulation(arm: str, positions, vdw_scale: float, serial: bool):
    from benchmarks import bed
    from taichi_dem.simulation import Sleep

    sim = bed.simulation(positions, vdw=True, vdw_scale=vdw_scale, serial=serial)
    if arm == "awake":
        sim.sleep = Sleep(speed=1e-12, steps=10**9)
    elif arm == "asleep":
        sim.sleep = Sleep(speed=5e-2, steps=50)
    return sim


def time_arm(arm: str, positions, args) -> dict:
    import warnings

    sim = arm_simulation(arm, positions, args.vdw_scale, args.serial)
    with warnings.catch_warnings():  # 5 cm/s for 50 steps: the free-fall warning, meant for real runs
        warnings.simplefilter("ignore", RuntimeWarning)
        sim.run(steps=300)
    asleep = sim.n_asleep()
    if arm == "asleep" and asleep != sim.n_particles:
        raise RuntimeError(f"rest: only {asleep} of {sim.n_particles} spheres fell asleep in the warm-up")
    t0 = time.perf_counter()
    sim.run(steps=args.steps)
    wall = time.perf_counter() - t0
    row = dict(arm=arm, ns=wall / args.steps / sim.n_particles * 1e9, asleep=sim.n_asleep(), rebuilds=sim.n_rebuilds)
    sim.close()
    return row


def run(args, argv=None) -> int:
    from benchmarks import bed

    common.init_taichi("cpu")
    out = common.out_dir(args.out)
    positions, by = bed.settled_bed(args.n, out=out, scale=args.scale)
    rows = []
    for r in range(args.rounds):
        for arm in ARMS:
            row = dict(round=r + 1, **time_arm(arm, positions, args))
            rows.append(row)
            print(f"round {r + 1}: {arm:6s} {row['ns']:.1f} ns/particle-step ({row['asleep']} asleep)", flush=True)
    common.write_csv(out / "rest.csv", rows)
    med = {a: statistics.median(x["ns"] for x in rows if x["arm"] == a) for a in ARMS}
    summary = [dict(arm=a, ns=med[a], vs_awake=med[a] / med["awake"], vs_off=med[a] / med["off"]) for a in ARMS]
    cols = [("arm", "arm", "s"), ("ns", "ns / particle-step (median)", ".1f"),
            ("vs_awake", "/ awake", ".3f"), ("vs_off", "/ off", ".3f")]
    threads = "one thread" if args.serial else "CPU team"
    common.print_table(summary, cols, title=f"settled bed of {args.n}, {threads}, {args.rounds} rounds")
    if args.record:
        body = (f"Settled bed of {args.n} spheres ({by}), vdW x {args.vdw_scale}, {threads}, {args.steps} steps "
                f"per arm, median of {args.rounds} alternating rounds.\n\n" + common.markdown_table(summary, cols))
        common.update_results(NAME + ("-serial" if args.serial else ""), f"Resting particles ({threads})", body,
                              common.machine_info(), common.command_line(NAME, argv or []), args.results)
    return 0
