"""Run `mcsim bench --memory --pem` and keep its JSON in benchmarks/results/ with the machine's name."""

import os
import sys

from mcsim.cli.bench import format_table, record_results, run_bench

if __name__ == "__main__":
    res = run_bench(memory="--no-memory" not in sys.argv, pem="--no-pem" not in sys.argv)
    out = record_results(res, "bench", os.path.join(os.path.dirname(__file__), "results"))
    print(format_table(res))
    print(f"-> {out}")
