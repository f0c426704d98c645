"""Device state and the per-step kernels (one phase each): integrate, contact forces, history remap.

State (structure of arrays, one field per attribute) is kept apart from parameters (the
per-material-pair table, precomputed on the host by :meth:`ContactModel.pair_table`).

Precision: positions are always float64 (a 20 mm coordinate in float32 has a ~1 nm step while
overlaps are 5–200 nm); ``real`` (float32 or float64, the ``precision`` option) is used for
velocities, forces, torques, radii, masses and contact history. Relative positions are formed
in float64 and then cast, so float32 loses nothing on position resolution. Constants in the
force arithmetic are written ``typed(c, x)`` (:func:`taichi_dem.forces.typed`), so a float32
contact is computed in float32 under ``ti.init(default_fp=ti.f64)`` too (a bare literal has
default_fp's type and promoted it: f32 ran 15-18 % slower than f64 before).

Integration: velocity Verlet in its kick-drift (leapfrog) form. After a force evaluation at t
the velocity is kicked by a full dt (a half dt on the very first step) and the position
drifted; forces are then evaluated once, so the contact history is advanced exactly once per
step with the half-step velocity, i.e. by the displacement the positions really made (the
"synchronised" scheme of LAMMPS); the normal dashpot uses the predicted full-step velocity
``vp``. The device always holds half-step velocities: ``Simulation.state()`` adds the closing
half kick on the host, so splitting a run into pieces never changes the trajectory.

Pair lists (``Simulation(pair_list=...)``):

* "full" (gather): each particle sums its own contacts from a full Verlet list, without float
  atomics. Both sides of a pair evaluate the same expressions on exactly negated inputs, so the
  pair forces cancel bit for bit (momentum is conserved to round-off) and a run is reproducible
  on any backend.
* "half": each pair once (in one of its two rows), both particles updated with float atomics;
  the sums are order-dependent on a GPU.
* "colored": each pair once, without atomics: the particles are grouped in slabs one list range
  thick, so a particle's partners are in its own or the two adjacent slabs. Each pair is in the
  row of the particle that comes first in the slab order, cyclically across a periodic seam
  (:meth:`NeighborList.owns`), so a row reaches only its own slab and the next. What the rows of
  a slab add to a particle goes to one of two partial sums of that particle (from its own slab,
  from the slab before; :meth:`Engine.push`), each written by one slab only and in row order,
  and :meth:`Engine.finish_forces` adds the two in a fixed order. So any number of slabs may run
  at once, in any order, and the sums are the same bits on any number of threads;
  meant for CPUs (a GPU wants more parallelism than slabs give). The default on a CPU. (The
  name is from its first version, which ran the slabs in three colours, one colour pass after
  another: three passes over the data per step. On one thread that took 133-170 ns per
  particle-step on the 200k bed against 116 ns now; on the 1M bed, whose slabs outgrow a core's
  L2, the three passes were faster: benchmarks/RESULTS.md, session 5.)

CPU paths: a parallel loop costs ~0.1 ms to start (the thread pool's workers are woken). So on a
CPU the parallel path is a *team* (:meth:`Engine.run_team`): one launch runs up to MAX_FUSED
whole steps on all Taichi threads, which stay in the kernel and meet at spin barriers between
the phases (~1 µs each); each worker keeps the same particles in every phase and step, so
their data stay in its cache. With the coloured list a worker walks its run of slabs once per
step and settles (sums and drifts) each slab right after its own rows have run (the slab
before's ran just before), while it is still in the cache; only the first slab of each run,
which the previous worker's rows reach, waits for the next barrier. Long slabs
(a 1M bed's hold 3300 spheres, 2.5 MB) are walked strip by strip, tiles of >= 100 cells, and
settled tile by tile, so a few tiles' data are in L2 at a time (:meth:`Engine.slab_pass`). A small
scene runs the same steps on one thread (:meth:`Engine.run_serial`); :class:`PathChooser`
times the two and keeps the faster. All paths give the same bits.

Memory order: at every list build the slots are renumbered in cell order (the coloured list:
slab by slab), so that the rows walked one after another and a particle's partners lie close in
memory (:meth:`Engine.reorder`; ``order[slot]`` is the Simulation's index, which is what every
host-side array uses). On the settled 10k bed this made a step 14 % (one thread) and 10 % (two)
faster. In the half lists a pair may change rows between builds (its owner may become the other
particle); :meth:`Engine.remap_history` looks in both rows.
"""

import numpy as np
import taichi as ti

from .contact import CONSTANT_TORQUE, EPSD
from .forces import typed
from .forces.cohesion import coulomb_force, image_force, vdw_force
from .forces.hertz_mindlin import mindlin_tangential, normal_force
from .forces.rolling import constant_torque, epsd_torque, rolling_part
from .neighbor import NeighborList
from .walls import wall_geometry

REBUILD, NAN, LEFT_DOMAIN = 1, 2, 4
SPREAD = 1024  # loop iterations per slab in the coloured force loop (see compute_forces)
SERIAL_BELOW = 2048  # fewer particles (capacity): always one thread on a CPU (see PathChooser) ...
SERIAL_BELOW_TEAM = 512  # ... or this many, where the parallel path is a CPU team (no launch per step)
ROLL_INERTIA = 1.4  # (I + m r²) / (m r²) of a solid sphere (I = 2/5 m r²): rolling about the contact
MAX_FUSED = 1000  # most steps per run_serial/run_team launch (keeps Ctrl-C and progress responsive)
TEAM_STRIDE = 1024  # loop iterations between two team workers (Taichi's CPU blocks are <= 1024)
TEAM_SPIN_LIMIT = 2_000_000_000  # spins (~10 s) before a team barrier gives up (TEAM_FAILED)
TEAM_FAILED = -1  # run_team's result when a barrier timed out


class TeamTimeout(RuntimeError):
    """A CPU team worker never reached a barrier (fewer pool threads than workers)."""


def slot_major(fld, cap: int, k: int):
    """Place a (cap, k) field of list rows slot by slot in memory ([k][cap], indexed [i, k]):
    rows are walked in slot order, so slot k of consecutive particles shares cache lines and
    pages, where a particle-major row would touch a new page every few particles."""
    ti.root.dense(ti.j, k).dense(ti.i, cap).place(fld)
    return fld


def team_threads() -> int:
    """Workers of a CPU team: one per thread of Taichi's pool (``cpu_max_num_threads``)."""
    return int(ti.lang.impl.current_cfg().cpu_max_num_threads)


@ti.func
def not_finite(x):
    """True if any component of the float64 vector x is NaN or ±inf (bit test: immune to fast_math)."""
    bad = False
    for a in ti.static(range(3)):
        bits = ti.bit_cast(x[a], ti.u64)
        if (bits & ti.u64(0x7FF0000000000000)) == ti.u64(0x7FF0000000000000):
            bad = True
    return bad


