"""Neighbour search on the device: uniform cell grid by counting sort, then a Verlet list.

* Cells: the box is cut into ``nc[a] = floor(L[a] / h)`` cells per axis, h ≥ the largest
  interaction range (2 r_max + skin + any cohesion range), so every partner of a particle lies
  in its 27 surrounding cells. Periodic axes wrap; with only 1–2 cells along a periodic axis the
  stencil visits each distinct cell once. A periodic length must be ≥ 2 × the search range
  (minimum image), which the Simulation checks.
* Counting sort: counts by atomic add, an exclusive prefix sum and the scatter run as serial
  loops (Taichi's PrefixSumExecutor does not run on the CPU; a serial scan over ~10⁴ cells
  costs ~20 µs), so the order inside a cell is the particle order: the list is deterministic.
* Verlet list (full by default: each pair appears in both rows, which lets force kernels
  gather without float atomics; ``half=True`` keeps only j > i for the atomic-add variant; the
  slab list keeps each pair in the row of the particle that comes first in the slab order,
  cyclically, see ``NeighborList.owns``): row i holds every j with |x_j - x_i| < r_i + r_j +
  skin, closest first (``NeighborList.sort_row``), in fixed capacity ``K`` per particle.
  Overflow is counted and reported with the first offending particle; it is never silently
  truncated. The list is rebuilt when some particle has moved more than skin/2 since the last
  build (checked by the integrator).
"""

import taichi as ti

from .status import OVERFLOW  # the bit build() returns when a row overflowed

#: least cells along the strip axis per tile of a slab (read when a list is made). Settled beds,
#: 2 threads, ns per particle-step by strip cells (rows pointing forward; Intel Xeon, 2026-12-14): 1M 72.3 (one
#: strip, 321 cells), 63.3 (160), 63.3 (107), 68.3 (64); 200k 58.0 (one strip, 143), 60.8 (71).
#: Long strips outgrow L2, short ones re-read their edges and stream in short runs
STRIP_CELLS = 100
#: below this many particles (capacity) on a CPU, the light loops of a build (counts, copies,
#: clears: a few ns per particle) run on the calling thread: handing a loop to the thread pool
#: costs ~27 us on the AMD EPYC, more than such a loop's work there. The default spreading case
#: (872 particles) rebuilt its list in 2.0 ms, 7 % of its pass (AMD EPYC, 2026-12-18)
SERIAL_LIGHT_BELOW = 8192


def on_cpu() -> bool:
    """Does the current Taichi arch run on the CPU?"""
    return ti.lang.impl.current_cfg().arch in (ti.x64, ti.arm64)


def serial_light(size: int) -> bool:
    """Run a light loop over ``size`` items serially? (on a CPU, below SERIAL_LIGHT_BELOW)"""
    return on_cpu() and size < SERIAL_LIGHT_BELOW


