"""Pair lists: list rebuilds with the contact history carried over, and the memory order of the
device slots, on a :class:`~taichi_dem.state.DeviceState`.

A rebuild (:meth:`PairLists.rebuild`) fills the new rows (:class:`~taichi_dem.neighbor.NeighborList`)
and carries each pair's contact history from its old list row to its new one
(:meth:`PairLists.remap_history`); in the half lists a pair may change rows between builds
(its owner may become the other particle), so the partner's old row is searched too. It
returns 0 or Status.OVERFLOW (then the old rows stay).

Memory order: at every list build the slots are renumbered in cell order (the slab list: slab by
slab), so that the rows walked one after another and a particle's partners lie close in
memory (:meth:`PairLists.reorder`; ``order[slot]`` is the Simulation's index, which is what
every host-side array uses). On the settled 10k bed this made a step 14 % (one thread) and 10 %
(two) faster.
"""

import numpy as np
import taichi as ti

from .contact import EPSD
from .state import DeviceState, Params, Switches


@ti.data_oriented
class PairLists:
    """List rebuilds (:meth:`rebuild`), renumbering of the slots (:meth:`reorder`,
    :meth:`set_order`) on the state ``st``; the skin is ``pr.skin``."""

    def __init__(self, st: DeviceState, pr: Params, sw: Switches):
        self.st, self.pr, self.sw = st, pr, sw
        if not sw.reorder:
            return
        cap, real = st.capacity, sw.real
        nw = max(sw.n_walls, 1)
        vec = lambda dt, shape: ti.Vector.field(3, dt, shape=shape)  # noqa: E731
        # scratch of a renumbering: one per carried field (so that one loop gathers them all)
        self.perm = ti.field(ti.i32, cap)
        self.inv = ti.field(ti.i32, cap)
        self.xi_w_tmp = vec(real, (cap, nw))
        if sw.epsd:
            self.mr_w_tmp = vec(real, (cap, nw))
        carried = ([st.x, st.x_ref, st.v, st.vp, st.w, st.f, st.t, st.radius, st.mass, st.inv_inertia, st.mat,
                    st.order] + ([st.asleep, st.calm, st.slept_at] if sw.sleep else [])
                   + ([st.nl.home] if st.nl.awake_counts else []))
        self._perm_state = [(f, _like(f, cap)) for f in carried]  # (field, scratch) pairs apply_perm carries
        self._perm_rows = [(st.xi, st.xi_tmp)] + ([(st.mr, st.mr_tmp)] if sw.epsd else [])
        self._perm_walls = [(st.xi_w, self.xi_w_tmp)] + ([(st.mr_w, self.mr_w_tmp)] if sw.epsd else [])

    def rebuild(self, n: int) -> int:
        code = self.st.nl.build(n, self.st.x, self.st.radius, self.pr.skin, by_cell=self.sw.reorder)
        if code == 0:
            self.remap_history(n)  # x_ref = x: the build's slab order stands
            self.reorder(n)
            if self.st.nl.awake_counts:
                self.st.nl.count_awake(n, self.st.asleep)
        else:  # the old rows stay: so does their slab order
            self.sort_slabs(n)
        return code

    def sort_slabs(self, n: int):
        """Regroup the particles by slab (slab list only); also after a restore."""
        if self.sw.slabs:
            self.st.nl.sort_slabs(n, self.st.x_ref)

    @ti.kernel
    def remap_history(self, n: ti.i32):
        """Carry each pair's history from the old list row to the new one; new pairs start at 0.
        In the half lists a pair may have changed rows (after :meth:`reorder` its owner can
        be the higher slot): then it is found in the partner's old row, seen from the partner
        (history negated). Two loops: the first only reads the old rows."""
        for i in range(n):
            old = self.st.nl.count[i]
            new = self.st.nl.count_new[i]
            for k in range(new):
                j = self.st.nl.nb_new[i, k]
                h = ti.Vector.zero(self.sw.real, 3)
                hm = ti.Vector.zero(self.sw.real, 3)
                found = False
                for q in range(old):
                    if self.st.nl.nb[i, q] == j:
                        h = self.st.xi[i, q]
                        if ti.static(self.sw.rolling == EPSD):
                            hm = self.st.mr[i, q]
                        found = True
                        break
                if ti.static(self.sw.half):
                    if not found:
                        for q in range(self.st.nl.count[j]):
                            if self.st.nl.nb[j, q] == i:
                                h = -self.st.xi[j, q]
                                if ti.static(self.sw.rolling == EPSD):
                                    hm = -self.st.mr[j, q]
                                break
                self.st.xi_tmp[i, k] = h
                if ti.static(self.sw.rolling == EPSD):
                    self.st.mr_tmp[i, k] = hm
        ti.loop_config(serialize=self.st.nl.light)
        for i in range(n):
            new = self.st.nl.count_new[i]
            for k in range(new):
                self.st.nl.nb[i, k] = self.st.nl.nb_new[i, k]
                self.st.xi[i, k] = self.st.xi_tmp[i, k]
                if ti.static(self.sw.rolling == EPSD):
                    self.st.mr[i, k] = self.st.mr_tmp[i, k]
            self.st.nl.count[i] = new
            self.st.x_ref[i] = self.st.x[i]
            if ti.static(self.st.nl.awake_counts):
                self.st.nl.set_home(i)

    # ------------------------------------------------------------------ memory order
    def reorder(self, n: int):
        """Renumber the device slots in cell order (the slab list: slab by slab, cell order
        inside a slab), so that a particle's partners and the rows walked one after another lie
        close in memory. Call after a list build and :meth:`remap_history`. ``order`` keeps the
        Simulation's index of each slot. Off with charges (their far list is not carried)."""
        if not self.sw.reorder:
            return
        if self.sw.slabs:
            self.st.nl.slab_major(n, self.perm)
        else:
            self.st.nl.cell_major(n, self.perm)
        self.apply_perm(n)
        self.sort_slabs(n)  # the slots now run slab by slab

    @ti.kernel
    def backward_pairs(self, n: ti.i32) -> ti.i32:
        """Slab list: how many list entries are not in their owner's row (0 for rows
        this engine built; rows restored from elsewhere may not be, and need a rebuild).
        Sets ``nl.rank`` to the current slab order (only a list build reads it, and sets it)."""
        for p in range(n):
            self.st.nl.rank[self.st.nl.slab_ids[p]] = p
        c = 0
        for i in range(n):
            for k in range(self.st.nl.count[i]):
                if not self.st.nl.owns(i, self.st.nl.nb[i, k]):
                    c += 1
        return c

    @ti.kernel
    def apply_perm(self, n: ti.i32):
        """Slot p takes the particle of slot perm[p]: every per-particle field, the list rows
        (partner slots renumbered) and their history."""
        # all its loops are light: copies
        ti.loop_config(serialize=self.st.nl.light)
        for p in range(n):
            self.inv[self.perm[p]] = p
        ti.loop_config(serialize=self.st.nl.light)
        for p in range(n):
            q = self.perm[p]
            for fld, tmp in ti.static(self._perm_state):
                tmp[p] = fld[q]
        ti.loop_config(serialize=self.st.nl.light)
        for p in range(n):
            for fld, tmp in ti.static(self._perm_state):
                fld[p] = tmp[p]
        ti.loop_config(serialize=self.st.nl.light)
        for p in range(n):
            q = self.perm[p]
            c = self.st.nl.count[q]
            self.st.nl.count_new[p] = c
            for k in range(c):
                self.st.nl.nb_new[p, k] = self.inv[self.st.nl.nb[q, k]]
                for fld, tmp in ti.static(self._perm_rows):
                    tmp[p, k] = fld[q, k]
            for w in ti.static(range(max(self.sw.n_walls, 1))):
                for fld, tmp in ti.static(self._perm_walls):
                    tmp[p, w] = fld[q, w]
        ti.loop_config(serialize=self.st.nl.light)
        for p in range(n):
            c = self.st.nl.count_new[p]
            self.st.nl.count[p] = c
            for k in range(c):
                self.st.nl.nb[p, k] = self.st.nl.nb_new[p, k]
                for fld, tmp in ti.static(self._perm_rows):
                    fld[p, k] = tmp[p, k]
            for w in ti.static(range(max(self.sw.n_walls, 1))):
                for fld, tmp in ti.static(self._perm_walls):
                    fld[p, w] = tmp[p, w]

    def set_order(self, n: int, order):
        """Put the particles, pushed in the Simulation's order, into the slots ``order`` names
        (order[p] = the particle for slot p), as a checkpoint recorded them."""
        perm = np.zeros(self.st.capacity, dtype=np.int32)
        perm[:n] = order
        self.perm.from_numpy(perm)
        self.apply_perm(n)
        self.sort_slabs(n)  # as reorder leaves them


def _like(f, cap: int):
    """A field of ``cap`` elements of ``f``'s kind and dtype (scratch for a per-particle field)."""
    if isinstance(f, ti.MatrixField):
        return ti.Vector.field(f.n, f.dtype, cap)
    return ti.field(f.dtype, cap)
