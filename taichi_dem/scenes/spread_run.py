"""Drive one spreading case: settle (or load the cached supply), roller pass, outputs.

Writes into the output folder: ``config.toml`` (resolved), ``metrics.json``, ParaView frames
(``frames/particles_XXXX.vtp`` + ``particles.pvd``, ``frames/roller_XXXX.vtp`` + ``roller.pvd``),
``roller.csv`` (roller axis position per frame), PNG figures (side view, surface profile, density
map) and ``checkpoint.npz`` (atomic; every ``checkpoint_interval`` steps and on Ctrl-C). A run
with a checkpoint is continued by :func:`run_spread` with ``resume=True``: chunk boundaries are
at absolute step multiples, so a resumed run reproduces the uninterrupted one bit for bit.
"""
from __future__ import annotations

import json
import os
import sys
import time

import numpy as np

from .spreading import SpreadConfig, build, measure, pass_steps, start_pass, supply_key

CHUNK = 2000


def _init_taichi(arch):
    import taichi as ti

    ti.init(arch=ti.gpu if arch == "gpu" else ti.cpu, default_fp=ti.f64, log_level=ti.WARN)


def _save_config(c: SpreadConfig, path):
    import tomli_w

    d = {k: v for k, v in c.to_dict().items() if v is not None}
    with open(path + ".tmp", "wb") as f:
        tomli_w.dump({"spread": d}, f)
    os.replace(path + ".tmp", path)


def load_config(path) -> dict:
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib
    with open(path, "rb") as f:
        d = tomllib.load(f)
    return d.get("spread", d)


class _Progress:
    """rich progress bar on a terminal, plain periodic lines otherwise."""

    def __init__(self, total, enabled=True):
        self.total, self.enabled = total, enabled
        self.tty = sys.stdout.isatty()
        self.t0 = time.perf_counter()
        self.last_line = -1
        self.bar = None
        if enabled and self.tty:
            from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

            self.bar = Progress(TextColumn("{task.description}"), BarColumn(),
                                TextColumn("{task.fields[info]}"), TimeRemainingColumn())
            self.bar.start()
            self.task = self.bar.add_task("roller pass", total=total, info="")

    def update(self, done, sim, roller_x, pps):
        if not self.enabled:
            return
        info = f"t={sim.time * 1e3:.2f} ms  roller x={roller_x * 1e3:.2f} mm  {pps / 1e6:.2f} M p-steps/s"
        if self.bar is not None:
            self.bar.update(self.task, completed=done, info=info)
        else:
            tenth = int(10 * done / max(self.total, 1))
            if tenth != self.last_line:
                self.last_line = tenth
                el = time.perf_counter() - self.t0
                eta = el / max(done, 1) * (self.total - done)
                print(f"  pass {100 * done / max(self.total, 1):5.1f}%  {info}  ETA {eta:.0f} s", flush=True)

    def close(self):
        if self.bar is not None:
            self.bar.stop()


def _roller_state(roller):
    return np.array([roller.start_x, roller.start_time, roller.translational_velocity,
                     roller.surface_velocity_ratio])


def _set_roller(roller, arr):
    roller.start_x, roller.start_time, roller.translational_velocity, roller.surface_velocity_ratio = (
        float(v) for v in arr)


def shift_highest_particle(sim, dx: float):
    """Chaos test: move the highest particle by ``dx`` (m) along x, everything else unchanged."""
    ck = sim.checkpoint()
    k = int(np.argmax(ck["position"][:, 2]))
    ck["position"] = ck["position"].copy()
    ck["position"][k, 0] += dx
    sim.restore(ck)


