"""ParaView output (VTK XML PolyData + PVD time series) and atomic checkpoints, plain numpy.

Role
----
Writes what a run leaves on disk: particle snapshots that ParaView opens directly (``.vtp``, one vertex
per particle with per-point arrays), a ``.pvd`` collection that turns the snapshots into a time series,
an outline of the roller for the same scene (``write_roller_vtp``), and ``.npz`` checkpoints. Every file
is written atomically: the data go to a temporary file in the same directory, which is flushed, fsynced
and then ``os.replace``-d over the target. An interrupted write (an exception, Ctrl-C, a kill) therefore
leaves either the old file or the new one, never half of one; a temporary file left by a hard kill is
named ``.<name>.<random>.tmp`` and can be deleted. Nothing here imports Taichi.

Units and conventions
---------------------
SI: positions and radii in metres, velocities in m/s, time in seconds; ``z`` is vertical and the roller
axis is along ``y``. Arrays are written as given (float32 stays Float32, float64 stays Float64; bool as
UInt8), little-endian.

VTK details
-----------
``write_vtp`` writes ``<VTKFile type="PolyData" version="1.0" header_type="UInt64">`` with one Piece:
``Points`` (N x 3), ``Verts`` (connectivity 0..N-1, offsets 1..N, Int64) and ``PointData`` holding
``radius`` (the active scalars, so a Glyph filter with "Scale Array = radius" and scale factor 2 draws
the spheres at true size) and every keyword array: (N,) becomes a scalar, (N, k) an array of k
components (velocity (N, 3) becomes a vector). With ``encoding="binary"`` (the default) each
DataArray is ``format="binary"``: base64 of [UInt64 byte count][raw little-endian data], encoded in one
piece, as VTK itself writes uncompressed inline data. ``encoding="ascii"`` writes plain text
(``repr``-exact for floats). ``time=`` adds a ``TimeValue`` field that ParaView reads.
"""
from __future__ import annotations

import base64
import contextlib
import json
import os
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

__all__ = [
    "write_vtp",
    "write_roller_vtp",
    "PVDWriter",
    "SnapshotSeries",
    "save_npz_atomic",
    "load_npz",
    "atomic_write",
    "write_text_atomic",
]

_VTK_TYPES = {  # (numpy kind, item size) -> VTK type name
    ("f", 4): "Float32", ("f", 8): "Float64",
    ("i", 1): "Int8", ("i", 2): "Int16", ("i", 4): "Int32", ("i", 8): "Int64",
    ("u", 1): "UInt8", ("u", 2): "UInt16", ("u", 4): "UInt32", ("u", 8): "UInt64",
}


# --------------------------------------------------------------------------------------------
# atomic files
# --------------------------------------------------------------------------------------------
@contextlib.contextmanager
def atomic_write(path, mode="wb"):
    """Open a temporary file next to ``path``; on a clean exit fsync it and ``os.replace`` it over
    ``path``. On any exception (KeyboardInterrupt too) the temporary file is removed and ``path``
    is left as it was."""
    path = Path(path)
    directory = path.parent if str(path.parent) else Path(".")
    directory.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=directory, prefix=f".{path.name}.", suffix=".tmp")
    try:
        # mkstemp makes the file 0600; give it the mode a plain open() would (or the old file's)
        try:
            perm = os.stat(path).st_mode & 0o7777
        except FileNotFoundError:
            perm = 0o666 & ~_umask()
        os.chmod(tmp, perm)
        with os.fdopen(fd, mode) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    _fsync_dir(directory)


