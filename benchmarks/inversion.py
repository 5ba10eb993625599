"""Inversion benchmark (the paper's Table 3 on our policy). Same as ``unisteer bench inversion``.

    python benchmarks/inversion.py [--quick] --json docs/results/inversion.json --md docs/results/inversion.md
"""

import argparse
import sys

from unisteer.flow.commands import add_inversion_args, run_inversion

if __name__ == "__main__":
    fmt = argparse.RawDescriptionHelpFormatter
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=fmt)
    add_inversion_args(parser)
    sys.exit(run_inversion(parser.parse_args()))
