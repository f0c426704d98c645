"""Host <-> device copies of many fields in one launch (taichi_dem.transfer): exact both ways for every
dtype and shape the engine has, the same bits as Taichi's own to_numpy / from_numpy."""
import numpy as np
import pytest


@pytest.mark.parametrize("real", ["f32", "f64"])
def test_pull_and_push_are_exact_and_agree_with_taichi(ti_cpu, real):
    import taichi as ti

    from taichi_dem.transfer import FIELDS_PER_KERNEL, Copies, FieldCopy

    rdt = getattr(ti, real)
    cap, K = 40, 5
    x = ti.Vector.field(3, ti.f64, cap)
    r = ti.field(rdt, cap)
    mat = ti.field(ti.i32, cap)
    xi = ti.Vector.field(3, rdt, (cap, K))
    nb = ti.field(ti.i32, (cap, K))
    rng = np.random.default_rng(1)
    X, R = rng.normal(size=(cap, 3)), rng.normal(size=cap)  # float64: R rounds into a float32 field
    M, XI, NB = rng.integers(-3, 10**6, cap, dtype=np.int32), rng.normal(size=(cap, K, 3)), \
        rng.integers(0, cap, (cap, K), dtype=np.int32)
    copy = FieldCopy([nb, x, xi, r, mat])  # mixed shapes: one kernel per shape after the first axis
    assert len(copy._parts) == 2
    copy.push([NB, X, XI, R, M])
    ref = {f: ti.field(f.dtype, f.shape) if not isinstance(f, ti.MatrixField)
           else ti.Vector.field(3, f.dtype, f.shape) for f in (r, xi)}
    ref[r].from_numpy(R.astype(ref[r].to_numpy().dtype))
    ref[xi].from_numpy(XI.astype(ref[xi].to_numpy().dtype))
    for f, want in ((x, X), (mat, M), (nb, NB)):
        np.testing.assert_array_equal(f.to_numpy(), want)
    for f in (r, xi):  # rounding to float32 as astype (and Taichi) do
        np.testing.assert_array_equal(f.to_numpy(), ref[f].to_numpy())
    n = 17
    got = copy.pull(n)
    for f, a in zip([nb, x, xi, r, mat], got):
        assert a.dtype == f.to_numpy().dtype and a.shape == (n,) + f.to_numpy().shape[1:]
        np.testing.assert_array_equal(a, f.to_numpy()[:n])
    assert [a.shape[0] for a in copy.pull(0)] == [0] * 5
    copies = Copies()
    assert copies.of((x, r)) is copies.of((x, r)) and copies.of((r, x)) is not copies.of((x, r))
    many = [ti.field(ti.f64, cap) for _ in range(FIELDS_PER_KERNEL + 3)]  # more than one kernel's worth
    vals = [rng.normal(size=cap) for _ in many]
    FieldCopy(many).push(vals)
    for f, v in zip(many, FieldCopy(many[::-1]).pull()[::-1]):
        np.testing.assert_array_equal(v, f.to_numpy())
    for f, v in zip(many, vals):
        np.testing.assert_array_equal(f.to_numpy(), v)


def test_bad_shapes_are_refused_naming_them(ti_cpu):
    import taichi as ti

    from taichi_dem.transfer import FieldCopy

    a, b = ti.field(ti.f64, 10), ti.field(ti.f64, 12)
    with pytest.raises(ValueError, match="share their first axis"):
        FieldCopy([a, b])
    copy = FieldCopy([a, ti.Vector.field(3, ti.f64, 10)])
    with pytest.raises(ValueError, match=r"must have shape \(10, 3\), got \(10,\)"):
        copy.push([np.zeros(10), np.zeros(10)])
    with pytest.raises(ValueError, match="same number of rows"):
        copy.push([np.zeros(10), np.zeros((9, 3))])
    with pytest.raises(ValueError, match="n must be in 0..10, got 11"):
        copy.pull(11)


def test_a_refused_push_writes_nothing(ti_cpu):
    import taichi as ti

    from taichi_dem.transfer import FieldCopy

    a, b = ti.field(ti.f64, 6), ti.field(ti.i32, (6, 4))  # two kernels: one per shape after the first axis
    with pytest.raises(ValueError, match=r"must have shape \(6, 4\)"):
        FieldCopy([a, b]).push([np.ones(6), np.ones((6, 3), np.int32)])
    assert not a.to_numpy().any() and not b.to_numpy().any()
