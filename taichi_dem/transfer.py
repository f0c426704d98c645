"""Copies between Taichi fields and numpy arrays, many fields in one kernel launch.

Taichi's ``Field.to_numpy`` / ``from_numpy`` compile one kernel per field (about 0.07 s each on the 2-core
machines measured), and a Simulation's ``state()``, ``checkpoint()`` and ``restore()`` read or write some
twenty fields of each new engine: a second or more of compiling per engine for copies that take
microseconds. :class:`FieldCopy` compiles one kernel per direction for a fixed tuple of fields, which are
then copied in one launch; :class:`Copies` keeps one per tuple (per engine: a shared engine compiles none).

Conventions: the fields of one FieldCopy share their first axis (particles, or the rows of the pair table)
and have at most one more (a list row's slots, a wall); an element is a scalar or a vector. Real values travel as
float64 and integers as int32, each converted back to the field's own dtype, so a copy is exact both ways
(a float64 array written to a float32 field rounds as ``astype`` does).
"""

import numpy as np
import taichi as ti
from taichi.lang.util import to_numpy_type

#: fields per kernel: each field is one iteration of an unrolled loop, below Taichi's unrolling limit (32)
FIELDS_PER_KERNEL = 24


def numpy_dtype(f):
    """The numpy dtype of field ``f``'s values."""
    return to_numpy_type(f.dtype)


def _width(f) -> int:
    """Numbers per element: 0 for a scalar field, n for an n-vector field."""
    if isinstance(f, ti.MatrixField):
        if f.ndim != 1:
            raise TypeError(f"FieldCopy: matrix fields are not supported (field of shape {f.n}x{f.m})")
        return f.n
    return 0


def _is_int(f) -> bool:
    return np.issubdtype(numpy_dtype(f), np.integer)


class FieldCopy:
    """Pull (device -> numpy) and push (numpy -> device) for ``fields``: one kernel per shape after the first
    axis and per :data:`FIELDS_PER_KERNEL` fields, compiled at its first use."""

    def __init__(self, fields):
        self.fields = tuple(fields)
        if not self.fields:
            raise ValueError("FieldCopy: no fields")
        rows = {f.shape[0] for f in self.fields if f.shape}
        if len(rows) != 1 or any(len(f.shape) not in (1, 2) for f in self.fields):
            raise ValueError(f"FieldCopy: the fields must share their first axis and have at most one more; "
                             f"got shapes {sorted({f.shape for f in self.fields})}")
        self.rows = rows.pop()
        groups = {}  # shape after the first axis -> indices of its fields, in order
        for k, f in enumerate(self.fields):
            groups.setdefault(f.shape[1:], []).append(k)
        self._parts = [(_Part([self.fields[i] for i in idx[j:j + FIELDS_PER_KERNEL]], inner),
                        idx[j:j + FIELDS_PER_KERNEL])
                       for inner, idx in groups.items() for j in range(0, len(idx), FIELDS_PER_KERNEL)]

    def pull(self, n: int | None = None) -> list:
        """The first ``n`` rows (default: all) of every field, each in its field's dtype and shape."""
        n = self.rows if n is None else int(n)
        if not 0 <= n <= self.rows:
            raise ValueError(f"FieldCopy.pull: n must be in 0..{self.rows}, got {n}")
        out = [None] * len(self.fields)
        for part, idx in self._parts:
            for i, a in zip(idx, part.pull(n)):
                out[i] = a
        return out

    def push(self, arrays):
        """Write ``arrays`` (one per field, in order) into the first ``len(a)`` rows of the fields; all
        arrays have the same number of rows and their field's shape after it."""
        arrays = [np.asarray(a) for a in arrays]
        if len(arrays) != len(self.fields):
            raise ValueError(f"FieldCopy.push: {len(self.fields)} arrays needed, got {len(arrays)}")
        n = len(arrays[0])
        if not 0 <= n <= self.rows or any(len(a) != n for a in arrays):
            raise ValueError(f"FieldCopy.push: every array needs the same number of rows, at most {self.rows}; "
                             f"got {[len(a) for a in arrays]}")
        for part, idx in self._parts:  # every shape checked before anything is written
            part.check([arrays[i] for i in idx], n)
        for part, idx in self._parts:
            part.push([arrays[i] for i in idx], n)