@ti.data_oriented
class NeighborList:
    def __init__(self, capacity: int, max_neighbors: int, lo, hi, periodic, cell_size: float,
                 contact_extra: float = 0.0, far_range: float = 0.0, max_far: int = 0,
                 half: bool = False, colored: bool = False, row_fields=(), row_fields_new=(),
                 awake_counts: bool = False):
        """``contact_extra``: gap added to r_i + r_j + skin (the vdW cutoff); ``far_range`` > 0 also
        builds a second, history-free list of all j with |x_j - x_i| < far_range (charges).
        ``colored`` (with ``half``): also group the particles in slabs for the slab list's force loop.
        ``row_fields`` / ``row_fields_new``: unplaced (capacity, K) fields that go with the list's
        slots (the contact history), placed beside ``nb`` / ``nb_new`` so an entry's partner id
        and history share a cache line. ``awake_counts``: keep each particle's cell at the last
        build (``home``) and how many awake particles each cell has near it (:meth:`quiet`), for sleeping."""
        self.capacity = int(capacity)
        self.light = serial_light(self.capacity)  # serialize the light loops (SERIAL_LIGHT_BELOW)
        self.K = int(max_neighbors)
        self.lo = tuple(float(v) for v in lo)
        self.L = tuple(float(h - l) for l, h in zip(lo, hi))
        self.inv_L = tuple(1.0 / L for L in self.L)
        self.periodic = tuple(bool(p) for p in periodic)
        self.nc = tuple(max(1, int(L // cell_size)) for L in self.L)
        self.h = tuple(L / n for L, n in zip(self.L, self.nc))
        self.n_cells = self.nc[0] * self.nc[1] * self.nc[2]
        self.light_cells = serial_light(self.n_cells)
        self.cell_start = ti.field(ti.i32, shape=self.n_cells + 1)
        self.cell_fill = ti.field(ti.i32, shape=self.n_cells)
        self.cell_of = ti.field(ti.i32, shape=self.capacity)
        self.sorted_ids = ti.field(ti.i32, shape=self.capacity)
        # rows slot by slot in memory ([K][capacity] of (id, row fields), indexed [i, k]): rows
        # are walked in slot order, so slot k of consecutive particles shares cache lines and
        # pages, where a particle-major row would touch a new page every few particles
        self.nb = ti.field(ti.i32)       # current list
        ti.root.dense(ti.j, self.K).dense(ti.i, self.capacity).place(self.nb, *row_fields)
        self.count = ti.field(ti.i32, shape=self.capacity)
        self.nb_new = ti.field(ti.i32)   # list being built
        ti.root.dense(ti.j, self.K).dense(ti.i, self.capacity).place(self.nb_new, *row_fields_new)
        self.count_new = ti.field(ti.i32, shape=self.capacity)
        self.contact_extra = float(contact_extra)
        self.half = bool(half)  # half list: row i holds only j > i as built (each pair once)
        self.far = far_range > 0.0
        self.far_range = float(far_range)
        self.K_far = int(max_far)
        if self.far:
            self.nb_far = ti.field(ti.i32, shape=(self.capacity, self.K_far))
            self.count_far = ti.field(ti.i32, shape=self.capacity)
        self.colored = bool(colored)
        if self.colored:
            self._init_slabs()
        self.overflow_particle = ti.field(ti.i32, shape=())
        self.overflow_count = ti.field(ti.i32, shape=())
        self.awake_counts = bool(awake_counts)
        if self.awake_counts:
            self.home = ti.field(ti.i32, shape=self.capacity)  # cell at the last build (set_home)
            # awake particles whose home is this cell or one of its 8 neighbours in x and y
            self.awake_near = ti.field(ti.i32, shape=self.n_cells)

    def _init_slabs(self):
        """Slabs across the axis with the most cells, one cell (the list range) thick, so every
        partner of a particle in slab s is in slab s - 1, s or s + 1 (positions at the last
        build; across the seam of a periodic axis too).

        Tiles: a long slab is cut along the larger of the other two axes (the strip axis) into
        ``n_strips`` strips of at least STRIP_CELLS cells, so that a force pass can walk strip by
        strip across the slabs with a few tiles' data in a core's cache (see
        ``StepBody.slab_pass``). Inside a slab the particles go strip by strip, and inside a strip
        its first cell layer (along the strip axis), the layers between and its last layer, each
        in cell order: ``sub_start[(s n_strips + b) 3 + r]`` is where part r (0 first layer, 1
        middle, 2 last layer) of tile (s, b) begins. Only the end layers touch the next strips.
        With one strip every particle is in the middle part (the slab in plain cell order)."""
        best = (0, 1)
        for a, c in enumerate(self.nc):
            if c > best[1]:
                best = (a, c)
        self.slab_axis, self.n_slabs = best
        others = [a for a in range(3) if a != self.slab_axis]
        self.strip_axis = max(others, key=lambda a: (self.nc[a], -a))
        self.strip_cells_total = self.nc[self.strip_axis]
        self.n_strips = max(1, self.strip_cells_total // max(3, int(STRIP_CELLS)))
        self.strip_periodic = self.periodic[self.strip_axis] and self.n_strips > 1
        self.n_keys = self.n_slabs * self.n_strips * 3
        self.slab_start = ti.field(ti.i32, shape=self.n_slabs + 1)
        self.sub_start = ti.field(ti.i32, shape=self.n_keys + 1)
        self.sub_fill = ti.field(ti.i32, shape=self.n_keys)
        self.slab_of = ti.field(ti.i32, shape=self.capacity)
        self.key_of = ti.field(ti.i32, shape=self.capacity)
        self.slab_ids = ti.field(ti.i32, shape=self.capacity)
        self.rank = ti.field(ti.i32, shape=self.capacity)  # place in the slab order (set_rank)
        # the last slab of a periodic slab axis (of more than 2): it owns its pairs with slab 0
        self.seam_slab = self.n_slabs - 1 if self.periodic[self.slab_axis] and self.n_slabs > 2 else -1

    @ti.func
    def slab_key(self, x):
        """(slab, tile part key) of a position (see :meth:`_init_slabs`)."""
        c = self.cell_coords(x)
        s = c[ti.static(self.slab_axis)]
        q = s * 3 + 1
        if ti.static(self.n_strips > 1):
            nb = ti.static(self.strip_cells_total)
            ns = ti.static(self.n_strips)
            cb = c[ti.static(self.strip_axis)]
            b = (cb * ns) // nb
            first = (b * nb + ns - 1) // ns  # first cell of strip b: ceil(b nb / ns)
            last = ((b + 1) * nb + ns - 1) // ns - 1
            r = 1
            if cb == first:
                r = 0
            elif cb == last:
                r = 2
            q = (s * ns + b) * 3 + r
        return s, q

    @ti.func
    def tile(self, s, b):
        """Places [lo, hi) in ``slab_ids`` of tile (s, b)."""
        t = s * ti.static(self.n_strips) + b
        return self.sub_start[3 * t], self.sub_start[3 * t + 3]

    @ti.func
    def tile_body(self, s, b):
        """The part of tile (s, b) that no row of a later strip touches (rows point forward in
        the slab order, see ``StepBody.slab_pass``): without its last layer unless b is the last
        strip (strip b + 1 of slab s - 1 touches it), and without its first layer in strip 0 of
        a periodic strip axis (the last strip of slab s - 1 touches it)."""
        t = s * ti.static(self.n_strips) + b
        lo = self.sub_start[3 * t]
        hi = self.sub_start[3 * t + 3]
        if ti.static(self.strip_periodic):
            if b == 0:
                lo = self.sub_start[3 * t + 1]
        if b < ti.static(self.n_strips - 1):
            hi = self.sub_start[3 * t + 2]
        return lo, hi

    @ti.func
    def tile_part(self, s, b, r):
        """Places of part r of tile (s, b)."""
        q = (s * ti.static(self.n_strips) + b) * 3 + r
        return self.sub_start[q], self.sub_start[q + 1]

    @ti.func
    def owns(self, i, j):
        """Does the pair (i, j) belong in row i? Rows point forward, cyclically: in a slab to the
        particle ranked later (:attr:`rank`), across slabs to the next slab, and across the
        seam of a periodic slab axis from the last slab to slab 0. So a row reaches only its
        own slab and the next, and each particle's sums come from its own slab and the one
        before (with two slabs on a periodic axis each is before the other: rank decides)."""
        take = self.rank[j] > self.rank[i]
        if ti.static(self.seam_slab >= 0):
            s_i = self.slab_of[i]
            s_j = self.slab_of[j]
            if s_i == 0 and s_j == ti.static(self.seam_slab):
                take = False
            elif s_i == ti.static(self.seam_slab) and s_j == 0:
                take = True
        return take

    @ti.kernel
    def sort_slabs(self, n: ti.i32, x_ref: ti.template()):
        """Counting sort of the particles by slab and tile part (:meth:`_init_slabs`) of their
        build-time position ``x_ref`` (serial scan and stable scatter: particle order inside a
        part, deterministic)."""
        ti.loop_config(serialize=self.light)
        for q in range(self.n_keys):
            self.sub_fill[q] = 0
        ti.loop_config(serialize=self.light)
        for i in range(n):
            s, q = self.slab_key(x_ref[i])
            self.slab_of[i] = s
            self.key_of[i] = q
            ti.atomic_add(self.sub_fill[q], 1)
        ti.loop_config(serialize=True)
        for q in range(self.n_keys):
            if q == 0:
                self.sub_start[0] = 0
            self.sub_start[q + 1] = self.sub_start[q] + self.sub_fill[q]
            self.sub_fill[q] = 0
        ti.loop_config(serialize=self.light)
        for s in range(self.n_slabs + 1):
            self.slab_start[s] = self.sub_start[s * ti.static(3 * self.n_strips)]
        ti.loop_config(serialize=True)
        for i in range(n):
            q = self.key_of[i]
            self.slab_ids[self.sub_start[q] + self.sub_fill[q]] = i
            self.sub_fill[q] += 1

    @ti.kernel
    def cell_major(self, n: ti.i32, perm: ti.template()):
        """perm[p] = the particle at place p in cell order (the last build's counting sort)."""
        ti.loop_config(serialize=self.light)
        for q in range(n):
            perm[q] = self.sorted_ids[q]

    @ti.kernel
    def set_rank(self, n: ti.i32, by_cell: ti.i32):
        """rank[i] = the place of particle i in the slab order (:meth:`sort_slabs`'s keys of the
        positions just binned), inside a tile part in cell order (``by_cell``, the order
        :meth:`slab_major` renumbers to) or in particle order (the order sort_slabs gives)."""
        ti.loop_config(serialize=self.light)
        for q in range(self.n_keys):
            self.sub_fill[q] = 0
        ti.loop_config(serialize=True)
        for p in range(n):
            i = p
            if by_cell != 0:
                i = self.sorted_ids[p]
            q = self.key_of[i]
            self.rank[i] = self.sub_start[q] + self.sub_fill[q]
            self.sub_fill[q] += 1

    @ti.kernel
    def slab_major(self, n: ti.i32, perm: ti.template()):
        """perm[p] = the particle at place p when slab by slab, tile part by tile part and, inside
        a part, in cell order (the last build's :meth:`set_rank` with ``by_cell``)."""
        ti.loop_config(serialize=self.light)
        for i in range(n):
            perm[self.rank[i]] = i

    def bytes_per_particle(self) -> float:
        return (4 * (2 + 2 * self.K + 2)) + 8.0 * self.n_cells / max(self.capacity, 1)

    @ti.func
    def min_image(self, d):
        for a in ti.static(range(3)):
            if ti.static(self.periodic[a]):
                # both centres lie in [lo, hi), so |d| < L: one compare instead of round(d / L)
                if d[a] > 0.5 * self.L[a]:
                    d[a] -= self.L[a]
                elif d[a] < -0.5 * self.L[a]:
                    d[a] += self.L[a]
        return d

    @ti.func
    def closeness(self, j, xi, ri, x: ti.template(), radius: ti.template()):
        """|x_j - x_i|² / (r_i + r_j)²: below 1 for a pair in contact."""
        d = self.min_image(x[j] - xi)
        rs = ri + ti.cast(radius[j], ti.f64)
        return d.norm_sqr() / (rs * rs)

    @ti.func
    def sort_row(self, i, m, xi, ri, x: ti.template(), radius: ti.template()):
        """Order the first m entries of row i (being built) by :meth:`closeness`, closest first
        (insertion sort, stable), so the pairs in contact come first and a force loop's
        contact test runs true, then false: a branch the CPU predicts. Rows in the order they
        were found made the settled 10k bed's step 6 % slower on one thread (105 vs 99 ns per
        particle-step), the cost of mispredicting that test."""
        for a in range(1, m):
            j = self.nb_new[i, a]
            g = self.closeness(j, xi, ri, x, radius)
            b = a
            while b > 0:
                jp = self.nb_new[i, b - 1]
                if self.closeness(jp, xi, ri, x, radius) <= g:
                    break
                self.nb_new[i, b] = jp
                b -= 1
            self.nb_new[i, b] = j

    @ti.func
    def cell_coords(self, x):
        c = ti.Vector([0, 0, 0])
        for a in ti.static(range(3)):
            c[a] = ti.min(ti.max(int(ti.floor((x[a] - self.lo[a]) / self.h[a])), 0), self.nc[a] - 1)
        return c

    @ti.func
    def cell_index(self, c):
        return (c[2] * self.nc[1] + c[1]) * self.nc[0] + c[0]

    @ti.func
    def stencil(self):
        """Offsets (lo, hi) of the 27-cell stencil per axis; a periodic axis of 1-2 cells visits
        each of its cells once."""
        lo_off = ti.Vector([-1, -1, -1])
        hi_off = ti.Vector([1, 1, 1])
        for a in ti.static(range(3)):
            if ti.static(self.periodic[a] and self.nc[a] < 3):
                lo_off[a] = 0
                hi_off[a] = self.nc[a] - 1
        return lo_off, hi_off

    @ti.func
    def neighbor_cell(self, ci, dx, dy, dz):
        """(inside the grid, index) of the cell at offset (dx, dy, dz) from cell ci, wrapped on periodic axes."""
        cc = ci + ti.Vector([dx, dy, dz])
        inside = True
        for a in ti.static(range(3)):
            if ti.static(self.periodic[a]):
                cc[a] = (cc[a] + self.nc[a]) % self.nc[a]
            elif cc[a] < 0 or cc[a] >= self.nc[a]:
                inside = False
        return inside, self.cell_index(cc)

    # ------------------------------------------------------------------ awake counts (sleeping)
    # A particle is counted awake (asleep == 0) from its list build or its wake to the drift at
    # which it falls asleep; the counts change only then (mark), so awake particles pay nothing per
    # step. Each is counted in the 3 x 3 cells (x, y) around its home; quiet reads 3 cells (z).
    @ti.func
    def set_home(self, i):
        """Particle i's cell at this build (call once the build stands, before renumbering)."""
        self.home[i] = self.cell_of[i]

    @ti.func
    def shifted(self, c, d: ti.template(), a: ti.template()):
        """Cell coordinate c + d along axis a: wrapped on a periodic axis, clamped at a closed side
        (there the edge cell stands for the missing one, counted twice: harmless for a test of zero)."""
        s = c + d
        if ti.static(self.periodic[a]):
            if s < 0:
                s += self.nc[a]
            elif s >= self.nc[a]:
                s -= self.nc[a]
        else:
            s = ti.min(ti.max(s, 0), self.nc[a] - 1)
        return s

    @ti.func
    def mark(self, i, delta):
        """Particle i woke (delta 1) or fell asleep (-1): count it in the 3 x 3 cells (x, y) around its home."""
        h = self.home[i]
        cx = h % self.nc[0]
        cy = (h // self.nc[0]) % self.nc[1]
        base = h - cy * self.nc[0] - cx
        for dy in ti.static(range(-1, 2)):
            row = base + self.shifted(cy, dy, 1) * self.nc[0]
            for dx in ti.static(range(-1, 2)):
                ti.atomic_add(self.awake_near[row + self.shifted(cx, dx, 0)], delta)

    @ti.kernel
    def count_awake(self, n: ti.i32, asleep: ti.template()):
        """Recount after a list build (homes changed): every particle with asleep == 0. One thread:
        plain adds, no contended atomics."""
        ti.loop_config(serialize=self.light_cells)
        for c in range(self.n_cells):
            self.awake_near[c] = 0
        ti.loop_config(serialize=True)
        for i in range(n):
            if asleep[i] == 0:
                self.mark(i, 1)

    @ti.func
    def quiet(self, i):
        """No awake particle has its home within the 27 cells around i's home: every partner in i's
        row (all found in those cells at the last build) sleeps."""
        h = self.home[i]
        layer = self.nc[0] * self.nc[1]
        cz = h // layer
        near = self.awake_near[h]
        for dz in ti.static((-1, 1)):
            near += self.awake_near[h + (self.shifted(cz, dz, 2) - cz) * layer]
        return near == 0

    def build(self, n: int, x, radius, skin: float, by_cell: bool = True) -> int:
        """Fill ``nb_new``/``count_new`` for the first n particles from positions x. Returns
        OVERFLOW or 0. Slab list: also sorts the particles by slab at x (:meth:`sort_slabs`)
        and ranks them in the slab order they will have (:meth:`set_rank`; ``by_cell``: the
        renumbering that follows walks each tile part in cell order), and each pair goes to the
        row :meth:`owns` names, so rows point forward in the slab order."""
        self.bin_cells(n, x)
        if self.colored:
            self.sort_slabs(n, x)
            self.set_rank(n, int(by_cell))
        return self.build_rows(n, x, radius, skin)

    @ti.kernel
    def bin_cells(self, n: ti.i32, x: ti.template()):
        """Counting sort of the particles into cells (``cell_start``, ``sorted_ids``)."""
        ti.loop_config(serialize=self.light_cells)
        for c in range(self.n_cells):
            self.cell_fill[c] = 0
        ti.loop_config(serialize=self.light)
        for i in range(n):
            c = self.cell_index(self.cell_coords(x[i]))
            self.cell_of[i] = c
            ti.atomic_add(self.cell_fill[c], 1)
        ti.loop_config(serialize=True)
        for c in range(self.n_cells):  # exclusive scan; fill reset for the scatter
            if c == 0:
                self.cell_start[0] = 0
            self.cell_start[c + 1] = self.cell_start[c] + self.cell_fill[c]
            self.cell_fill[c] = 0
        ti.loop_config(serialize=True)
        for i in range(n):  # stable scatter: particle order kept inside each cell
            c = self.cell_of[i]
            self.sorted_ids[self.cell_start[c] + self.cell_fill[c]] = i
            self.cell_fill[c] += 1

    @ti.kernel
    def build_rows(self, n: ti.i32, x: ti.template(), radius: ti.template(), skin: ti.f64) -> ti.i32:
        """The list rows from the cells of :meth:`bin_cells`. Returns OVERFLOW or 0."""
        self.overflow_count[None] = 0
        self.overflow_particle[None] = n
        for i in range(n):
            xi = x[i]
            ri = ti.cast(radius[i], ti.f64)
            ci = self.cell_coords(xi)
            cnt = 0
            cnt_far = 0
            lo_off, hi_off = self.stencil()
            for dz in range(lo_off[2], hi_off[2] + 1):
                for dy in range(lo_off[1], hi_off[1] + 1):
                    for dx in range(lo_off[0], hi_off[0] + 1):
                        inside, c = self.neighbor_cell(ci, dx, dy, dz)
                        if inside:
                            for p in range(self.cell_start[c], self.cell_start[c + 1]):
                                j = self.sorted_ids[p]
                                take = j != i
                                if ti.static(self.colored):
                                    take = self.owns(i, j)
                                elif ti.static(self.half):
                                    take = j > i
                                if take:
                                    d = self.min_image(x[j] - xi)
                                    rc = ri + ti.cast(radius[j], ti.f64) + skin + self.contact_extra
                                    d2 = d.norm_sqr()
                                    if d2 < rc * rc:
                                        if cnt < self.K:
                                            self.nb_new[i, cnt] = j
                                        cnt += 1
                                    if ti.static(self.far):
                                        if d2 < self.far_range * self.far_range:
                                            if cnt_far < self.K_far:
                                                self.nb_far[i, cnt_far] = j
                                            cnt_far += 1
            self.sort_row(i, ti.min(cnt, self.K), xi, ri, x, radius)
            if cnt > self.K:
                ti.atomic_add(self.overflow_count[None], 1)
                ti.atomic_min(self.overflow_particle[None], i)
                cnt = self.K
            self.count_new[i] = cnt
            if ti.static(self.far):
                if cnt_far > self.K_far:
                    ti.atomic_add(self.overflow_count[None], 1)
                    ti.atomic_min(self.overflow_particle[None], i)
                    cnt_far = self.K_far
                self.count_far[i] = cnt_far
        return OVERFLOW if self.overflow_count[None] > 0 else 0
