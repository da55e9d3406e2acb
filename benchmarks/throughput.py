"""Batched controller throughput: ``python benchmarks/throughput.py [--json FILE] ...``.

The same as ``jexo bench throughput``; every option of that command is accepted here.
"""

import sys

from jexo.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "throughput", *sys.argv[1:]]))