class _Part:
    """Up to FIELDS_PER_KERNEL fields packed as the columns of a float64 and an int32 array."""

    def __init__(self, fields, inner):
        self.inner = inner
        layout, cols = [], [0, 0]  # (field, is_int, first column, width)
        for f in fields:
            w, i = _width(f), int(_is_int(f))
            layout.append((f, bool(i), cols[i], w))
            cols[i] += max(w, 1)
        self.layout, self.cols = layout, cols
        self._pull, self._push = _kernels(tuple(layout), inner)

    def _buffers(self, n):
        shape = (n,) + self.inner
        return (np.zeros(shape + (max(self.cols[0], 1),), np.float64),
                np.zeros(shape + (max(self.cols[1], 1),), np.int32))

    def pull(self, n):
        re, it = self._buffers(n)
        if n:
            self._pull(re, it, n)
        out = []
        for f, is_int, c, w in self.layout:
            src = it if is_int else re
            a = src[..., c] if w == 0 else src[..., c:c + w]
            out.append(np.ascontiguousarray(a, dtype=numpy_dtype(f)))
        return out

    def check(self, arrays, n):
        for (f, _, _, w), a in zip(self.layout, arrays):
            want = (n,) + self.inner + ((w,) if w else ())
            if a.shape != want:
                raise ValueError(f"FieldCopy.push: an array for a field of shape {f.shape} (element width "
                                 f"{w or 1}) must have shape {want}, got {a.shape}")

    def push(self, arrays, n):
        re, it = self._buffers(n)
        for (_, is_int, c, w), a in zip(self.layout, arrays):
            dst = it if is_int else re
            if w == 0:
                dst[..., c] = a
            else:
                dst[..., c:c + w] = a
        if n:
            self._push(re, it, n)


def _kernels(layout, inner):
    """The pull and push kernels of one _Part (fields of shape (rows,) + inner)."""
    R = ti.types.ndarray(dtype=ti.f64, ndim=2 + len(inner))
    N = ti.types.ndarray(dtype=ti.i32, ndim=2 + len(inner))

    @ti.kernel
    def copy(re: R, it: N, n: ti.i32, to_fields: ti.template()):
        for I in ti.grouped(ti.ndrange(n, *inner)):
            for f, is_int, c, w in ti.static(layout):
                for d in ti.static(range(max(w, 1))):
                    if ti.static(is_int):
                        _move(f, I, it, c, d, w, to_fields)
                    else:
                        _move(f, I, re, c, d, w, to_fields)

    return (lambda re, it, n: copy(re, it, n, False)), (lambda re, it, n: copy(re, it, n, True))


@ti.func
def _move(f: ti.template(), I, buf: ti.template(), c: ti.template(), d: ti.template(), w: ti.template(),
          to_fields: ti.template()):
    """One number between element I of field f (its component d if a vector, w > 0) and column c + d of buf."""
    if ti.static(w == 0):
        if ti.static(to_fields):
            f[I] = ti.cast(buf[I, c], f.dtype)
        else:
            buf[I, c] = f[I]
    else:
        if ti.static(to_fields):
            f[I][d] = ti.cast(buf[I, c + d], f.dtype)
        else:
            buf[I, c + d] = f[I][d]


class Copies:
    """One :class:`FieldCopy` per tuple of fields, made at its first use: an owner (an engine's state)
    compiles each copy once, whichever Simulation runs on it."""

    def __init__(self):
        self._made = {}

    def of(self, fields) -> FieldCopy:
        fields = tuple(fields)
        key = tuple(id(f) for f in fields)
        got = self._made.get(key)
        if got is None:
            got = self._made[key] = (FieldCopy(fields), fields)  # the fields kept: their ids stay theirs
        return got[0]

    def pull(self, fields, n=None) -> list:
        return self.of(fields).pull(n)

    def push(self, fields, arrays):
        self.of(fields).push(arrays)
