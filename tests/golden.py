"""Digests of the numbers the tool produces, to hold refactorings to "not a single bit changes".

Each entry runs one command path (Monte Carlo on every built-in case, the adaptive and unilateral
kernels, covariances and trajectories, the exact and published closed forms, the
pseudo-excitation method by both propagations and for every PSD family, a profile file), writes
its result file and hashes every dataset in it (name, dtype, shape and bytes). Attributes that
record the run's circumstances (time, versions, wall time) are left out; those that record its
numbers (case, step, seed) are hashed.

``python tests/golden.py`` rewrites ``tests/data/golden.json`` (only when the numbers are meant to
change, saying so in the commit); ``tests/test_golden.py`` compares against it.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import tempfile

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
STORE = os.path.join(HERE, "data", "golden.json")
_NUMERIC_ATTRS = (
    "case_toml",
    "seed",
    "dt",
    "output_dt",
    "lifted_fraction",
    "n_requested",
    "method",
    "contact",
    "wavenumber_nodes",
    "W_max",
    "quadrature_changes",
    "time_step",
    "integrator",
    "propagation",
    "quadrature",
    "modal_reconstruction_error",
)


# datasets that label the numbers rather than hold them (dimension coordinates and units, added
# after the digests were recorded): indices 0..n-1, a copy of cov2/t, the channels' units
_LABELS = {"channel_units", "realisation", "trajectory", "trace", "cov2/t2"}


def file_digest(path: str) -> str:
    """SHA-256 over every dataset of an HDF5 file (but the labels, :data:`_LABELS`) and its
    number-bearing attributes."""
    import h5py

    h = hashlib.sha256()

    def visit(name, obj):
        if isinstance(obj, h5py.Dataset) and name not in _LABELS:
            v = obj[()]
            if isinstance(v, np.ndarray) and v.dtype.kind == "O":
                v = np.array([x.decode() if isinstance(x, bytes) else str(x) for x in v.ravel()])
            v = np.ascontiguousarray(v)
            h.update(name.encode())
            h.update(str(v.dtype).encode())
            h.update(str(v.shape).encode())
            h.update(v.tobytes())

    with h5py.File(path, "r") as f:
        f.visititems(visit)
        for key in _NUMERIC_ATTRS:
            if key in f.attrs:
                v = f.attrs[key]
                h.update(key.encode())
                h.update(repr(v.tolist() if isinstance(v, np.ndarray) else v).encode())
    return h.hexdigest()


def _short(name: str, duration: float = 2.0):
    from mcsim import load_case

    return load_case(name, {"duration": duration})


def entries():
    """``{label: callable(path)}``: each writes one result file at ``path``."""
    from mcsim import builtin_case_names, load_case
    from mcsim.analytic import analytic_statistics, pem_statistics
    from mcsim.engine import make_plan, run_ensemble
    from mcsim.profiles import write_profiles

    out = {}
    for name in builtin_case_names():

        def mc(path, name=name):
            run_ensemble(make_plan(load_case(name), n=32, seed=3), workers=2).to_hdf5(path)

        out[f"mc/{name}"] = mc

        def pem(path, name=name):
            pem_statistics(
                _short(name), channels=["z1.disp", "z2.acc", "wingL.3.acc", "tyre.force", "runway.contact.disp", "wingL.root_moment"]
            ).to_hdf5(path)

        out[f"pem/{name}"] = pem

    def mc_extras(path):
        plan = make_plan(
            load_case("taxi-60", {"duration": 4.0}),
            n=40,
            seed=11,
            block=32,
            channels=["z1.*", "tyre.force", "wingR.tip.disp"],
            output_dt=0.02,
            cov_pairs=["z1.disp:tyre.force"],
            cov2_pairs=["z1.disp:z1.disp"],
            cov2_dt=0.2,
            trajectories=3,
        )
        run_ensemble(plan, workers=2).to_hdf5(path)

    out["mc/taxi-60-cov-traj"] = mc_extras

    def mc_unilateral(path):
        case = load_case("landing-1.2", {"duration": 3.0, "aircraft": {"strut_damping": 1e4}})
        run_ensemble(make_plan(case, n=32, seed=5, contact="unilateral"), workers=2).to_hdf5(path)

    out["mc/landing-unilateral"] = mc_unilateral

    def mc_adaptive(path):
        case = load_case("taxi-60", {"duration": 0.4})
        run_ensemble(
            make_plan(case, n=4, seed=2, method="dopri54", contact="unilateral", channels=["z1.disp", "z2.acc", "tyre.force"]),
            workers=2,
        ).to_hdf5(path)

    out["mc/taxi-60-dopri54"] = mc_adaptive

    for method in ("rk3", "heun2", "rk6"):

        def mc_tab(path, method=method):
            case = load_case("taxi-40", {"duration": 1.0, "dt": 5e-4})
            run_ensemble(make_plan(case, n=16, seed=4, method=method), workers=1).to_hdf5(path)

        out[f"mc/taxi-40-{method}"] = mc_tab

    def mc_iso_patch(path):
        case = load_case(
            "takeoff-1.8",
            {
                "duration": 5.0,
                "runway": {"n_modes": 20},
                "profile": {
                    "psd": {"kind": "iso8608", "road_class": "B"},
                    "modulation": {"shape": "patch", "factor": 2.0, "start": 105.0, "end": 115.0},
                },
            },
        )
        run_ensemble(make_plan(case, n=32, seed=9), workers=2).to_hdf5(path)

    out["mc/takeoff-iso-patch"] = mc_iso_patch

    frozen = {"runway": {"coupling": "frozen"}}
    for method in ("exact", "published"):

        def closed(path, method=method):
            analytic_statistics(
                load_case("taxi-60", {**frozen, "duration": 5.0}),
                method,
                cov_pairs=["z1.disp:z2.disp"],
                cov2_pairs=["z1.disp:z1.disp"],
                cov2_dt=0.5,
            ).to_hdf5(path)

        out[f"analytic/taxi-60-frozen-{method}"] = closed

    def published_variable(path):
        case = load_case("takeoff-1.6", {**frozen, "duration": 3.0, "motion": {"speed_kmh": 30.0}})
        analytic_statistics(case, "published", channels=["z1.disp", "z2.acc", "tyre.force"]).to_hdf5(path)

    out["analytic/takeoff-frozen-published"] = published_variable

    def pem_runs(path):
        case = load_case("taxi-80", {"duration": 1.0, "runway": {"n_modes": 80}})
        pem_statistics(case, channels=["z1.disp", "tyre.force", "runway.contact.disp"], cov_pairs=["z1.disp:tyre.force"]).to_hdf5(path)

    out["pem/taxi-80-runs"] = pem_runs

    def pem_iso(path):
        case = load_case("taxi-60", {"duration": 2.0, "profile": {"psd": {"kind": "iso8608"}}})
        pem_statistics(case, channels=["z1.disp", "z2.acc", "tyre.force"], cov2_pairs=["z1.disp:z1.disp"], cov2_dt=0.5).to_hdf5(path)

    out["pem/taxi-60-iso"] = pem_iso

    def profiles(path):
        write_profiles(load_case("landing-0.9"), path, count=4, seed=8, length=300.0, slope=True)

    out["profiles/landing-0.9"] = profiles
    return out


def compute(select=None) -> dict:
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for label, make in entries().items():
            if select and label not in select:
                continue
            path = os.path.join(tmp, label.replace("/", "_") + ".h5")
            make(path)
            out[label] = file_digest(path)
    return out


def versions() -> dict:
    import h5py
    import numba
    import scipy

    return {
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "numba": numba.__version__,
        "h5py": h5py.__version__,
        "python": sys.version.split()[0],
    }


if __name__ == "__main__":
    # python tests/golden.py [LABEL ...]: re-record everything, or only the entries named
    sys.path.insert(0, HERE)
    only = sys.argv[1:]
    digests = compute(only or None)
    if only:
        with open(STORE) as fh:
            digests = {**json.load(fh)["digests"], **digests}
    os.makedirs(os.path.dirname(STORE), exist_ok=True)
    with open(STORE, "w") as fh:
        json.dump({"versions": versions(), "digests": digests}, fh, indent=1, sort_keys=True)
    print(f"{len(digests)} digests -> {STORE}")
