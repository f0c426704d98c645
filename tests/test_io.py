"""ParaView output and atomic checkpoints (taichi_dem.io), read back with xml.etree and base64."""
import base64
import os
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from taichi_dem import io

_NP = {"Float32": "<f4", "Float64": "<f8", "Int8": "i1", "Int16": "<i2", "Int32": "<i4", "Int64": "<i8",
       "UInt8": "u1", "UInt16": "<u2", "UInt32": "<u4", "UInt64": "<u8"}


def decode(el, header_type="UInt64"):
    """A DataArray element back to a numpy array (binary: [byte count][data] in one base64 block)."""
    dtype = np.dtype(_NP[el.get("type")])
    ncomp = int(el.get("NumberOfComponents", "1"))
    text = (el.text or "").strip()
    if el.get("format") == "binary":
        raw = base64.b64decode(text)
        hsize = 8 if header_type == "UInt64" else 4
        nbytes = int(np.frombuffer(raw[:hsize], dtype="<u8" if hsize == 8 else "<u4")[0])
        assert len(raw) == hsize + nbytes  # the header counts exactly the data bytes
        a = np.frombuffer(raw[hsize:], dtype=dtype)
    else:
        assert el.get("format") == "ascii"
        a = np.array(text.split(), dtype=dtype) if text else np.zeros(0, dtype)
    return a.reshape(-1, ncomp) if ncomp > 1 else a


def read_vtp(path):
    root = ET.parse(path).getroot()
    assert root.get("type") == "PolyData" and root.get("byte_order") == "LittleEndian"
    ht = root.get("header_type", "UInt32")
    piece = root.find("PolyData/Piece")
    out = {"n_points": int(piece.get("NumberOfPoints")), "n_verts": int(piece.get("NumberOfVerts")),
           "n_lines": int(piece.get("NumberOfLines")), "points": decode(piece.find("Points/DataArray"), ht),
           "point_data": {}, "scalars": piece.find("PointData").get("Scalars"), "types": {}}
    for el in piece.findall("PointData/DataArray"):
        out["point_data"][el.get("Name")] = decode(el, ht)
        out["types"][el.get("Name")] = el.get("type")
    for tag in ("Verts", "Lines"):
        cells = piece.find(tag)
        if cells is not None:
            arrays = {el.get("Name"): decode(el, ht) for el in cells.findall("DataArray")}
            out[tag.lower()] = (arrays["connectivity"], arrays["offsets"])
    fd = root.find("PolyData/FieldData")
    if fd is not None:
        out["field"] = {el.get("Name"): decode(el, ht) for el in fd.findall("DataArray")}
    return out


@pytest.fixture
def particles():
    rng = np.random.default_rng(0)
    n = 257  # not a multiple of 3: base64 padding is exercised
    return {
        "position": rng.random((n, 3)) * 1e-3,
        "radius": rng.uniform(20e-6, 40e-6, n),
        "velocity": rng.normal(size=(n, 3)).astype(np.float32),
        "material": rng.integers(0, 3, n).astype(np.int32),
        "sleeping": rng.random(n) < 0.3,
        "charge": rng.normal(size=n) * 1e-15,
    }


@pytest.mark.parametrize("encoding", ["binary", "ascii"])
def test_vtp_round_trip(tmp_path, particles, encoding):
    p = particles
    path = tmp_path / "frame.vtp"
    io.write_vtp(path, p["position"], p["radius"], encoding=encoding, time=0.125, velocity=p["velocity"],
                 material=p["material"], sleeping=p["sleeping"], charge=p["charge"])
    v = read_vtp(path)
    n = p["radius"].size
    assert v["n_points"] == n and v["n_verts"] == n and v["n_lines"] == 0
    np.testing.assert_array_equal(v["points"], p["position"])
    conn, offs = v["verts"]
    np.testing.assert_array_equal(conn, np.arange(n))
    np.testing.assert_array_equal(offs, np.arange(1, n + 1))
    pd = v["point_data"]
    assert set(pd) == {"radius", "velocity", "material", "sleeping", "charge"}
    assert v["scalars"] == "radius"
    np.testing.assert_array_equal(pd["radius"], p["radius"])
    np.testing.assert_array_equal(pd["velocity"], p["velocity"])
    assert pd["velocity"].shape == (n, 3) and v["types"]["velocity"] == "Float32"
    np.testing.assert_array_equal(pd["material"], p["material"])
    assert v["types"]["material"] == "Int32"
    np.testing.assert_array_equal(pd["sleeping"], p["sleeping"].astype(np.uint8))
    np.testing.assert_array_equal(pd["charge"], p["charge"])
    assert v["field"]["TimeValue"][0] == 0.125


