"""The step body: ONE definition of a time step, shared by every driver (:mod:`taichi_dem.drivers`).

A step, from forces evaluated at t:

1. drift: kick by dt and drift every particle (:meth:`Integrator.drift`), collecting the
   NAN / LEFT_DOMAIN bits and the largest squared displacement since the last build;
2. status: the bits of all workers combined, REBUILD if some particle moved past half the
   skin; any bit ends the launch here, before the forces (the host rebuilds the lists or stops
   the run, then evaluates the forces of this step, :mod:`taichi_dem.status`);
3. forces at t + dt (:class:`~taichi_dem.contact_pass.ContactPass`): with the full list and
   sleeping, first the woken rows' spring handoff (:meth:`Integrator.handoff_springs`), then
   every row; with the slab list the rows slab by slab and strip by strip
   (:meth:`StepBody.slab_pass`), each particle's sums completed (and, if another step follows
   in this launch, the next step's drift done) as soon as every row that reaches it has run.

:meth:`StepBody.steps` runs this for up to ``steps`` steps on one worker's share: rows
[lo, hi), or slabs [lo, hi) with the slab list, and the particles at places [p_lo, p_hi). What
differs between the drivers is passed in as ``sync``: how workers meet between phases
(``sync.barrier``) and how their status bits combine (``sync.combine``); a single worker's
are no-ops. The driver with one launch per loop (GPU, or ``cpu_team=False``) runs the same
phases as separate parallel loops, one step per launch, with the status read on the host.
All drivers give the same bits: each particle's force is summed in the same order whichever
worker runs it.
"""

import taichi as ti

from .contact_pass import ContactPass
from .integrate import Integrator
from .state import DeviceState, Params, Switches
from .status import REBUILD


