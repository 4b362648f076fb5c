"""Run `mcsim bench --memory --pem` and keep its JSON in benchmarks/results/ with the machine's name."""

import datetime
import json
import os
import platform
import sys

from mcsim.bench import format_table, run_bench

if __name__ == "__main__":
    res = run_bench(memory="--no-memory" not in sys.argv, pem="--no-pem" not in sys.argv)
    res["machine"] = {
        "processor": platform.processor() or platform.machine(),
        "cores": os.cpu_count(),
        "python": platform.python_version(),
    }
    res["date"] = datetime.date.today().isoformat()
    out = os.path.join(os.path.dirname(__file__), "results", f"bench-{res['date']}.json")
    os.makedirs(os.path.dirname(out), exist_ok=True)
    with open(out, "w") as fh:
        json.dump(res, fh, indent=2)
    print(format_table(res))
    print(f"-> {out}")
