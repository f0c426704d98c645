"""taichi_dem.runtime: Taichi's per-node source text built once with the same strings, and a case process that
keeps its Taichi program only while it is on the CPU, started by init_once with the same arguments, and small."""
import pytest

from taichi_dem import runtime


def test_memoized_source_info_gives_taichis_own_text(ti_cpu, monkeypatch):
    """Every text the cache hands out equals what Taichi's own method builds for that node, for a ti.func
    inlined twice, a multi-line loop and an if; a compile error still names the file, the line and the spot."""
    import taichi as ti
    from taichi.lang.ast import ast_transformer_utils as utils

    assert runtime.memoize_source_info() and runtime.memoize_source_info()  # idempotent
    memo = utils.ASTTransformerContext.get_pos_info
    assert memo.memoized and not getattr(memo.original, "memoized", False)
    seen = []

    def checked(self, node):
        text = memo(self, node)
        assert text == memo.original(self, node)
        seen.append(text)
        return text

    monkeypatch.setattr(utils.ASTTransformerContext, "get_pos_info", checked)
    x = ti.field(ti.f64, 8)

    @ti.func
    def twice(v):
        return 2.0 * v

    @ti.kernel
    def k(a: ti.f64) -> ti.f64:
        s = 0.0
        for i in range(8):
            x[i] = twice(a) + twice(
                i)
            if x[i] > 3.0:
                s += x[i]
        return s

    assert k(1.0) == pytest.approx(sum(2.0 + 2.0 * i for i in range(8) if 2.0 + 2.0 * i > 3.0))
    assert len(seen) > 20 and len(set(seen)) < len(seen)  # the func's nodes came twice: served from the cache

    @ti.kernel
    def bad() -> ti.f64:
        return undefined_name_here + 1.0  # noqa: F821

    with pytest.raises(ti.TaichiCompilationError) as err:
        bad()
    msg = str(err.value)
    assert __file__ in msg and "undefined_name_here" in msg and "^^^" in msg


def test_init_once_keeps_the_program_only_while_it_may(monkeypatch):
    import taichi as ti

    calls = []
    monkeypatch.setattr(runtime, "init", lambda arch, **kw: calls.append((arch, kw)) or ti)
    monkeypatch.setattr(runtime, "_ONCE", {})
    monkeypatch.setattr(runtime, "resident_bytes", lambda: 100)
    runtime.init_once("cpu", log_level="warn")
    runtime.init_once("cpu", log_level="warn")  # same program, same arguments, small: kept
    assert len(calls) == 1
    runtime.init_once("cpu", log_level="error")  # other options: a new program
    runtime.init_once("cpu", keep_below=50, log_level="error")  # past the memory budget
    assert len(calls) == 3
    monkeypatch.setattr(runtime, "resident_bytes", lambda: None)  # the system does not say: start anew
    runtime.init_once("cpu", log_level="error")
    assert len(calls) == 4
    monkeypatch.setattr(runtime, "current_program", lambda: object())  # someone called ti.init since
    monkeypatch.setattr(runtime, "resident_bytes", lambda: 100)
    runtime.init_once("cpu", log_level="error")
    assert len(calls) == 5
    runtime.init_once("gpu", log_level="error")
    runtime.init_once("gpu", log_level="error")  # a GPU's memory is not the process's: always anew
    assert len(calls) == 7


def test_resident_bytes_reads_this_process():
    import numpy as np

    before = runtime.resident_bytes()
    if before is None:
        pytest.skip("this system does not report resident memory")
    block = np.ones(64 * 2**20 // 8)  # 64 MiB, touched
    assert runtime.resident_bytes() > before + 32 * 2**20 and block[-1] == 1.0
