"""MPC re-solve benchmark (prints figures; not a timed test).

Usage: python benchmarks/bench_mpc.py [--config config/site.example.yaml] [--json FILE] [--runs 5]
Same as `prosumer-daemon bench`.
"""

import sys

from prosumer_daemon.cli import app

if __name__ == "__main__":
    sys.exit(app(["bench", *sys.argv[1:]]))
