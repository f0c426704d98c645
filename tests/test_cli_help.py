"""Every ``taichi-dem`` subcommand (and every ``bench`` benchmark) prints its ``--help``.

argparse expands ``%`` in help strings only when the help is printed, so a stray "0.3 %" parses
fine and breaks ``--help`` alone: format each parser's help.
"""

import argparse

import pytest

from taichi_dem.cli import build_parser


def _parsers(parser, path=()):
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _parsers(sub, path + (name,))


PARSERS = list(_parsers(build_parser()))


def test_every_subcommand_is_reached():
    names = {p[0] for p, _ in PARSERS if len(p) == 1}
    assert {"spread", "study", "fit", "optimize", "settle", "bench"} <= names
    benchmarks = ("throughput", "accuracy", "stress", "sleep", "knobs", "cutoffs")
    assert {("bench", b) for b in benchmarks} <= {p for p, _ in PARSERS}


@pytest.mark.parametrize("path,parser", PARSERS, ids=[" ".join(p) or "taichi-dem" for p, _ in PARSERS])
def test_help_formats(path, parser):
    text = parser.format_help()
    assert text.startswith("usage:")
    if path == ("spread",):  # the flags in the paper's units say so
        assert "mm/s" in text and "µm" in text


def test_sigterm_takes_the_ctrl_c_path(monkeypatch):
    """A kill (SIGTERM) reaches the command as KeyboardInterrupt, so the code that writes a spreading run's
    checkpoint on Ctrl-C runs for it too; the command exits 143 and the old handler is back."""
    import os
    import signal
    import time

    from taichi_dem import cli
    from taichi_dem.scenes import spread_cli

    saved = []

    def killed(args):
        try:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(30)
        except KeyboardInterrupt:
            saved.append(True)
            raise
        return 0

    monkeypatch.setattr(spread_cli, "_main", killed)
    before = signal.getsignal(signal.SIGTERM)
    t0 = time.perf_counter()
    assert cli.main(["spread"]) == 128 + signal.SIGTERM
    assert saved == [True] and time.perf_counter() - t0 < 10
    assert signal.getsignal(signal.SIGTERM) is before
