"""Raw step throughput of the batched engine (a benchmark, not a test): a thin wrapper of ``mjx-walker bench``.

Usage: python benchmarks/throughput.py [--batches 1 64 512] [--seconds 1.0] [--precision float32]
Prints one row per batch size (compile and run timed apart) and writes benchmarks/results/<date>-<device>.json.
For the full comparison (sweep end to end, MuJoCo C on all cores, MJX on CPU by core count) run
``mjx-walker bench --sweep fig5 --cpu-devices 1 4 16`` (see README, "Performance").
"""

import sys

from mjx_walker.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "--mujoco-c", "0", *sys.argv[1:]]))