@ti.data_oriented
class StepBody:
    """The time step on (state ``st``, parameters ``pr``, switches ``sw``), made of the contact
    pass and the integrator."""

    def __init__(self, st: DeviceState, pr: Params, sw: Switches, contact: ContactPass,
                 integ: Integrator):
        self.st, self.pr, self.sw = st, pr, sw
        self.contact, self.integ = contact, integ

    @ti.func
    def steps(self, w, lo, hi, p_lo, p_hi, sync: ti.template(), steps, dt, t0, hist_dt0, first, zero):
        """Up to ``steps`` whole steps (drift, status, forces) of worker w on its share. ``first``
        = 1: evaluate the forces at t0 first (history advanced by hist_dt0), e.g. after a
        rebuild or at the start. Stops after the status of a step that needs a list rebuild or
        failed, before its forces. Returns (steps whose drift ran, that step's bits, 0 if none).
        Time advances by repeated addition, as on the host. ``zero`` must be 0 (a value the
        compiler cannot see, for the team's spin barrier)."""
        phase = 0
        done = 0
        code = 0
        t = t0
        drifted = False  # the coming step's drift ran inside the last force pass
        c_w = 0
        d2_w = 0.0
        for s in range(steps + first):
            if code == 0 and phase >= 0:
                hist = dt
                if s < first:  # the forces of a step already drifted (or of the start)
                    hist = hist_dt0
                else:
                    t_old = t
                    t = t + dt
                    if not drifted:
                        c_w, d2_w = self.integ.drift(p_lo, p_hi, ti.static(self.sw.slabs), dt, dt, t_old)
                    max_d2 = 0.0
                    code, max_d2, phase = sync.combine(w, c_w, d2_w, phase, zero)
                    if self.integ.past_skin(max_d2):
                        code |= REBUILD
                    done += 1
                drifted = False
                if code == 0 and phase >= 0:
                    fuse = False
                    if ti.static(self.sw.slabs):
                        fuse = s + 1 < steps + first
                    c_w, d2_w, phase = self.forces(lo, hi, t, ti.cast(dt, self.sw.real),
                                                   ti.cast(hist, self.sw.real), fuse, dt, sync, phase, zero)
                    drifted = fuse
        return done, code

    @ti.func
    def forces(self, lo, hi, t, dt, hist_dt, fuse, dt_drift, sync: ti.template(), phase, zero):
        """The force phase of one step on a worker's share; with the slab list and ``fuse``, also
        the next step's drift (time step dt_drift, from t). Returns (the drifts' NAN/LEFT_DOMAIN
        bits, largest squared displacement, phase)."""
        c_w = 0
        d2_w = 0.0
        if ti.static(self.sw.slabs):
            c_w, d2_w = self.slab_pass(lo, hi, t, dt, hist_dt, fuse, dt_drift)
            phase = sync.barrier(phase, zero)
            if phase >= 0:
                c_w, d2_w = self.edge_slabs(lo, hi, t, fuse, dt_drift, c_w, d2_w)
        else:
            if ti.static(self.sw.sleep and not self.sw.half):  # the handoff reads partner rows:
                for i in range(lo, hi):  # all of it before any row advances its springs
                    self.integ.handoff_springs(i)
                phase = sync.barrier(phase, zero)
            if phase >= 0:
                for i in range(lo, hi):
                    self.contact.row(i, t, dt, hist_dt)
                phase = sync.barrier(phase, zero)
        return c_w, d2_w, phase

    @ti.func
    def slab_rows(self, s, t, dt, hist_dt):
        """The rows of slab s in the slab order (the parallel loop over slabs of the per-loop
        driver; the same order as :meth:`slab_pass`'s, so the same sums)."""
        for p in range(self.st.nl.slab_start[s], self.st.nl.slab_start[s + 1]):
            self.contact.row(self.st.nl.slab_ids[p], t, dt, hist_dt)

    @ti.func
    def settle_slab(self, q, fuse, dt_drift, t, code, max_d2):
        """Slab q's forces are complete: :meth:`settle_places` over the whole slab."""
        return self.settle_places(self.st.nl.slab_start[q], self.st.nl.slab_start[q + 1], fuse, dt_drift,
                                  t, code, max_d2)

    @ti.func
    def settle_places(self, p_lo, p_hi, fuse, dt_drift, t, code, max_d2):
        """The particles at places [p_lo, p_hi) of the slab order have their forces complete: add
        up each one's partial sums (:meth:`ContactPass.finish_forces`) and, with ``fuse``, kick and drift it
        (:meth:`Integrator.advance`, time step dt_drift, from t). Returns (code, max_d2) with the drifts'
        NAN/LEFT bits and largest squared displacement taken in."""
        for p in range(p_lo, p_hi):
            i = self.st.nl.slab_ids[p]
            self.contact.finish_forces(i)
            if fuse:
                c, d2 = self.integ.advance(i, dt_drift, dt_drift, t)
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
        last = ti.static(self.st.nl.n_strips - 1)
        for b in range(ti.static(self.st.nl.n_strips)):
            for s in range(lo, hi):
                t_lo, t_hi = self.st.nl.tile(s, b)
                for p in range(t_lo, t_hi):
                    self.contact.row(self.st.nl.slab_ids[p], t, dt, hist_dt)
                if s > lo:
                    b_lo, b_hi = self.st.nl.tile_body(s, b)
                    code, max_d2 = self.settle_places(b_lo, b_hi, fuse, dt_drift, t, code, max_d2)
                    if b > 0:
                        l_lo, l_hi = self.st.nl.tile_part(s, b - 1, 2)
                        code, max_d2 = self.settle_places(l_lo, l_hi, fuse, dt_drift, t, code, max_d2)
                    if ti.static(self.st.nl.strip_periodic):
                        if b == last:
                            f_lo, f_hi = self.st.nl.tile_part(s, 0, 0)
                            code, max_d2 = self.settle_places(f_lo, f_hi, fuse, dt_drift, t, code, max_d2)
        return code, max_d2

    @ti.func
    def edge_slabs(self, lo, hi, t, fuse, dt_drift, code, max_d2):
        """Settle slab lo of a share after every worker's :meth:`slab_pass`; returns (code,
        max_d2) as :meth:`settle_slab` does."""
        if hi > lo:
            code, max_d2 = self.settle_slab(lo, fuse, dt_drift, t, code, max_d2)
        return code, max_d2

