"""Controller step latency: ``python benchmarks/latency.py [--json FILE] [--quick] ...``.

The same as ``jexo bench latency``; every option of that command is accepted here.
"""

import sys

from jexo.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "latency", *sys.argv[1:]]))
