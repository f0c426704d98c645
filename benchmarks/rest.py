"""``python -m benchmarks rest``: what a resting (sleeping) particle costs against an awake one.

The settled bed of ``--n`` spheres (``benchmarks/peers/bed_scene.py``; Table 1 powder, EPSD rolling, vdW
cohesion x ``--vdw-scale`` as in the spreading case) runs in three arms, each ``--steps`` timed steps after a
warm-up, in alternating ``--rounds``:

* ``off``: sleeping compiled out;
* ``awake``: sleeping compiled in, nobody sleeps (a sleep speed of 1e-12 m/s): what the sleep checks
  cost the awake (the awake counts of the cells change only when a particle falls asleep or wakes);
* ``asleep``: every sphere asleep (a sleep speed of 5 cm/s for 50 steps puts the resting bed to sleep in
  the warm-up; nothing moves, so no list is rebuilt). A sleeper whose neighbourhood is at rest skips its
  list row and walls and is not integrated: what remains is its sleep checks and a look at three cell counts.

Reported: ns per particle-step (median over rounds) and the ratios asleep / awake (target <= 0.1) and
awake / off. ``--serial``: one thread (``cpu_serial``); otherwise the CPU team on every thread.

``--spread-checkpoint RUN``: instead of the bed, the state in the checkpoint of a ``taichi-dem spread`` run
folder RUN (say, mid-pass), ``--steps`` steps from it in two arms: ``on`` (sleeping as the run has it)
and ``off`` (``sleep_speed_mm_s = 0``); reported are particle-steps/s, spheres asleep and list rebuilds.
"""
from __future__ import annotations

import argparse
import os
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
    p.add_argument("--settle-scale", type=float, default=1.0, help="settling scale (< 1: a quick, test-only bed)")
    p.add_argument("--spread-checkpoint", default=None, metavar="RUN",
                   help="time sleeping on and off from the checkpoint of this spreading run folder instead")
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


def time_spread_arm(arm: str, run_dir: str, steps: int) -> dict:
    """``steps`` steps of a spreading run from its checkpoint, sleeping on (as configured) or off."""
    from taichi_dem import io
    from taichi_dem.scenes import spread_run
    from taichi_dem.scenes.spreading import Layout, SpreadConfig

    cfg = spread_run.load_config(os.path.join(run_dir, "config.toml"))
    if arm == "off":
        cfg["sleep_speed_mm_s"] = 0.0
    c = SpreadConfig(**cfg)
    ck = io.load_npz(os.path.join(run_dir, "checkpoint.npz"))
    sim, roller, _ = spread_run.make_sim(c, Layout.of(c), ck["meta"]["layer"], ck, 0.0, failure_dir=run_dir)
    spread_run._set_roller(sim, roller, ck["roller"])
    sim.restore(ck)
    sim.run(steps=200)  # compile and warm up
    r0 = sim.n_rebuilds
    t0 = time.perf_counter()
    sim.run(steps=steps)
    wall = time.perf_counter() - t0
    row = dict(arm=arm, n=sim.n_particles, mps=sim.n_particles * steps / wall / 1e6, asleep=sim.n_asleep(),
               rebuilds=sim.n_rebuilds - r0)
    sim.close()
    return row


def run_spread_arms(args, argv) -> int:
    common.init_taichi("cpu")
    rows = []
    for r in range(args.rounds):
        for arm in ("on", "off"):
            row = dict(round=r + 1, **time_spread_arm(arm, args.spread_checkpoint, args.steps))
            rows.append(row)
            print(f"round {r + 1}: sleeping {arm:3s} {row['mps']:.2f} M particle-steps/s ({row['asleep']} of "
                  f"{row['n']} asleep, {row['rebuilds']} rebuilds)", flush=True)
    common.write_csv(common.out_dir(args.out) / "rest_spread.csv", rows)
    med = {a: statistics.median(x["mps"] for x in rows if x["arm"] == a) for a in ("on", "off")}
    print(f"median: on {med['on']:.2f}, off {med['off']:.2f} M particle-steps/s, on / off {med['on'] / med['off']:.3f}")
    return 0


def run(args, argv=None) -> int:
    from benchmarks import bed

    if args.spread_checkpoint:
        return run_spread_arms(args, argv)
    common.init_taichi("cpu")
    out = common.out_dir(args.out)
    positions, by = bed.settled_bed(args.n, out=out, scale=args.settle_scale)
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