def _umask():
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _fsync_dir(directory):
    """Make the rename durable (best effort; not every platform can open a directory)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_text_atomic(path, text):
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    with atomic_write(path, "w") as fh:
        fh.write(text)


def save_npz_atomic(path, *, compress=False, meta=None, **arrays):
    """Save ``arrays`` to the ``.npz`` file ``path`` atomically (the name is used exactly as given).

    ``meta``: an optional JSON-serialisable dict (configuration, step counter, RNG state as lists...)
    stored as a string and returned by :func:`load_npz` under ``"meta"``. Object arrays are refused,
    so the file loads without pickle.
    """
    if "__meta_json__" in arrays:
        raise ValueError("arrays: the name '__meta_json__' is reserved")
    out = {}
    for name, value in arrays.items():
        a = np.asarray(value)
        if a.dtype == object:
            raise ValueError(f"{name}: object arrays cannot be checkpointed (convert to numbers or pass via meta)")
        out[name] = a
    if meta is not None:
        out["__meta_json__"] = np.array(json.dumps(meta, sort_keys=True))
    saver = np.savez_compressed if compress else np.savez
    with atomic_write(path, "wb") as fh:
        saver(fh, **out)


def load_npz(path):
    """Load a file written by :func:`save_npz_atomic` into a dict of arrays (plus ``"meta"``)."""
    with np.load(path, allow_pickle=False) as z:
        data = {k: z[k] for k in z.files}
    if "__meta_json__" in data:
        data["meta"] = json.loads(str(data.pop("__meta_json__")))
    return data


# --------------------------------------------------------------------------------------------
# VTK XML PolyData
# --------------------------------------------------------------------------------------------
def _vtk_array(a, name):
    a = np.asarray(a)
    if a.dtype == np.bool_:
        a = a.astype(np.uint8)
    vtk = _VTK_TYPES.get((a.dtype.kind, a.dtype.itemsize))
    if vtk is None:
        raise ValueError(f"{name}: dtype {a.dtype} has no VTK type (use float, int or bool arrays)")
    return a.astype(a.dtype.newbyteorder("<"), copy=False), vtk


def _data_array(parent, name, a, encoding, components=None):
    a, vtk = _vtk_array(a, name)
    attrs = {"type": vtk, "Name": name, "format": encoding}
    ncomp = components if components is not None else (1 if a.ndim == 1 else int(np.prod(a.shape[1:])))
    if ncomp != 1:
        attrs["NumberOfComponents"] = str(ncomp)
    el = ET.SubElement(parent, "DataArray", attrs)
    flat = np.ascontiguousarray(a).reshape(-1)
    if encoding == "binary":
        raw = flat.tobytes()
        header = np.array([len(raw)], dtype="<u8").tobytes()
        el.text = base64.b64encode(header + raw).decode("ascii")
    else:
        if flat.dtype.kind == "f":
            el.text = " ".join(repr(float(v)) for v in flat)
        else:
            el.text = " ".join(str(int(v)) for v in flat)
    return el


def _polydata_xml(points, *, verts=None, lines=None, point_data=None, active_scalars=None, time=None,
                  encoding="binary"):
    if encoding not in ("binary", "ascii"):
        raise ValueError(f"encoding: must be 'binary' or 'ascii', got {encoding!r}")
    n = points.shape[0]
    root = ET.Element("VTKFile", {"type": "PolyData", "version": "1.0", "byte_order": "LittleEndian",
                                  "header_type": "UInt64"})
    poly = ET.SubElement(root, "PolyData")
    if time is not None:
        fd = ET.SubElement(poly, "FieldData")
        _data_array(fd, "TimeValue", np.array([float(time)]), encoding)
        fd[-1].set("NumberOfTuples", "1")
    n_verts = 0 if verts is None else len(verts[1])
    n_lines = 0 if lines is None else len(lines[1])
    piece = ET.SubElement(poly, "Piece", {"NumberOfPoints": str(n), "NumberOfVerts": str(n_verts),
                                          "NumberOfLines": str(n_lines), "NumberOfStrips": "0",
                                          "NumberOfPolys": "0"})
    pd_attrs = {"Scalars": active_scalars} if active_scalars else {}
    pd = ET.SubElement(piece, "PointData", pd_attrs)
    for name, arr in (point_data or {}).items():
        _data_array(pd, name, arr, encoding)
    ET.SubElement(piece, "CellData")
    pts = ET.SubElement(piece, "Points")
    _data_array(pts, "Points", points, encoding, components=3)
    for tag, cells in (("Verts", verts), ("Lines", lines)):
        if cells is None or len(cells[1]) == 0:
            continue  # a cell type with no cells is left out, as VTK's own writer does
        el = ET.SubElement(piece, tag)
        _data_array(el, "connectivity", np.asarray(cells[0], dtype=np.int64), encoding)
        _data_array(el, "offsets", np.asarray(cells[1], dtype=np.int64), encoding)
    ET.indent(root, space=" ")
    return '<?xml version="1.0"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def write_vtp(path, position, radius, *, encoding="binary", time=None, **point_data):
    """Write particles as VTK XML PolyData vertices with per-point arrays (see the module docstring).

    ``position`` (N, 3) m; ``radius`` (N,) m; each keyword is a point array of length N, e.g.
    ``velocity=(N, 3)``, ``material=(N,)`` ints, ``charge=(N,)``. ``encoding``: "binary" or "ascii".
    ``time``: stored as the ``TimeValue`` field. Returns the path written.
    """
    pos = np.asarray(position)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise ValueError(f"position: expected shape (N, 3), got {pos.shape}")
    if pos.dtype.kind != "f":
        pos = pos.astype(np.float64)
    n = pos.shape[0]
    data = {"radius": np.asarray(radius)}
    for name, value in point_data.items():
        if name in data:
            raise ValueError(f"{name}: given twice")
        data[name] = np.asarray(value)
    for name, value in data.items():
        if value.ndim == 0 or value.shape[0] != n:
            raise ValueError(f"{name}: expected {n} rows (one per particle), got shape {value.shape}")
    ids = np.arange(n, dtype=np.int64)
    text = _polydata_xml(pos, verts=(ids, ids + 1), point_data=data, active_scalars="radius", time=time,
                         encoding=encoding)
    write_text_atomic(path, text)
    return Path(path)


def roller_outline(centre_x, centre_z, radius, y0, y1, *, angle=0.0, n=96, n_axial=12):
    """Points and polylines of a roller outline: end circles at y0 and y1, ``n_axial`` lines along the
    axis, and one spoke per end from the axis to the surface at the rotation ``angle`` (rad, measured
    from +x towards +z). Returns ``(points (M, 3), connectivity, offsets)``."""
    th = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    ring = np.stack([centre_x + radius * np.cos(th), np.zeros(n), centre_z + radius * np.sin(th)], axis=1)
    pts, conn, offs = [], [], []
    base = 0
    for y in (y0, y1):
        r = ring.copy()
        r[:, 1] = y
        pts.append(r)
        conn.append(np.r_[np.arange(n), 0] + base)  # closed circle
        offs.append(len(np.concatenate(conn)))
        base += n
    for k in np.unique(np.linspace(0, n, min(n_axial, n), endpoint=False).astype(int)):
        conn.append(np.array([k, n + k]))
        offs.append(len(np.concatenate(conn)))
    tip = np.array([centre_x + radius * np.cos(angle), 0.0, centre_z + radius * np.sin(angle)])
    for y in (y0, y1):
        pts.append(np.array([[centre_x, y, centre_z], [tip[0], y, tip[2]]]))
        conn.append(np.array([base, base + 1]))
        offs.append(len(np.concatenate(conn)))
        base += 2
    return np.concatenate(pts), np.concatenate(conn).astype(np.int64), np.asarray(offs, dtype=np.int64)


def write_roller_vtp(path, centre_x, centre_z, radius, y0, y1, *, angle=0.0, n=96, encoding="binary",
                     time=None):
    """Write the roller (a cylinder with its axis along y) as a PolyData outline (polylines), m and rad.

    Open it next to the particle series; a ``.pvd`` of these files moves the roller in time.
    """
    pts, conn, offs = roller_outline(centre_x, centre_z, radius, y0, y1, angle=angle, n=n)
    text = _polydata_xml(pts, lines=(conn, offs), time=time, encoding=encoding)
    write_text_atomic(path, text)
    return Path(path)


# --------------------------------------------------------------------------------------------
# PVD time series
# --------------------------------------------------------------------------------------------
class PVDWriter:
    """A ``.pvd`` collection, rewritten atomically on every :meth:`add`.

    Entries are ``(time, file, part)``; file names are stored relative to the ``.pvd``'s directory, so
    the run folder can be moved. ``PVDWriter(path, append=True)`` reads an existing collection and goes
    on from it (for a resumed run; :meth:`truncate` drops frames written after the checkpoint).
    """

    def __init__(self, path, *, append=False):
        self.path = Path(path)
        self.entries: list[tuple[float, str, int]] = []
        if append and self.path.exists():
            root = ET.parse(self.path).getroot()
            for ds in root.iter("DataSet"):
                self.entries.append((float(ds.get("timestep")), ds.get("file"), int(ds.get("part", "0"))))
        self._write()

    def _rel(self, filename):
        f = Path(filename)
        if f.is_absolute():
            try:
                return f.relative_to(self.path.parent.resolve()).as_posix()
            except ValueError:
                return os.path.relpath(f, self.path.parent.resolve())
        return f.as_posix()

    def add(self, time, filename, part=0):
        """Add a frame (``filename`` relative to the .pvd's folder, or absolute) and rewrite the file."""
        self.entries.append((float(time), self._rel(filename), int(part)))
        self._write()

    def truncate(self, after_time):
        """Drop frames with time > ``after_time`` and rewrite the file."""
        self.entries = [e for e in self.entries if e[0] <= after_time]
        self._write()

    def _write(self):
        root = ET.Element("VTKFile", {"type": "Collection", "version": "0.1", "byte_order": "LittleEndian"})
        coll = ET.SubElement(root, "Collection")
        for t, f, part in self.entries:
            ET.SubElement(coll, "DataSet", {"timestep": repr(t), "group": "", "part": str(part), "file": f})
        ET.indent(root, space=" ")
        write_text_atomic(self.path, '<?xml version="1.0"?>\n' + ET.tostring(root, encoding="unicode") + "\n")

    def __len__(self):
        return len(self.entries)


class SnapshotSeries:
    """Numbered ``.vtp`` snapshots plus their ``.pvd`` in one folder: ``<prefix>_000000.vtp``, ...

    ``write(time, position, radius, **point_data)`` writes the next frame and adds it to
    ``<prefix>.pvd``. ``roller=(centre_x, centre_z, radius, y0, y1, angle)`` on a call also writes
    ``<prefix>_roller_000000.vtp`` into a second collection ``<prefix>_roller.pvd``.
    """

    def __init__(self, directory, prefix="particles", *, encoding="binary", append=False):
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.prefix = prefix
        self.encoding = encoding
        self.pvd = PVDWriter(self.directory / f"{prefix}.pvd", append=append)
        self.roller_pvd = None
        self.count = len(self.pvd)
        if append and (self.directory / f"{prefix}_roller.pvd").exists():
            self.roller_pvd = PVDWriter(self.directory / f"{prefix}_roller.pvd", append=True)

    def write(self, time, position, radius, *, roller=None, **point_data):
        name = f"{self.prefix}_{self.count:06d}.vtp"
        write_vtp(self.directory / name, position, radius, encoding=self.encoding, time=time, **point_data)
        self.pvd.add(time, name)
        if roller is not None:
            if self.roller_pvd is None:
                self.roller_pvd = PVDWriter(self.directory / f"{self.prefix}_roller.pvd")
            cx, cz, rr, y0, y1, *rest = roller
            rname = f"{self.prefix}_roller_{self.count:06d}.vtp"
            write_roller_vtp(self.directory / rname, cx, cz, rr, y0, y1, angle=rest[0] if rest else 0.0,
                             encoding=self.encoding, time=time)
            self.roller_pvd.add(time, rname)
        self.count += 1
        return self.directory / name

    def truncate(self, after_time):
        """Forget frames later than ``after_time`` (their files are overwritten as the run goes on)."""
        self.pvd.truncate(after_time)
        if self.roller_pvd is not None:
            self.roller_pvd.truncate(after_time)
        self.count = len(self.pvd)
