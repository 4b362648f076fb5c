"""The engine against an earlier one: marginal cost per realisation of ``mcsim run``, interleaved.

    python benchmarks/engine_history.py [--base d621e3f] [--case taxi-60] [--n1 500] [--n2 4000] [--rounds 3] [--validate]

The earlier engine is the project at commit ``--base`` (``git archive`` into a temporary
folder, run from there with its own kernels, compiled once before the timing). Each round runs
``mcsim run CASE --n N1`` and ``--n N2`` with both engines in turn, as separate processes on
the same machine; the marginal cost per realisation is ``(T(N2) - T(N1)) / (N2 - N1)``, so
start-up, preparation and output writing cancel, and the ratio of the two engines' marginal
costs is reported per round. ``--validate`` also times the README's main job (``mcsim
validate``, warm) with this checkout. Results go to ``benchmarks/results/engine-history-DATE.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)


def _timed(tree: str, args: list[str], cwd: str) -> float:
    """Wall time of ``python -m mcsim ARGS`` with the package of ``tree``."""
    env = dict(os.environ, PYTHONPATH=tree)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "mcsim", *args], cwd=cwd, env=env, check=True, capture_output=True)
    return time.perf_counter() - t0


def marginal_costs(base: str, case: str, n1: int, n2: int, rounds: int, seed: int = 1) -> dict:
    with tempfile.TemporaryDirectory(prefix="mcsim-base-") as tmp:
        tree = os.path.join(tmp, "tree")
        os.makedirs(tree)
        archive = subprocess.run(["git", "-C", ROOT, "archive", base], check=True, capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", tree], input=archive, check=True)
        engines = {"base": tree, "head": ROOT}
        run = ["run", case, "--seed", str(seed), "-o", os.path.join(tmp, "out.h5")]

        def once(name: str, n: int) -> float:
            out = os.path.join(tmp, "out.h5")
            if os.path.exists(out):
                os.remove(out)
            return _timed(engines[name], [*run, "--n", str(n)], tmp)

        for name in engines:  # kernels compiled and cached before any timing
            once(name, 64)
        rows = []
        for _ in range(rounds):
            row = {}
            for name in engines:
                t1, t2 = once(name, n1), once(name, n2)
                row[name] = {"t_n1_s": t1, "t_n2_s": t2, "marginal_ms": 1e3 * (t2 - t1) / (n2 - n1)}
            row["speedup"] = row["base"]["marginal_ms"] / row["head"]["marginal_ms"]
            rows.append(row)
    ratios = [r["speedup"] for r in rows]
    return {"base": base, "case": case, "n1": n1, "n2": n2, "rounds": rows, "speedup_min": min(ratios), "speedup_max": max(ratios)}


def validate_seconds(rounds: int = 3) -> list[float]:
    """Wall time of the README's main job, ``mcsim validate``, with this checkout (warm)."""
    out = []
    with tempfile.TemporaryDirectory(prefix="mcsim-validate-") as tmp:
        for k in range(rounds + 1):
            t = _timed(ROOT, ["validate", "-o", os.path.join(tmp, f"v{k}")], tmp)
            if k:  # the first compiles and caches what the others load
                out.append(t)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", default="d621e3f")
    ap.add_argument("--case", default="taxi-60")
    ap.add_argument("--n1", type=int, default=500)
    ap.add_argument("--n2", type=int, default=4000)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--validate", action="store_true")
    a = ap.parse_args()
    from mcsim.cli.bench import record_results

    res = marginal_costs(a.base, a.case, a.n1, a.n2, a.rounds)
    for k, r in enumerate(res["rounds"]):
        print(
            f"round {k + 1}: {a.base} {r['base']['marginal_ms']:.3f} ms, this checkout {r['head']['marginal_ms']:.3f} ms "
            f"per realisation: {r['speedup']:.2f} x"
        )
    if a.validate:
        res["validate_s"] = validate_seconds()
        print("mcsim validate (warm): " + ", ".join(f"{t:.1f} s" for t in res["validate_s"]))
    print(json.dumps({k: v for k, v in res.items() if k != "rounds"}))
    print(record_results(res, "engine-history", os.path.join(HERE, "results")))


if __name__ == "__main__":
    main()