def test_vtp_big_endian_and_integer_positions_are_converted(tmp_path):
    pos = np.arange(12).reshape(4, 3)
    path = tmp_path / "x.vtp"
    io.write_vtp(path, pos, np.ones(4), ids=np.arange(4, dtype=">i8"))
    v = read_vtp(path)
    np.testing.assert_array_equal(v["points"], pos.astype(float))
    np.testing.assert_array_equal(v["point_data"]["ids"], np.arange(4))


def test_vtp_rejects_bad_arrays(tmp_path):
    pos = np.zeros((5, 3))
    with pytest.raises(ValueError, match="velocity"):
        io.write_vtp(tmp_path / "a.vtp", pos, np.ones(5), velocity=np.zeros((4, 3)))
    with pytest.raises(ValueError, match="position"):
        io.write_vtp(tmp_path / "a.vtp", np.zeros((5, 2)), np.ones(5))
    with pytest.raises(ValueError, match="label"):
        io.write_vtp(tmp_path / "a.vtp", pos, np.ones(5), label=np.array(list("abcde")))
    with pytest.raises(ValueError, match="encoding"):
        io.write_vtp(tmp_path / "a.vtp", pos, np.ones(5), encoding="raw")
    assert not list(tmp_path.iterdir())  # nothing, not even a temp file, was left


def test_empty_vtp(tmp_path):
    io.write_vtp(tmp_path / "e.vtp", np.zeros((0, 3)), np.zeros(0))
    v = read_vtp(tmp_path / "e.vtp")
    assert v["n_points"] == 0 and v["points"].size == 0


def test_roller_outline(tmp_path):
    cx, cz, R, y0, y1 = 5e-3, 20.2e-3, 20e-3, 0.0, 1e-3
    io.write_roller_vtp(tmp_path / "roller.vtp", cx, cz, R, y0, y1, angle=0.5, n=64)
    v = read_vtp(tmp_path / "roller.vtp")
    pts = v["points"]
    conn, offs = v["lines"]
    assert v["n_lines"] == len(offs) == 2 + 12 + 2
    starts = np.r_[0, offs[:-1]]
    circle0 = conn[starts[0]:offs[0]]
    assert circle0[0] == circle0[-1] and len(circle0) == 65  # closed
    ring = pts[circle0[:-1]]
    np.testing.assert_allclose(np.hypot(ring[:, 0] - cx, ring[:, 2] - cz), R, rtol=1e-12)
    np.testing.assert_allclose(ring[:, 1], y0)
    assert set(np.round(pts[:, 1], 12)) == {y0, y1}
    spoke = pts[conn[starts[-1]:offs[-1]]]
    tip = spoke[1] - spoke[0]
    assert np.arctan2(tip[2], tip[0]) == pytest.approx(0.5)
    assert pts[:, 2].min() == pytest.approx(cz - R)  # the lowest line (the gap) is on the outline


def test_pvd_lists_all_frames_and_rewrites_atomically(tmp_path):
    pvd = io.PVDWriter(tmp_path / "run.pvd")
    assert ET.parse(tmp_path / "run.pvd").getroot().find("Collection") is not None
    for k in range(5):
        pvd.add(0.01 * k, tmp_path / f"f_{k}.vtp")  # absolute paths are stored relative
        ds = ET.parse(tmp_path / "run.pvd").getroot().findall("Collection/DataSet")
        assert len(ds) == k + 1
    times = [float(d.get("timestep")) for d in ds]
    files = [d.get("file") for d in ds]
    assert times == [0.0, 0.01, 0.02, 0.03, 0.04]
    assert files == [f"f_{k}.vtp" for k in range(5)]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.pvd"]  # no temp files left
    again = io.PVDWriter(tmp_path / "run.pvd", append=True)
    assert len(again) == 5
    again.truncate(0.025)
    again.add(0.03, "g_3.vtp")
    ds = ET.parse(tmp_path / "run.pvd").getroot().findall("Collection/DataSet")
    assert [d.get("file") for d in ds] == ["f_0.vtp", "f_1.vtp", "f_2.vtp", "g_3.vtp"]


