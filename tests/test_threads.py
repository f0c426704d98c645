"""The tests that assert what several Taichi threads do (marked ``threads``: the CPU team, slabs run in
parallel, the one-thread driver against the parallel kernels bit for bit), in a process with two threads.
The suite's own processes run one thread each (conftest), where those tests skip."""
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_thread_tests_pass_on_two_threads():
    env = dict(os.environ, TI_CPU_MAX_NUM_THREADS="2", MPLBACKEND="Agg")
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-m", "threads", "-rs",
                           "tests/test_engine.py", "tests/test_sleep.py"],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=1200)
    tail = proc.stdout[-3000:] + proc.stderr[-2000:]
    assert proc.returncode == 0, tail
    last = proc.stdout.strip().splitlines()[-1]
    assert "skipped" not in last and "deselected" in last, tail  # every marked test ran, on two threads
    assert int(last.split(" passed")[0].split()[-1]) >= 11, tail
