"""List rebuilds and the memory order of the device slots (mixed into
:class:`~taichi_dem.engine.Engine`; the fields are the Engine's).

A rebuild carries each pair's contact history from its old list row to its new one
(:meth:`Renumbering.remap_history`); in the half lists a pair may change rows between builds
(its owner may become the other particle), so the partner's old row is searched too.

Memory order: at every list build the slots are renumbered in cell order (the coloured list:
slab by slab), so that the rows walked one after another and a particle's partners lie close in
memory (:meth:`Renumbering.reorder`; ``order[slot]`` is the Simulation's index, which is what
every host-side array uses). On the settled 10k bed this made a step 14 % (one thread) and 10 %
(two) faster.
"""

import numpy as np
import taichi as ti

from .contact import EPSD


class Renumbering:
    """Mixed into :class:`~taichi_dem.engine.Engine`: :meth:`rebuild` (a list build with its
    history carried over and the slots renumbered), :meth:`reorder`, :meth:`set_order`."""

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
        ti.loop_config(serialize=self.nl.light)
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
        # all its loops are light: copies
        ti.loop_config(serialize=self.nl.light)
        for p in range(n):
            self.inv[self.perm[p]] = p
        for fld, tmp in ti.static(self._perm_state):
            ti.loop_config(serialize=self.nl.light)
            for p in range(n):
                tmp[p] = ti.cast(fld[self.perm[p]], tmp.dtype)
            ti.loop_config(serialize=self.nl.light)
            for p in range(n):
                fld[p] = ti.cast(tmp[p], fld.dtype)
        ti.loop_config(serialize=self.nl.light)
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
        ti.loop_config(serialize=self.nl.light)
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