class PathChooser:
    """Picks the faster of the two CPU paths, one thread with many steps per launch or the
    parallel kernels, by timing both; their results are the same bits, so this decides speed
    only. ``fixed``: True or False to skip the timing. Otherwise it times PROBE steps of each
    path, keeps the faster for HOLD steps, then times the other again (scenes change as they run:
    a spreading heap moves, a bed settles); sooner, if even the fastest chunk of the hold so far
    is slower than the other path's last probe (a probe misread by a busy machine; a hold runs
    in launches of PROBE steps, so this is seen within PROBE steps). A parallel loop costs
    ~0.1 ms to start on the CPU, so with one launch per loop one thread wins below a few
    thousand particles (SERIAL_BELOW); the CPU team pays no launch per step and is timed from
    SERIAL_BELOW_TEAM particles (the default spreading case, 872 particles, runs 25 % faster for
    it). On a GPU the parallel path always runs."""

    PROBE, HOLD = 200, 20000  # at most; ~2e6 particle-steps per probe for large scenes
    CHUNKS = 8  # a probe is timed in this many chunks; the fastest one counts (4 were not enough)

    def __init__(self, fixed=None, n=0):
        self.fixed = fixed
        if n > 0:  # a probe of the slower path costs ~1 % of the steps, whatever the size
            self.PROBE = max(20, min(self.PROBE, 2_000_000 // n))
            self.HOLD = 100 * self.PROBE
        self.cost = {True: None, False: None}  # seconds per step of each path, last measured
        self.current, self.phase, self.left = True, "probe", self.PROBE
        self._steps, self._secs = 0, 0.0
        self._chunks = []  # seconds per step of the finished chunks of this probe or hold
        self._warm = {True: False, False: False}

    @property
    def chunk(self) -> int:
        """Steps per timed chunk: a probe's time is the fastest of its CHUNKS chunks, so one
        interruption (another process, a page fault storm, a list rebuild that compiles) does
        not decide the path; a hold is timed in chunks of the same size or longer."""
        return max(1, -(-self.PROBE // self.CHUNKS))

    @property
    def serial(self) -> bool:
        return self.fixed if self.fixed is not None else self.current

    def budget(self) -> int:
        """Steps until the next decision (a cap on the next chunk); 1 for a path's first, untimed launch."""
        if self.fixed is not None:
            return 1 << 30
        if not self._warm[self.current]:
            return 1
        return min(self.left, self.chunk if self.phase == "probe" else self.PROBE)

    @property
    def decided(self) -> bool:
        """A path is held and at least one chunk of the hold ran without undoing the choice."""
        return self.fixed is not None or (self.phase == "hold" and len(self._chunks) > 0)

    def record(self, steps: int, secs: float):
        if self.fixed is not None or steps <= 0:
            return
        if not self._warm[self.current]:  # a path's first launch compiles its kernels: not timed
            self._warm[self.current] = True
            return
        self._steps += steps
        self._secs += secs
        self.left -= steps
        if self._steps >= self.chunk or self.left <= 0:
            self._chunks.append(self._secs / self._steps)
            self._steps, self._secs = 0, 0.0
            other = self.cost[not self.current]
            if self.phase == "hold" and other is not None and min(self._chunks) > other:
                self.left = 0  # the held path runs slower than the other's last probe: time that again
        if self.left > 0:
            return
        self.cost[self.current] = min(self._chunks)
        self._chunks = []
        other = not self.current
        if self.phase == "probe" and self.cost[other] is not None:
            self.current = min(self.cost, key=self.cost.get)
            self.phase, self.left = "hold", self.HOLD
        else:  # first probe of the other path, or a hold ended: time the other path again
            self.current, self.phase, self.left = other, "probe", self.PROBE


@ti.data_oriented
class Engine:
    def __init__(self, capacity, n_materials, pair_table, model, domain, walls, wall_packed,
                 real, gravity, skin, max_neighbors, cell_size, vdw_cutoff=0.0, coulomb_cutoff=0.0,
                 max_far_neighbors=0, sleep=None, half_list=False, colored=False, cpu_serial=None,
                 cpu_team=True, reorder=True, particle_material=-1):
        """``vdw_cutoff`` > 0 compiles the van der Waals term in, ``coulomb_cutoff`` > 0 the charges
        (and the image charges on conducting walls); 0 leaves them out of the kernels.
        ``sleep``: None, or a :class:`~taichi_dem.simulation.Sleep` (compiled in only then).
        ``cpu_serial``: True/False fixes the CPU path, None lets :class:`PathChooser` time both.
        ``cpu_team``: on a CPU with several Taichi threads, run the parallel path as a team
        (:meth:`run_team`); False: one launch per loop, as on a GPU. ``reorder``: renumber the
        slots in cell order at every list build (:meth:`reorder`; not with charges).
        ``particle_material`` >= 0: every particle has that material id (a new engine is built
        when particles are added), so the contact kernels read their pair parameters at a
        fixed place instead of looking up each partner's material."""
        self.capacity = int(capacity)
        self.real = real
        self.model = model
        self.lo = domain.lo
        self.hi = domain.hi
        self.L = domain.size
        self.periodic = domain.periodic
        self.gravity = tuple(float(g) for g in gravity)
        self.skin = float(skin)
        self.use_tangential = model.tangential != "none"
        self.rolling = model.rolling_id
        self.clamp = model.damping != "paper"
        self.eta_r = float(model.rolling_damping)
        self.vdw = vdw_cutoff > 0.0
        self.vdw_cutoff = float(vdw_cutoff)
        self.vdw_z0 = float(model.vdw_min_separation)
        self.vdw_scale = float(model.vdw_scale)
        self.coulomb = coulomb_cutoff > 0.0
        self.coulomb_cutoff = float(coulomb_cutoff)
        self.wall_kinds = tuple(w.kind for w in walls)
        self.wall_conducting = tuple(bool(getattr(w, "conducting", False)) for w in walls)
        # walls that may move (a roller, or a plane given a velocity) can wake sleeping particles
        self.wall_moving = tuple(w.kind != 0 or bool(np.any(np.asarray(getattr(w, "velocity", 0.0)) != 0))
                                 for w in walls)
        self.half = bool(half_list) or bool(colored)
        self.colored = bool(colored)
        self.sleep = sleep is not None
        if self.sleep:
            self.v_sleep = float(sleep.speed)
            self.calm_steps = int(sleep.steps)
            self.wake_distance = float(sleep.wake_distance)
        self.n_walls = len(walls)
        self.K = int(max_neighbors)
        nw = max(self.n_walls, 1)
        cap = self.capacity
        vec = lambda dt, shape: ti.Vector.field(3, dt, shape=shape)  # noqa: E731
        # -- particle state
        self.x = vec(ti.f64, cap)
        self.x_ref = vec(ti.f64, cap)
        self.v = vec(real, cap)
        self.vp = vec(real, cap)   # predicted full-step velocity, for the normal dashpot
        self.w = vec(real, cap)
        self.f = vec(real, cap)
        self.t = vec(real, cap)
        self.radius = ti.field(real, cap)
        self.mass = ti.field(real, cap)
        self.inv_inertia = ti.field(real, cap)
        self.mat = ti.field(ti.i32, cap)
        self.one_material = int(particle_material)
        if colored:  # partial sums of f and t from the slab before i's (the only other slab whose
            self.f_s = vec(real, cap)  # rows reach i); f and t take what i's own slab adds (see push)
            self.t_s = vec(real, cap)
        self._parts = (self.f_s, self.t_s) if colored else (self.f, self.t)  # what push writes
        if self.sleep:
            # 0 awake, 1 asleep, 2 wake requested (by a partner, in the force pass), 3 woken at
            # the last drift (full list: its row takes its partners' newer springs, handoff_springs)
            self.asleep = ti.field(ti.i32, cap)
            self.calm = ti.field(ti.i32, cap)
            self.slept_at = ti.field(ti.f64, cap)  # time of the last force pass before it slept
        if self.coulomb:
            self.charge = ti.field(real, cap)
        # -- contact history, aligned with the neighbour list rows; walls get their own slots
        self.xi = slot_major(ti.Vector.field(3, real), cap, self.K)
        self.xi_tmp = slot_major(ti.Vector.field(3, real), cap, self.K)
        self.xi_w = vec(real, (cap, nw))
        if self.rolling == EPSD:
            self.mr = slot_major(ti.Vector.field(3, real), cap, self.K)
            self.mr_tmp = slot_major(ti.Vector.field(3, real), cap, self.K)
            self.mr_w = vec(real, (cap, nw))
        # -- parameters: material-pair table, walls
        m = max(n_materials, 1)
        self.pair = {k: ti.field(real, (m, m)) for k in ("e_star", "kt_kn", "ct_cn", "damp", "mu", "mu_r",
                                                          "hamaker")}
        for k, fld in self.pair.items():
            fld.from_numpy(np.asarray(pair_table[k], dtype=np.float32 if real == ti.f32 else np.float64))
        self.w_origin = vec(ti.f64, nw)
        self.w_axis = vec(ti.f64, nw)
        self.w_vel = vec(ti.f64, nw)
        self.w_omega = vec(ti.f64, nw)
        self.w_radius = ti.field(ti.f64, nw)
        self.w_mat = ti.field(ti.i32, nw)
        for k, (wall, pk) in enumerate(zip(walls, wall_packed)):
            self.set_wall(k, pk, model.material_id(wall.material))
        self.bad_particle = ti.field(ti.i32, shape=())
        # -- memory order: slot -> Simulation index, and the scratch fields of a renumbering
        self.reorder_on = bool(reorder) and not self.coulomb
        self.order = ti.field(ti.i32, cap)
        if self.reorder_on:
            self.perm = ti.field(ti.i32, cap)
            self.inv = ti.field(ti.i32, cap)
            self.tmp_v = vec(ti.f64, cap)
            self.tmp_r = ti.field(ti.f64, cap)
            self.tmp_i = ti.field(ti.i32, cap)
            self.xi_w_tmp = vec(real, (cap, nw))
            if self.rolling == EPSD:
                self.mr_w_tmp = vec(real, (cap, nw))
            # (field, scratch) pairs that apply_perm carries over
            self._perm_state = ([(f, self.tmp_v) for f in (self.x, self.x_ref, self.v, self.vp, self.w,
                                                            self.f, self.t)]
                                + [(f, self.tmp_r) for f in (self.radius, self.mass, self.inv_inertia)]
                                + [(f, self.tmp_i) for f in [self.mat, self.order]
                                   + ([self.asleep, self.calm] if self.sleep else [])]
                                + ([(self.slept_at, self.tmp_r)] if self.sleep else []))
            epsd = self.rolling == EPSD
            self._perm_rows = [(self.xi, self.xi_tmp)] + ([(self.mr, self.mr_tmp)] if epsd else [])
            self._perm_walls = [(self.xi_w, self.xi_w_tmp)] + ([(self.mr_w, self.mr_w_tmp)] if epsd else [])
        cfg = ti.lang.impl.current_cfg()
        on_cpu = cfg.arch in (ti.x64, ti.arm64)
        self.team_size = team_threads() if on_cpu else 1
        self.team = bool(cpu_team) and self.team_size >= 2
        if not on_cpu:
            cpu_serial = False
        elif cfg.cpu_max_num_threads == 1 or self.capacity < (SERIAL_BELOW_TEAM if self.team
                                                               else SERIAL_BELOW):
            cpu_serial = True if cpu_serial is None else cpu_serial
        self.path = PathChooser(cpu_serial, self.capacity)
        if self.team:
            self.team_bar = ti.field(ti.i32, shape=())      # barrier arrivals (monotonic per launch)
            self.team_code = ti.field(ti.i32, shape=self.team_size)
            self.team_d2 = ti.field(ti.f64, shape=self.team_size)
            self.team_fail = ti.field(ti.i32, shape=())
            self.team_out = ti.field(ti.i32, shape=())
        self.nl = NeighborList(cap, self.K, domain.lo, domain.hi, domain.periodic, cell_size,
                               contact_extra=self.vdw_cutoff,
                               far_range=self.coulomb_cutoff + self.skin if self.coulomb else 0.0,
                               max_far=max_far_neighbors, half=self.half, colored=self.colored)

    def set_wall(self, k, pk, mat_id):
        self.w_origin[k] = pk["origin"]
        self.w_axis[k] = pk["axis"]
        self.w_vel[k] = pk["velocity"]
        self.w_omega[k] = pk["omega"]
        self.w_radius[k] = pk["radius"]
        self.w_mat[k] = mat_id

    # ------------------------------------------------------------------ integrate
    @ti.kernel
    def integrate(self, n: ti.i32, kick: ti.f64, dt: ti.f64, t: ti.f64) -> ti.i32:
        """Kick (v += kick·a), drift (x += dt·v), wrap periodic axes; returns REBUILD/NAN/LEFT bits."""
        self.bad_particle[None] = n
        code = 0
        max_d2 = 0.0
        for i in range(n):
            c, d2 = self.advance(i, kick, dt, t)
            if c != 0:
                ti.atomic_or(code, c)
            ti.atomic_max(max_d2, d2)
        if max_d2 > 0.25 * self.skin * self.skin:
            code |= REBUILD
        return code

    @ti.func
    def advance(self, i, kick, dt, t):
        """One particle's kick and drift (see :meth:`integrate`). Returns (NAN/LEFT bits, squared
        displacement since the last list build; 0 for a sleeper)."""
        g = ti.Vector(self.gravity, dt=self.real)
        k = ti.cast(kick, self.real)
        code = 0
        d2 = 0.0
        moving = True
        if ti.static(self.sleep):
            if self.asleep[i] == 3:  # woken at the last drift, its springs handed over since
                self.asleep[i] = 0
            if self.asleep[i] != 0 and self.wakes(i, t):
                self.asleep[i] = 2
            if self.asleep[i] == 2:  # woken: integrate from rest, springs as they are
                self.asleep[i] = 0
                if ti.static(not self.half):  # its own copies of the pair springs froze meanwhile
                    self.asleep[i] = 3
                self.calm[i] = 0
            if self.asleep[i] == 1:
                if ti.static(self.half):
                    self.f[i] = ti.Vector.zero(self.real, 3)
                    self.t[i] = ti.Vector.zero(self.real, 3)
                moving = False
        if moving:
            a = self.f[i] / self.mass[i] + g
            v = self.v[i] + k * a
            w = self.w[i] + k * self.inv_inertia[i] * self.t[i]
            if ti.static(self.half):  # the force pass accumulates into f: start from zero
                self.f[i] = ti.Vector.zero(self.real, 3)
                self.t[i] = ti.Vector.zero(self.real, 3)
            if ti.static(self.sleep):
                v, w = self.maybe_sleep(i, v, w, t)
            self.v[i] = v
            self.vp[i] = v + ti.cast(0.5 * dt, self.real) * a
            self.w[i] = w
            x = self.x[i] + dt * ti.cast(v, ti.f64)
            xr = self.x_ref[i]
            wrapped = False
            for c in ti.static(range(3)):
                if ti.static(self.periodic[c]):
                    if x[c] < self.lo[c]:
                        x[c] += self.L[c]
                        xr[c] += self.L[c]
                        wrapped = True
                    elif x[c] >= self.hi[c]:
                        x[c] -= self.L[c]
                        xr[c] -= self.L[c]
                        wrapped = True
            self.x[i] = x
            if wrapped:
                self.x_ref[i] = xr
            if not_finite(x):
                code = NAN
                ti.atomic_min(self.bad_particle[None], i)
            else:
                for c in ti.static(range(3)):
                    if ti.static(not self.periodic[c]):
                        if x[c] < self.lo[c] or x[c] > self.hi[c]:
                            code = LEFT_DOMAIN
                            ti.atomic_min(self.bad_particle[None], i)
                d2 = (x - xr).norm_sqr()
        return code, d2

    @ti.kernel
    def run_serial(self, n: ti.i32, steps: ti.i32, dt: ti.f64, t0: ti.f64, hist_dt0: ti.f64,
                   first: ti.i32) -> ti.i32:
        """Up to ``steps`` whole steps (full kick, drift, forces) in one launch on one thread, for
        scenes too small to share out (see :class:`PathChooser`): no per-step launch or Python
        cost. ``first`` = 1: evaluate the forces at t0 first (history advanced by hist_dt0), as
        :meth:`compute_forces` does. Stops after the drift of a step that needs a list rebuild
        or failed, before its forces. Returns 8 · (steps whose drift ran) + that step's
        REBUILD/NAN/LEFT bits (0 if none). Time advances by repeated addition, as on the host.
        With the coloured list the next step's drift runs inside the force pass, slab by slab
        as each slab's forces are complete (:meth:`slab_pass`)."""
        done = 0
        code = 0
        t = t0
        drifted = False  # the coming step's drift ran inside the last force pass
        c_f = 0
        d2_f = 0.0
        self.bad_particle[None] = n
        ti.loop_config(serialize=True)
        for s in range(steps + first):
            if code == 0:
                hist = dt
                if s < first:  # the forces of a step already drifted (or of the start)
                    hist = hist_dt0
                else:
                    t_old = t
                    t = t + dt
                    code |= c_f
                    max_d2 = d2_f
                    if not drifted:
                        for i in range(n):
                            c, d2 = self.advance(i, dt, dt, t_old)
                            code |= c
                            max_d2 = ti.max(max_d2, d2)
                    if max_d2 > 0.25 * self.skin * self.skin:
                        code |= REBUILD
                    done += 1
                drifted = False
                c_f = 0
                d2_f = 0.0
                if code == 0:
                    dtr = ti.cast(dt, self.real)
                    hr = ti.cast(hist, self.real)
                    if ti.static(self.colored):
                        fuse = s + 1 < steps + first
                        c_f, d2_f = self.slab_pass(0, self.nl.n_slabs, t, dtr, hr, fuse, dt)
                        c_f, d2_f = self.edge_slabs(0, self.nl.n_slabs, t, fuse, dt, c_f, d2_f)
                        drifted = fuse
                    else:
                        if ti.static(self.sleep and not self.half):
                            for i in range(n):
                                self.handoff_springs(i)
                        for i in range(n):
                            self.row(i, t, dtr, hr)
        return 8 * done + code


    # ------------------------------------------------------------------ CPU team
    def fused(self) -> bool:
        """Run whole steps per launch (:meth:`run_fused`): on one thread, or as a CPU team."""
        return self.serial() or self.team

    def run_fused(self, n, steps, dt, t0, hist_dt0, first) -> int:
        """:meth:`run_serial` or :meth:`run_team`, as :meth:`serial` says; same arguments and result."""
        if self.serial():
            return self.run_serial(n, steps, dt, t0, hist_dt0, first)
        r = self.run_team(n, steps, dt, t0, hist_dt0, first, 0)
        if r == TEAM_FAILED:
            raise TeamTimeout(f"a CPU team worker did not reach a barrier ({self.team_size} Taichi "
                              "threads expected); run with Simulation(cpu_team=False)")
        return r

    @ti.kernel
    def run_team(self, n: ti.i32, steps: ti.i32, dt: ti.f64, t0: ti.f64, hist_dt0: ti.f64,
                 first: ti.i32, zero: ti.i32) -> ti.i32:
        """:meth:`run_serial` on every Taichi thread: one loop iteration per worker (TEAM_STRIDE
        apart, so each lands on its own pool thread) that stays for all the steps. Each worker
        owns the same particles in every phase and step (a run of slabs with the coloured list,
        a range of rows otherwise), so their data stay in its core's cache; each phase ends in
        a spin barrier (coloured list: its slabs in order, each finished slab drifted at once;
        then the two slabs at its ends; others: integrate, forces). Every worker reads the
        same combined rebuild/failure bits after the barrier that ends a step's drift, so all stop
        at the same step. ``zero`` must be 0 (a value the compiler cannot see, so the spin's atomic read is
        not folded away). Returns as run_serial does, or TEAM_FAILED if a barrier timed out."""
        self.team_bar[None] = 0
        self.team_fail[None] = 0
        self.team_out[None] = 0
        self.bad_particle[None] = n
        for it in range(self.team_size * TEAM_STRIDE):
            if it % TEAM_STRIDE == 0:
                self.team_worker(it // TEAM_STRIDE, n, steps, dt, t0, hist_dt0, first, zero)
        if self.team_fail[None] != 0:
            self.team_out[None] = TEAM_FAILED
        return self.team_out[None]

    @ti.func
    def team_barrier(self, phase, zero):
        """All workers wait here; ends ``phase`` (returns phase + 1, or -1 if it timed out)."""
        target = self.team_size * (phase + 1)
        ti.atomic_add(self.team_bar[None], 1)
        spins = ti.i64(0)
        nxt = phase + 1
        while ti.atomic_add(self.team_bar[None], zero) < target:
            spins += 1
            if spins > TEAM_SPIN_LIMIT or (spins % 1024 == 0 and ti.atomic_add(self.team_fail[None], zero) != 0):
                self.team_fail[None] = 1
                nxt = -1
                break
        return nxt

    @ti.func
    def team_share(self, w, n):
        """Worker w's share: slabs [lo, hi) of the coloured list, cut where the particle count
        reaches w n / W (positions at the last build; cutting by list entries instead, which
        the first slab and those before a cut have more of, made no difference at 10k); rows
        [lo, hi) otherwise."""
        lo = w * n // self.team_size
        hi = (w + 1) * n // self.team_size
        if ti.static(self.colored):
            s_lo = self.nl.n_slabs
            s_hi = self.nl.n_slabs
            for s in range(self.nl.n_slabs):
                if self.nl.slab_start[s] >= lo and s_lo == self.nl.n_slabs:
                    s_lo = s
                if self.nl.slab_start[s] >= hi and s_hi == self.nl.n_slabs:
                    s_hi = s
            if w == self.team_size - 1:
                s_hi = self.nl.n_slabs
            lo, hi = s_lo, s_hi
        return lo, hi

    @ti.func
    def team_forces(self, lo, hi, t, dt, hist_dt, phase, zero):
        """The force phase of one step on a worker (rows [lo, hi); not the coloured list)."""
        if ti.static(self.sleep and not self.half):  # the handoff reads partner rows: all of it
            for i in range(lo, hi):  # before any row advances its springs
                self.handoff_springs(i)
            phase = self.team_barrier(phase, zero)
        if phase >= 0:
            for i in range(lo, hi):
                self.row(i, t, dt, hist_dt)
            phase = self.team_barrier(phase, zero)
        return phase

    @ti.func
    def settle_slab(self, q, fuse, dt_drift, t, code, max_d2):
        """Slab q's forces are complete: :meth:`settle_places` over the whole slab."""
        return self.settle_places(self.nl.slab_start[q], self.nl.slab_start[q + 1], fuse, dt_drift,
                                  t, code, max_d2)

    @ti.func
    def settle_places(self, p_lo, p_hi, fuse, dt_drift, t, code, max_d2):
        """The particles at places [p_lo, p_hi) of the slab order have their forces complete: add
        up each one's partial sums (:meth:`finish_forces`) and, with ``fuse``, kick and drift it
        (:meth:`advance`, time step dt_drift, from t). Returns (code, max_d2) with the drifts'
        NAN/LEFT bits and largest squared displacement taken in."""
        for p in range(p_lo, p_hi):
            i = self.nl.slab_ids[p]
            self.finish_forces(i)
            if fuse:
                c, d2 = self.advance(i, dt_drift, dt_drift, t)
                code |= c
                max_d2 = ti.max(max_d2, d2)
        return code, max_d2

    @ti.func
    def slab_pass(self, lo, hi, t, dt, hist_dt, fuse, dt_drift):
        """The rows of slabs [lo, hi), strip by strip (tiles, see :class:`NeighborList`): for
        each strip b the tiles (lo, b) ... (hi - 1, b) in order, so a few tiles' data are in this
        core's cache at a time; each slab's rows still run in the slab's order, so the sums are
        the same bits as slab by slab. Rows point forward (:meth:`NeighborList.owns`), so the
        rows that read (and add to) a particle of tile (s, b), s > 0, are in slabs s - 1 and s
        and in strips b - 1 ... b + 1 (across a periodic strip axis too), and no later slab's
        rows touch it.
        Its forces are complete once those rows ran: after tile (s, b) that is so for the body
        of tile (s, b) (:meth:`NeighborList.tile_body`), the last layer of tile (s, b - 1) and,
        after the last strip with a periodic strip axis, the first layer of tile (s, 0). These
        are settled (:meth:`settle_places`) while their data are still in the cache. Slab lo,
        which slab lo - 1's rows reach (for slab 0: the last slab's, across a periodic seam),
        waits for the other workers (:meth:`edge_slabs`). One pass over the data per step."""
        code = 0
        max_d2 = 0.0
        last = ti.static(self.nl.n_strips - 1)
        for b in range(ti.static(self.nl.n_strips)):
            for s in range(lo, hi):
                t_lo, t_hi = self.nl.tile(s, b)
                for p in range(t_lo, t_hi):
                    self.particle_forces(self.nl.slab_ids[p], t, dt, hist_dt)
                if s > lo:
                    b_lo, b_hi = self.nl.tile_body(s, b)
                    code, max_d2 = self.settle_places(b_lo, b_hi, fuse, dt_drift, t, code, max_d2)
                    if b > 0:
                        l_lo, l_hi = self.nl.tile_part(s, b - 1, 2)
                        code, max_d2 = self.settle_places(l_lo, l_hi, fuse, dt_drift, t, code, max_d2)
                    if ti.static(self.nl.strip_periodic):
                        if b == last:
                            f_lo, f_hi = self.nl.tile_part(s, 0, 0)
                            code, max_d2 = self.settle_places(f_lo, f_hi, fuse, dt_drift, t, code, max_d2)
        return code, max_d2

    @ti.func
    def edge_slabs(self, lo, hi, t, fuse, dt_drift, code, max_d2):
        """Settle slab lo of a share after every worker's :meth:`slab_pass`; returns (code,
        max_d2) as :meth:`settle_slab` does."""
        if hi > lo:
            code, max_d2 = self.settle_slab(lo, fuse, dt_drift, t, code, max_d2)
        return code, max_d2

    @ti.func
    def team_worker(self, w, n, steps, dt, t0, hist_dt0, first, zero):
        phase = 0
        done = 0
        code = 0
        t = t0
        drifted = False  # the coming step's drift ran inside the last force pass
        lo, hi = self.team_share(w, n)
        p_lo, p_hi = lo, hi  # the particles it integrates: those of its slabs, or its rows
        if ti.static(self.colored):
            p_lo, p_hi = self.nl.slab_start[lo], self.nl.slab_start[hi]
        for s in range(steps + first):
            if code == 0 and phase >= 0:
                hist = dt
                if s < first:  # the forces of a step already drifted (or of the start)
                    hist = hist_dt0
                else:
                    t_old = t
                    t = t + dt
                    if not drifted:
                        c_w = 0
                        d2_w = 0.0
                        for p in range(p_lo, p_hi):
                            i = p
                            if ti.static(self.colored):
                                i = self.nl.slab_ids[p]
                            ci, d2 = self.advance(i, dt, dt, t_old)
                            c_w |= ci
                            d2_w = ti.max(d2_w, d2)
                        self.team_code[w] = c_w
                        self.team_d2[w] = d2_w
                        phase = self.team_barrier(phase, zero)
                    max_d2 = 0.0
                    for v in range(self.team_size):
                        code |= self.team_code[v]
                        max_d2 = ti.max(max_d2, self.team_d2[v])
                    if max_d2 > 0.25 * self.skin * self.skin:
                        code |= REBUILD
                    done += 1
                drifted = False
                if code == 0 and phase >= 0:
                    dtr = ti.cast(dt, self.real)
                    hr = ti.cast(hist, self.real)
                    if ti.static(self.colored):
                        fuse = s + 1 < steps + first
                        c_w, d2_w = self.slab_pass(lo, hi, t, dtr, hr, fuse, dt)
                        phase = self.team_barrier(phase, zero)
                        if phase >= 0:
                            c_w, d2_w = self.edge_slabs(lo, hi, t, fuse, dt, c_w, d2_w)
                            self.team_code[w] = c_w
                            self.team_d2[w] = d2_w
                            phase = self.team_barrier(phase, zero)
                        drifted = fuse
                    else:
                        phase = self.team_forces(lo, hi, t, dtr, hr, phase, zero)
        if w == 0:
            self.team_out[None] = 8 * done + code

    # ------------------------------------------------------------------ sleeping
    @ti.func
    def near_moving_wall(self, i, t):
        near = False
        for w in ti.static(range(self.n_walls)):
            if ti.static(self.wall_moving[w]):
                h, nw, vs, ws = wall_geometry(self.wall_kinds[w], self.w_origin[w], self.w_axis[w],
                                              self.w_radius[w], self.w_vel[w], self.w_omega[w],
                                              self.x[i], t)
                if h - ti.cast(self.radius[i], ti.f64) < self.wake_distance:
                    near = True
        return near

    @ti.func
    def wakes(self, i, t):
        return self.asleep[i] == 2 or self.near_moving_wall(i, t)

    @ti.func
    def maybe_sleep(self, i, v, w, t):
        """Count calm steps (|v| and |ω| r below the sleep speed, no moving wall near); after
        ``calm_steps`` of them the particle sleeps: it is neither integrated nor gathers forces."""
        if v.norm() < self.v_sleep and w.norm() * self.radius[i] < self.v_sleep and not self.near_moving_wall(i, t):
            self.calm[i] += 1
            if self.calm[i] >= self.calm_steps:
                self.asleep[i] = 1
                self.slept_at[i] = t
                v = ti.zero(v)
                w = ti.zero(w)
        else:
            self.calm[i] = 0
        return v, w

    @ti.func
    def handoff_springs(self, i):
        """Full list, particle i woken at the last drift: its copies of the pair springs froze when
        it fell asleep, while a partner awake since kept advancing its own copy. Where the
        partner's copy is newer (the partner was awake in the last force pass, or fell asleep
        later; a tie goes to the lower index) i takes it, seen from i (negated), so both copies
        of each pair agree again and a pair's spring evolves whenever one of the two is awake,
        as in the half lists, which keep one copy. Race-free in a parallel loop: of two woken
        partners exactly one takes the other's copy, and nothing else is written. Wall springs
        stay as they froze (a sleeper is at rest; a moving wall near it wakes it)."""
        if self.asleep[i] == 3:
            t_i = self.slept_at[i]
            for k in range(self.nl.count[i]):
                j = self.nl.nb[i, k]
                t_j = self.slept_at[j]
                if self.asleep[j] == 0 or t_j > t_i or (t_j == t_i and j < i):
                    for q in range(self.nl.count[j]):
                        if self.nl.nb[j, q] == i:
                            self.xi[i, k] = -self.xi[j, q]
                            if ti.static(self.rolling == EPSD):
                                self.mr[i, k] = -self.mr[j, q]
                            break

    @ti.kernel
    def zero_forces(self, n: ti.i32):
        for i in range(n):
            self.f[i] = ti.Vector.zero(self.real, 3)
            self.t[i] = ti.Vector.zero(self.real, 3)

    @ti.kernel
    def n_asleep(self, n: ti.i32) -> ti.i32:
        c = 0
        if ti.static(self.sleep):
            for i in range(n):
                if self.asleep[i] == 1:
                    c += 1
        return c

    # ------------------------------------------------------------------ neighbours
    def rebuild(self, n: int) -> int:
        code = self.nl.build(n, self.x, self.radius, self.skin, by_cell=self.reorder_on)
        if code == 0:
            self.remap_history(n)  # x_ref = x: the build's slab order stands
            self.reorder(n)
        else:  # the old rows stay: so does their slab order
            self.sort_slabs(n)
        return code

    def sort_slabs(self, n: int):
        """Regroup the particles by slab (coloured half list only); also after a restore."""
        if self.colored:
            self.nl.sort_slabs(n, self.x_ref)

    @ti.kernel
    def remap_history(self, n: ti.i32):
        """Carry each pair's history from the old list row to the new one; new pairs start at 0.
        In the half lists a pair may have changed rows (after :meth:`reorder` its owner can
        be the higher slot): then it is found in the partner's old row, seen from the partner
        (history negated). Two loops: the first only reads the old rows."""
        for i in range(n):
            old = self.nl.count[i]
            new = self.nl.count_new[i]
            for k in range(new):
                j = self.nl.nb_new[i, k]
                h = ti.Vector.zero(self.real, 3)
                hm = ti.Vector.zero(self.real, 3)
                found = False
                for q in range(old):
                    if self.nl.nb[i, q] == j:
                        h = self.xi[i, q]
                        if ti.static(self.rolling == EPSD):
                            hm = self.mr[i, q]
                        found = True
                        break
                if ti.static(self.half):
                    if not found:
                        for q in range(self.nl.count[j]):
                            if self.nl.nb[j, q] == i:
                                h = -self.xi[j, q]
                                if ti.static(self.rolling == EPSD):
                                    hm = -self.mr[j, q]
                                break
                self.xi_tmp[i, k] = h
                if ti.static(self.rolling == EPSD):
                    self.mr_tmp[i, k] = hm
        for i in range(n):
            new = self.nl.count_new[i]
            for k in range(new):
                self.nl.nb[i, k] = self.nl.nb_new[i, k]
                self.xi[i, k] = self.xi_tmp[i, k]
                if ti.static(self.rolling == EPSD):
                    self.mr[i, k] = self.mr_tmp[i, k]
            self.nl.count[i] = new
            self.x_ref[i] = self.x[i]

    # ------------------------------------------------------------------ memory order
    def reorder(self, n: int):
        """Renumber the device slots in cell order (the coloured list: slab by slab, cell order
        inside a slab), so that a particle's partners and the rows walked one after another lie
        close in memory. Call after a list build and :meth:`remap_history`. ``order`` keeps the
        Simulation's index of each slot. Off with charges (their far list is not carried)."""
        if not self.reorder_on:
            return
        if self.colored:
            self.nl.slab_major(n, self.perm)
        else:
            self.nl.cell_major(n, self.perm)
        self.apply_perm(n)
        self.sort_slabs(n)  # the slots now run slab by slab

    @ti.kernel
    def backward_pairs(self, n: ti.i32) -> ti.i32:
        """Coloured list: how many list entries are not in their owner's row (0 for rows
        this engine built; rows restored from elsewhere may not be, and need a rebuild).
        Sets ``nl.rank`` to the current slab order (only a list build reads it, and sets it)."""
        for p in range(n):
            self.nl.rank[self.nl.slab_ids[p]] = p
        c = 0
        for i in range(n):
            for k in range(self.nl.count[i]):
                if not self.nl.owns(i, self.nl.nb[i, k]):
                    c += 1
        return c

    @ti.kernel
    def apply_perm(self, n: ti.i32):
        """Slot p takes the particle of slot perm[p]: every per-particle field, the list rows
        (partner slots renumbered) and their history."""
        for p in range(n):
            self.inv[self.perm[p]] = p
        for fld, tmp in ti.static(self._perm_state):
            for p in range(n):
                tmp[p] = ti.cast(fld[self.perm[p]], tmp.dtype)
            for p in range(n):
                fld[p] = ti.cast(tmp[p], fld.dtype)
        for p in range(n):
            q = self.perm[p]
            c = self.nl.count[q]
            self.nl.count_new[p] = c
            for k in range(c):
                self.nl.nb_new[p, k] = self.inv[self.nl.nb[q, k]]
                for fld, tmp in ti.static(self._perm_rows):
                    tmp[p, k] = fld[q, k]
            for w in ti.static(range(max(self.n_walls, 1))):
                for fld, tmp in ti.static(self._perm_walls):
                    tmp[p, w] = fld[q, w]
        for p in range(n):
            c = self.nl.count_new[p]
            self.nl.count[p] = c
            for k in range(c):
                self.nl.nb[p, k] = self.nl.nb_new[p, k]
                for fld, tmp in ti.static(self._perm_rows):
                    fld[p, k] = tmp[p, k]
            for w in ti.static(range(max(self.n_walls, 1))):
                for fld, tmp in ti.static(self._perm_walls):
                    fld[p, w] = tmp[p, w]

    def set_order(self, n: int, order):
        """Put the particles, pushed in the Simulation's order, into the slots ``order`` names
        (order[p] = the particle for slot p), as a checkpoint recorded them."""
        perm = np.zeros(self.capacity, dtype=np.int32)
        perm[:n] = order
        self.perm.from_numpy(perm)
        self.apply_perm(n)
        self.sort_slabs(n)  # as reorder leaves them

    # ------------------------------------------------------------------ forces
    @ti.func
    def contact(self, mi, mj, n, delta, vc, vn_pred, w_rel, r_eff, m_eff, arm, inv_i_sum, inertia_r,
                xi, mr, dt, hist_dt, f_coh):
        """Compose the slots for one contact. Returns (force on i, n × F_t, rolling torque on i, xi, mr);
        the torque on i is arm_i (n × F_t) + M_r, on the partner r_j (n × F_t) - M_r."""
        vn = vc.dot(n)
        f_n, f_el, s_n, c_n = normal_force(self.pair["e_star"][mi, mj], r_eff, m_eff,
                                           self.pair["damp"][mi, mj], delta, vn_pred, self.clamp)
        force = -f_n * n
        tt = ti.Vector.zero(self.real, 3)
        m_roll = ti.Vector.zero(self.real, 3)
        if ti.static(self.use_tangential):
            vt = vc - vn * n
            f_t, xi = mindlin_tangential(xi, n, vt, hist_dt, s_n * self.pair["kt_kn"][mi, mj],
                                         c_n * self.pair["ct_cn"][mi, mj], self.pair["mu"][mi, mj],
                                         f_el + f_coh)
            force += f_t
            tt = n.cross(f_t)
        if ti.static(self.rolling == CONSTANT_TORQUE):
            m_roll = constant_torque(rolling_part(w_rel, n), self.pair["mu_r"][mi, mj], f_n,
                                      r_eff, inv_i_sum, dt)
        elif ti.static(self.rolling == EPSD):
            m_r, mr = epsd_torque(mr, n, rolling_part(w_rel, n), hist_dt, self.pair["mu_r"][mi, mj],
                                  f_n, r_eff, s_n, inertia_r, self.eta_r)
            m_roll = m_r
        return force, tt, m_roll, xi, mr

    @ti.kernel
    def compute_forces(self, n: ti.i32, t: ti.f64, dt_: ti.f64, hist_dt_: ti.f64):
        """Forces and torques at time t; contact history advances by hist_dt (0 when forces
        are only re-evaluated, e.g. at start-up, so history is never advanced twice).

        Coloured half list: the particles are grouped in slabs (see :class:`NeighborList`) and
        every slab runs as its own task; a particle's partners lie in its own or the two
        adjacent slabs (a row only the next one, :meth:`NeighborList.owns`), and what a slab
        adds to a particle goes to that particle's partial sum for this slab (own, before),
        which no other slab writes (:meth:`push`): no atomics, and each sum is taken in one
        fixed order. :meth:`finish_forces` adds the two."""
        dt = ti.cast(dt_, self.real)
        hist_dt = ti.cast(hist_dt_, self.real)
        if ti.static(self.colored):
            # Taichi's CPU backend hands each thread blocks of 512-1024 loop iterations, so a
            # loop over a few slabs would run on one thread: iterate SPREAD times per slab and
            # let the first iteration of each stride do the slab's work.
            for it in range(ti.static(self.nl.n_slabs * SPREAD)):
                if it % SPREAD == 0:
                    s = it // SPREAD
                    for p in range(self.nl.slab_start[s], self.nl.slab_start[s + 1]):
                        self.particle_forces(self.nl.slab_ids[p], t, dt, hist_dt)
            for i in range(n):
                self.finish_forces(i)
        else:
            if ti.static(self.sleep and not self.half):
                for i in range(n):
                    self.handoff_springs(i)
            for i in range(n):
                self.row(i, t, dt, hist_dt)

    @ti.func
    def row(self, i, t, dt, hist_dt):
        """Particle i's list row and walls, unless it sleeps with the gather (then it keeps the
        force it fell asleep with); the half lists visit a sleeper's row for its awake partners."""
        if ti.static(self.sleep and not self.half):
            if self.asleep[i] == 0 or self.asleep[i] == 3:  # 1, 2: asleep when the pass began
                self.particle_forces(i, t, dt, hist_dt)
        else:
            self.particle_forces(i, t, dt, hist_dt)

    def serial(self) -> bool:
        """Run this stretch on one thread (:meth:`run_serial`)?
        The two paths give the same bits, so this is a speed decision only (see
        :class:`PathChooser`)."""
        return self.path.serial

    def forces(self, n: int, t: float, dt: float, hist_dt: float):
        """Evaluate forces and torques at time t (see :meth:`compute_forces`), serially where
        :meth:`serial` says so."""
        if self.fused():
            self.run_fused(n, 0, dt, t, hist_dt, 1)
        else:
            self.compute_forces(n, t, dt, hist_dt)

    @ti.func
    def store_history(self, i, k, xi, mr, wall: ti.template()):
        """Write one contact's tangential (and, with EPSD, rolling) history: list slot k of particle
        i, or its wall slot k."""
        if ti.static(wall):
            self.xi_w[i, k] = xi
            if ti.static(self.rolling == EPSD):
                self.mr_w[i, k] = mr
        else:
            self.xi[i, k] = xi
            if ti.static(self.rolling == EPSD):
                self.mr[i, k] = mr

    @ti.func
    def push(self, fld: ti.template(), part: ti.template(), j, side, value):
        """fld[j] += value in the half-list modes. "half": an atomic add. Coloured list: ``side``
        says where the running row's slab lies from j: 0 its own slab (into fld[j]), 1 the slab
        before (part[j]; rows reach no other slab, see :meth:`NeighborList.owns`). Only one
        slab writes each of these sums of a particle, so slabs may run together without atomics."""
        if ti.static(self.colored):
            if side == 0:
                fld[j] = fld[j] + value
            else:
                part[j] = part[j] + value
        else:
            fld[j] += value  # atomic add

    @ti.func
    def side_of(self, j, s_i):
        """1 if partner j is outside the running row's slab s_i (0 without slabs)."""
        side = 0
        if ti.static(self.colored):
            if self.nl.slab_of[j] != s_i:
                side = 1
        return side

    @ti.func
    def push_force(self, j, side, f):
        self.push(self.f, self._parts[0], j, side, f)

    @ti.func
    def push_torque(self, j, side, tq):
        self.push(self.t, self._parts[1], j, side, tq)

    @ti.func
    def finish_forces(self, i):
        """Coloured list: f = f_before + f_own (and t likewise), the partial sum set back to 0:
        the same order on any number of threads."""
        if ti.static(self.colored):
            zero3 = ti.Vector.zero(self.real, 3)
            self.f[i] = self.f_s[i] + self.f[i]
            self.t[i] = self.t_s[i] + self.t[i]
            self.f_s[i] = zero3
            self.t_s[i] = zero3

    @ti.func
    def material_of(self, i):
        """Particle i's material id: the one material all particles have, or its own."""
        m = 0
        if ti.static(self.one_material >= 0):
            m = ti.static(self.one_material)
        else:
            m = self.mat[i]
        return m

    @ti.func
    def particle_forces(self, i, t, dt, hist_dt):
        """All contacts, cohesion and charges of particle i (its whole row of the list), and its walls."""
        xi_pos = self.x[i]
        ri = self.radius[i]
        mi = self.material_of(i)
        vi = self.v[i]
        vpi = self.vp[i]
        wi = self.w[i]
        m_i = self.mass[i]
        inv_ii = self.inv_inertia[i]
        force = ti.Vector.zero(self.real, 3)
        torque = ti.Vector.zero(self.real, 3)
        zero3 = ti.Vector.zero(self.real, 3)
        roll_i = ti.cast(0.0, self.real)
        if ti.static(self.rolling == EPSD):
            roll_i = typed(ROLL_INERTIA, m_i) * m_i * ri * ri  # rolling inertia about the contact point
        i_asleep = False
        if ti.static(self.sleep and self.half):
            i_asleep = self.asleep[i] != 0  # asleep when the pass began (2: woken since)
        s_i = 0
        if ti.static(self.colored):
            s_i = self.nl.slab_of[i]
        for k in range(self.nl.count[i]):
            j = self.nl.nb[i, k]
            if ti.static(self.sleep and self.half):
                if i_asleep and self.asleep[j] != 0:
                    continue  # two sleepers: the pair (and its one history row) stays frozen
            d = ti.cast(self.nl.min_image(self.x[j] - xi_pos), self.real)
            rj = self.radius[j]
            rs = ri + rj
            dist2 = d.norm_sqr()
            reach = rs
            if ti.static(self.vdw):
                reach = rs + typed(self.vdw_cutoff, rs)
            f_coh = ti.cast(0.0, self.real)
            if ti.static(self.vdw):
                if dist2 < reach * reach and dist2 > 0.0:
                    dist = ti.sqrt(dist2)
                    f_coh = vdw_force(self.pair["hamaker"][mi, self.material_of(j)], ri * rj / rs,
                                      dist - rs, self.vdw_z0, self.vdw_cutoff, self.vdw_scale)
                    fv = (f_coh / dist) * d  # eq. 11, attractive along n
                    force += fv
                    if ti.static(self.half):
                        self.push_force(j, self.side_of(j, s_i), -fv)
            if dist2 < rs * rs and dist2 > typed(0.0, dist2):  # coincident centres: no normal, no force
                dist = ti.sqrt(dist2)
                nrm = (typed(1.0, dist) / dist) * d  # one division, not three
                m_j = self.mass[j]
                inv_ij = self.inv_inertia[j]
                # R* = r_i r_j / (r_i + r_j), m* = m_i m_j / (m_i + m_j) with one shared division
                q = typed(1.0, rs) / (rs * (m_i + m_j))
                r_eff = ri * rj * (m_i + m_j) * q
                m_eff = m_i * m_j * rs * q
                vc = (vi - self.v[j]) + (ri * wi + rj * self.w[j]).cross(nrm)
                if ti.static(self.sleep):
                    if vc.norm() > 2.0 * self.v_sleep:  # a moving partner wakes a sleeper (next step)
                        if self.asleep[j] == 1:  # (a write of 2 only: the same result in any order)
                            self.asleep[j] = 2
                        if ti.static(self.half):  # the pair is in this row only: wake i as well
                            if i_asleep:
                                self.asleep[i] = 2
                mr = zero3
                inertia_r = ti.cast(0.0, self.real)
                if ti.static(self.rolling == EPSD):
                    mr = self.mr[i, k]
                    roll_j = typed(ROLL_INERTIA, m_j) * m_j * rj * rj
                    inertia_r = roll_i * roll_j / (roll_i + roll_j)
                fc, tt, m_roll, h, mr = self.contact(mi, self.material_of(j), nrm, rs - dist, vc,
                                             (vpi - self.vp[j]).dot(nrm), wi - self.w[j],
                                             r_eff, m_eff, ri,
                                             inv_ii + inv_ij, inertia_r, self.xi[i, k], mr, dt,
                                             hist_dt, f_coh)
                force += fc
                torque += ri * tt + m_roll
                if ti.static(self.half):
                    side = self.side_of(j, s_i)
                    self.push_force(j, side, -fc)
                    self.push_torque(j, side, rj * tt - m_roll)
                self.store_history(i, k, h, mr, False)
            else:
                self.store_history(i, k, zero3, zero3, False)
        if ti.static(self.coulomb):
            qi = self.charge[i]
            for k in range(self.nl.count_far[i]):
                j = self.nl.nb_far[i, k]
                d = ti.cast(self.nl.min_image(self.x[j] - xi_pos), self.real)
                dist = d.norm()
                if dist < self.coulomb_cutoff and dist > 0.0:
                    fq = coulomb_force(qi * self.charge[j], dist, ri + self.radius[j]) * (d / dist)  # eq. 13
                    force += fq
                    if ti.static(self.half):
                        self.push_force(j, self.side_of(j, s_i), -fq)
        # walls for sleepers too: one woken in this pass (its state is read as at the pass start)
        # then has its wall force in its first step
        for w in ti.static(range(self.n_walls)):
            h, nw, vs, ws = wall_geometry(self.wall_kinds[w], self.w_origin[w], self.w_axis[w],
                                          self.w_radius[w], self.w_vel[w], self.w_omega[w],
                                          xi_pos, t)
            delta = ri - ti.cast(h, self.real)
            f_coh_w = ti.cast(0.0, self.real)
            if ti.static(self.vdw):
                f_coh_w = vdw_force(self.pair["hamaker"][mi, self.w_mat[w]], ri, -delta, self.vdw_z0,
                                    self.vdw_cutoff, self.vdw_scale)
                force += f_coh_w * ti.cast(nw, self.real)  # eq. 12
            if ti.static(self.coulomb and self.wall_conducting[w]):
                if h < self.coulomb_cutoff:
                    force += image_force(self.charge[i], ti.cast(h, self.real), ri) * ti.cast(nw, self.real)  # eq. 14
            if delta > 0.0:
                nrm = ti.cast(nw, self.real)
                vc = (vi - ti.cast(vs, self.real)) + (ri * wi).cross(nrm)
                mr = zero3
                inertia_r = ti.cast(0.0, self.real)
                if ti.static(self.rolling == EPSD):
                    mr = self.mr_w[i, w]
                    inertia_r = roll_i
                fc, tt, m_roll, hist, mr = self.contact(mi, self.w_mat[w], nrm, delta, vc,
                                                (vpi - ti.cast(vs, self.real)).dot(nrm),
                                                wi - ti.cast(ws, self.real), ri, m_i, ri, inv_ii,
                                                inertia_r, self.xi_w[i, w], mr, dt, hist_dt, f_coh_w)
                force += fc
                torque += ri * tt + m_roll
                self.store_history(i, w, hist, mr, True)
            else:
                self.store_history(i, w, zero3, zero3, True)
        if ti.static(self.half):
            self.push_force(i, 0, force)
            self.push_torque(i, 0, torque)
        else:
            self.f[i] = force
            self.t[i] = torque