def run_spread(c: SpreadConfig, out: str, resume: bool = False, progress: bool = True,
               init_taichi: bool = True) -> dict:
    from .. import io

    c.validate()
    os.makedirs(os.path.join(out, "frames"), exist_ok=True)
    ck_path = os.path.join(out, "checkpoint.npz")
    if init_taichi:
        _init_taichi(c.arch)
    _save_config(c, os.path.join(out, "config.toml"))
    wall0 = time.perf_counter()
    sim, roller, lay = build(c, failure_dir=out)
    pvd = io.PVDWriter(os.path.join(out, "particles.pvd"), append=resume)
    pvd_roller = io.PVDWriter(os.path.join(out, "roller.pvd"), append=resume)
    state = dict(phase="settle", pass_start_step=0, frame=0, pass_wall=0.0)
    if resume and os.path.exists(ck_path):
        ck = io.load_npz(ck_path)
        _set_roller(roller, ck["roller"])
        sim.restore(ck)
        state = ck["meta"]
        pvd.truncate(sim.time)
        pvd_roller.truncate(sim.time)
    else:
        cache = os.path.join(c.cache_dir, supply_key(c) + ".npz")
        if os.path.exists(cache):
            sim.restore(io.load_npz(cache))
            state["phase"] = "pass"
        elif c.settle_steps == 0:
            state["phase"] = "pass"

    def checkpoint():
        ck = sim.checkpoint()
        ck["roller"] = _roller_state(roller)
        io.save_npz_atomic(ck_path, meta=dict(state), **ck)

    def frame():
        k = state["frame"]
        s = sim.state()
        name = f"frames/particles_{k:04d}.vtp"
        io.write_vtp(os.path.join(out, name), s["position"], s["radius"], velocity=s["velocity"],
                     material=s["material"], diameter=2 * s["radius"])
        pvd.add(sim.time, name)
        rname = f"frames/roller_{k:04d}.vtp"
        io.write_roller_vtp(os.path.join(out, rname), roller.axis_x(sim.time), roller.axis_z,
                            roller.radius, 0.0, lay.width)
        pvd_roller.add(sim.time, rname)
        rows = state.setdefault("roller_rows", [])
        rows.append([k, sim.time, roller.axis_x(sim.time), roller.axis_z])
        io.write_text_atomic(os.path.join(out, "roller.csv"), "frame,time_s,axis_x_m,axis_z_m\n" + "".join(
            f"{int(r[0])},{r[1]:.9e},{r[2]:.9e},{r[3]:.9e}\n" for r in rows))
        state["frame"] = k + 1

    try:
        if state["phase"] == "settle":
            while sim.step < c.settle_steps:
                sim.run(steps=min(CHUNK - sim.step % CHUNK, c.settle_steps - sim.step))
            sim.restore(sim.checkpoint())  # identical state, as a cache reload would give
            os.makedirs(c.cache_dir, exist_ok=True)
            io.save_npz_atomic(os.path.join(c.cache_dir, supply_key(c) + ".npz"), **sim.checkpoint())
            state["phase"] = "pass"
        if state["phase"] == "pass" and state["pass_start_step"] == 0:
            start_pass(sim, roller, c, lay)
            if c.chaos_shift_nm:
                shift_highest_particle(sim, c.chaos_shift_nm * 1e-9)
            state["pass_start_step"] = sim.step
            if c.frames:
                frame()
        total = pass_steps(sim, roller, c, lay)
        end = state["pass_start_step"] + total
        every = max(CHUNK, (total // max(c.frames, 1)) // CHUNK * CHUNK) if c.frames else None
        bar = _Progress(total, progress)
        t_pass = time.perf_counter()
        steps_here = 0
        while sim.step < end:
            n = min(CHUNK - sim.step % CHUNK, end - sim.step)
            sim.run(steps=n)
            steps_here += n
            done = sim.step - state["pass_start_step"]
            pps = sim.n_particles * steps_here / max(time.perf_counter() - t_pass, 1e-9)
            bar.update(done, sim, roller.axis_x(sim.time), pps)
            if every and done % every == 0 and sim.step < end:
                frame()
            if c.checkpoint_interval and done % c.checkpoint_interval == 0:
                state["pass_wall"] += time.perf_counter() - t_pass
                t_pass = time.perf_counter()
                steps_here = 0
                checkpoint()
        bar.close()
        state["pass_wall"] += time.perf_counter() - t_pass
        if c.frames:
            frame()
    except KeyboardInterrupt:
        checkpoint()
        print(f"interrupted: checkpoint written to {ck_path}; continue with --resume {out}", file=sys.stderr)
        raise
    m = measure(sim, lay)
    steps = sim.step - state["pass_start_step"]
    m.update(n_particles=sim.n_particles, steps=steps, simulated_time_s=steps * sim.dt,
             wall_time_s=time.perf_counter() - wall0, pass_wall_time_s=state["pass_wall"],
             particle_steps_per_s=sim.n_particles * steps / max(state["pass_wall"], 1e-9),
             dt_s=sim.dt, gap_um=c.gap_um, layer_thickness_note="layer thickness = roller gap "
             f"{c.gap_um:g} µm (not stated in the paper; our default 200 µm)")
    with open(os.path.join(out, "metrics.json.tmp"), "w") as f:
        json.dump(m, f, indent=2)
    os.replace(os.path.join(out, "metrics.json.tmp"), os.path.join(out, "metrics.json"))
    checkpoint()
    from .plots import spread_figures

    spread_figures(sim, roller, lay, out)
    return m


def run_spread_case(params: dict, out_dir: str) -> dict:
    """The study layer's simulate function: paper-unit params -> metrics dict (see metrics.json)."""
    c = SpreadConfig.from_dict(dict(params))
    return run_spread(c, out_dir, resume=True, progress=False)
