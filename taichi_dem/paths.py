"""CPU paths: whole steps per launch, on one thread or as a team of all Taichi threads, and the
chooser between them (mixed into :class:`~taichi_dem.engine.Engine`; the fields are the Engine's).

A parallel loop costs ~0.1 ms to start (the thread pool's workers are woken). So on a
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
"""

import taichi as ti

from .integrate import REBUILD

SERIAL_BELOW = 2048  # fewer particles (capacity): always one thread on a CPU (see PathChooser) ...
SERIAL_BELOW_TEAM = 512  # ... or this many, where the parallel path is a CPU team (no launch per step)
MAX_FUSED = 1000  # most steps per run_serial/run_team launch (keeps Ctrl-C and progress responsive)
TEAM_STRIDE = 1024  # loop iterations between two team workers (Taichi's CPU blocks are <= 1024)
TEAM_SPIN_LIMIT = 2_000_000_000  # spins (~10 s) before a team barrier gives up (TEAM_FAILED)
TEAM_FAILED = -1  # run_team's result when a barrier timed out


class TeamTimeout(RuntimeError):
    """A CPU team worker never reached a barrier (fewer pool threads than workers)."""



def team_threads() -> int:
    """Workers of a CPU team: one per thread of Taichi's pool (``cpu_max_num_threads``)."""
    return int(ti.lang.impl.current_cfg().cpu_max_num_threads)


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



class CpuPaths:
    """Mixed into :class:`~taichi_dem.engine.Engine`: the fused paths (:meth:`run_serial`,
    :meth:`run_team`) and the choice between them (:meth:`serial`, :meth:`fused`)."""

    def serial(self) -> bool:
        """Run this stretch on one thread (:meth:`run_serial`)?
        The two paths give the same bits, so this is a speed decision only (see
        :class:`PathChooser`)."""
        return self.path.serial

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
