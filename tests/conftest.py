import os

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")
#: One Taichi CPU thread per test process (``ti.init`` reads the variable; a value already set is kept):
#: README's test command runs two pytest workers on two cores, and a worker, or a benchmark it starts, with a
#: thread per core would fight the other one for them (a tiny spreading case runs as fast on one thread as on
#: two). The tests marked ``threads`` need several threads: with one they are left to tests/test_threads.py,
#: which runs them in a process with two.
os.environ.setdefault("TI_CPU_MAX_NUM_THREADS", "1")
THREADS = int(os.environ["TI_CPU_MAX_NUM_THREADS"])


def _init_taichi():
    import taichi as ti

    from taichi_dem.runtime import init

    return init("cpu", log_level=ti.WARN)


@pytest.fixture(scope="session")
def ti_cpu():
    """Taichi initialised once per test session on the CPU with f64 default."""
    return _init_taichi()


@pytest.fixture(scope="session")
def table1(ti_cpu):
    """Paper Table 1 materials and pair parameters (SI)."""
    from taichi_dem.materials import table1_powder, table1_steel

    return table1_powder(), table1_steel()


@pytest.fixture(autouse=True)
def _private_engines(request):
    """A test that patches the engine's modules neither takes a compiled engine another test left
    (Simulation shares them) nor leaves one behind."""
    import sys

    sim_mod = sys.modules.get("taichi_dem.simulation")
    if sim_mod is None or "monkeypatch" not in request.fixturenames:
        yield
        return
    shared = sim_mod._ENGINES
    sim_mod._ENGINES = sim_mod._EnginePool()
    yield
    sim_mod._ENGINES = shared


def gpu_available():
    try:
        import taichi as ti
        return ti.lang.impl.current_cfg().arch in (ti.cuda, ti.vulkan, ti.metal)
    except Exception:
        return False


#: tests that share an expensive module-scoped fixture run on one pytest-xdist worker (``--dist
#: loadgroup``); every other test is handed out on its own. Key: the start of the test's id below tests/.
XDIST_GROUPS = {
    "test_cohesion.py": "cohesion beds",
    "test_metrics.py": "metrics bed",
    "test_oblique.py": "oblique impacts",
    "test_study_cli.py": "study cli",
    "test_study_optimize.py": "study fits",
    "test_study_rsm.py": "study fits",
    "test_study_runner.py": "study fits",
    "test_spread.py::test_tiny_two_layer": "straight spread",
    "test_spread.py::test_resumed_spread": "straight spread",
    "test_benchmarks.py::test_throughput_tiny": "500-sphere bed",
    "test_benchmarks.py::test_stress_tiny": "500-sphere bed",
    "test_benchmarks.py::test_cutoffs_tiny": "500-sphere bed",
    "test_benchmarks.py::test_sleep_tiny": "tiny spreads",
    "test_benchmarks.py::test_knobs_tiny": "tiny spreads",
}


#: the longest tests (and groups), handed out first so that the two workers finish together
FIRST = ("test_threads.py", "test_benchmarks.py::test_sleep_tiny", "test_benchmarks.py::test_knobs_tiny",
         "test_benchmarks.py::test_stress_tiny", "test_benchmarks.py::test_throughput_tiny",
         "test_benchmarks.py::test_cutoffs_tiny", "test_spread.py::test_tiny_two_layer",
         "test_spread.py::test_resumed_spread", "test_benchmarks.py::test_accuracy_spread",
         "test_benchmarks.py::test_compile_options", "test_benchmarks.py::test_paper_scale")


@pytest.hookimpl(tryfirst=True)  # before xdist's worker reads the marks
def pytest_collection_modifyitems(config, items):
    def _id(item):
        return item.nodeid.rpartition("tests/")[2]

    items.sort(key=lambda item: next((k for k, s in enumerate(FIRST) if _id(item).startswith(s)), len(FIRST)))
    for item in items:  # the sort is stable: the rest keep their order
        group = next((g for start, g in XDIST_GROUPS.items() if _id(item).startswith(start)), None)
        if group is not None:
            item.add_marker(pytest.mark.xdist_group(group))
        if THREADS == 1 and item.get_closest_marker("threads") is not None:
            item.add_marker(pytest.mark.skip(reason="one Taichi thread: run with two by tests/test_threads.py"))
