"""``python -m benchmarks SUBCOMMAND [options]``: see benchmarks/cli.py."""
import sys

from benchmarks.cli import main

sys.exit(main())