def test_snapshot_series(tmp_path, particles):
    p = particles
    s = io.SnapshotSeries(tmp_path / "out", "particles")
    for k in range(3):
        s.write(0.1 * k, p["position"], p["radius"], velocity=p["velocity"],
                roller=(1e-3 * k, 20.2e-3, 20e-3, 0.0, 1e-3, 0.2 * k))
    names = sorted(x.name for x in (tmp_path / "out").iterdir())
    assert names == ["particles.pvd", "particles_000000.vtp", "particles_000001.vtp", "particles_000002.vtp",
                     "particles_roller.pvd", "particles_roller_000000.vtp", "particles_roller_000001.vtp",
                     "particles_roller_000002.vtp"]
    ds = ET.parse(tmp_path / "out" / "particles.pvd").getroot().findall("Collection/DataSet")
    assert [d.get("file") for d in ds] == ["particles_000000.vtp", "particles_000001.vtp", "particles_000002.vtp"]
    r = read_vtp(tmp_path / "out" / "particles_roller_000002.vtp")
    assert r["points"][:, 0].max() == pytest.approx(2e-3 + 20e-3)
    # resume: continue after frame 1
    s2 = io.SnapshotSeries(tmp_path / "out", "particles", append=True)
    s2.truncate(0.15)
    s2.write(0.2, p["position"], p["radius"])
    ds = ET.parse(tmp_path / "out" / "particles.pvd").getroot().findall("Collection/DataSet")
    assert len(ds) == 3 and ds[-1].get("file") == "particles_000002.vtp"


# ---------------------------------------------------------------------------------------------
# checkpoints
# ---------------------------------------------------------------------------------------------
def test_npz_round_trip_with_meta(tmp_path):
    path = tmp_path / "state.ckpt"  # the name is kept as given (numpy would add .npz)
    pos = np.random.default_rng(1).random((100, 3))
    io.save_npz_atomic(path, position=pos, step=np.int64(1234), meta={"seed": 7, "config": {"vs": 0.1}})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["state.ckpt"]
    data = io.load_npz(path)
    np.testing.assert_array_equal(data["position"], pos)
    assert int(data["step"]) == 1234
    assert data["meta"] == {"seed": 7, "config": {"vs": 0.1}}
    io.save_npz_atomic(path, compress=True, position=pos)
    np.testing.assert_array_equal(io.load_npz(path)["position"], pos)
    with pytest.raises(ValueError, match="object"):
        io.save_npz_atomic(path, bad=np.array([{}, 1], dtype=object))
    with pytest.raises(ValueError, match="reserved"):
        io.save_npz_atomic(path, __meta_json__=np.zeros(1))


@pytest.mark.parametrize("exc", [RuntimeError, KeyboardInterrupt])
def test_interrupted_checkpoint_keeps_the_old_file(tmp_path, monkeypatch, exc):
    path = tmp_path / "ckpt.npz"
    old = np.arange(10.0)
    io.save_npz_atomic(path, position=old, velocity=old)
    before = path.read_bytes()
    real = np.lib.format.write_array
    calls = {"n": 0}

    def failing(*args, **kwargs):  # the second array write dies, after the first was written
        calls["n"] += 1
        if calls["n"] == 2:
            raise exc("interrupted")
        return real(*args, **kwargs)

    monkeypatch.setattr(np.lib.format, "write_array", failing)
    with pytest.raises(exc):
        io.save_npz_atomic(path, position=np.zeros(10_000), velocity=np.ones(10_000))
    assert calls["n"] == 2
    monkeypatch.undo()
    assert path.read_bytes() == before
    np.testing.assert_array_equal(io.load_npz(path)["position"], old)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ckpt.npz"]  # no temp file left


def test_atomic_write_mid_write_exception(tmp_path):
    target = tmp_path / "metrics.json"
    io.write_text_atomic(target, '{"ok": 1}')
    with pytest.raises(OSError):
        with io.atomic_write(target, "w") as fh:
            fh.write('{"half": ')
            raise OSError("disk full")
    assert target.read_text() == '{"ok": 1}'
    assert [p.name for p in tmp_path.iterdir()] == ["metrics.json"]
    # a new file in a new folder
    io.write_text_atomic(tmp_path / "sub" / "a.txt", "x")
    assert (tmp_path / "sub" / "a.txt").read_text() == "x"
    mask = os.umask(0)
    os.umask(mask)
    assert os.stat(tmp_path / "sub" / "a.txt").st_mode & 0o777 == 0o666 & ~mask  # as open() would make it
