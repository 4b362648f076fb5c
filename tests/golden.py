"""The golden numbers: every command path's result file, held to the numbers it gave when they
were recorded.

Each entry runs one command path (Monte Carlo on every built-in case, the adaptive and unilateral
kernels, covariances, trajectories, crossings and batches, the exact and published closed forms,
the pseudo-excitation method by both propagations and for every PSD family, a profile file) and
writes its result file. Two records hold it:

* ``tests/data/golden.h5``: the numbers themselves, every dataset and every attribute that
  records the numbers (not the circumstances: time, versions, wall time, digests). A float
  dataset is compared value by value within :data:`RTOL` of its *scale*: per channel the peak of
  the row (for a mean and its band: the peak of ``|mean|`` plus the peak standard deviation,
  since a mean is a position within the response), for every other dataset its own peak.
  Another CPU's BLAS kernels move the last bits of eigenvectors and matrix products; the largest
  such difference measured is about 1e-10 of a peak (a lightly damped wing mode's phase drifting
  over 40 s, ``docs/engine.md``), and :data:`RTOL` sits between that and the 1e-9 change a test
  must see. Integers, strings and non-finite positions are compared exactly.
* ``tests/data/golden.json``: SHA-256 digests of the same files, per machine signature (library
  versions and the BLAS kernel family threadpoolctl reports): where this machine's signature is
  recorded, every bit is checked too.

Storage: a float dataset is kept as integers of ``2**-BITS`` of its scale (the rounding this
adds, at most ``2**-(BITS + 1)`` of the scale, is far below :data:`RTOL`), differenced along its
last axis and compressed; a confidence band is kept as its difference from the band that Student
t and chi-square give from the stored mean, variance and count, so it costs almost nothing and is
checked against those textbook formulas (scipy), not against the project's own.

Random streams: Monte Carlo and profile entries depend on NumPy's normal stream, which NumPy does
not promise to keep across versions. The store holds a fingerprint of the stream; where the
stream differs, those entries cannot be compared and are skipped, saying why; with
``MCSIM_GOLDEN_STRICT=1`` (CI, whose environment is pinned by ``.ci/constraints.txt``) a skip, or
any library version other than the recorded ones, is a failure. LAPACK and FFT results change
across versions and CPUs at the rounding level only, which the tolerance absorbs (wing mode shapes
are normalised to a unit tip, so no sign flips).

``python tests/golden.py`` re-records both files (only when the numbers are meant to change,
saying so in the commit); ``python tests/golden.py --digests`` adds this machine's digests of
unchanged numbers (run it once per ``OPENBLAS_CORETYPE`` family to extend the bitwise check).
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import tempfile
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
NUMBERS = os.path.join(HERE, "data", "golden.h5")
DIGESTS = os.path.join(HERE, "data", "golden.json")
RTOL = 5e-10  # of a dataset's scale (module docstring)
BITS = 40  # stored resolution: 2**-40 of the scale
STRICT = "MCSIM_GOLDEN_STRICT"

# attributes that record the circumstances of a run, not its numbers
_CIRCUMSTANCES = {
    "created",
    "wall_time",
    "mcsim_version",
    "numpy_version",
    "scipy_version",
    "h5py_version",
    "python_version",
    "content_sha256",
    "digest_scheme",
    "attrs_sha256",
}
# attributes that measure rounding itself: their value is noise at the level they report, so
# they are held below a bound instead of to their recorded value
_ROUNDING_MEASURES = {"modal_reconstruction_error": 1e-10, "quadrature_changes": 1e-6}
# datasets that label the numbers (indices, units): compared, not hashed (as when the digests began)
_LABELS = {"channel_units", "realisation", "trajectory", "trace", "cov2/t2"}
_MEAN_LIKE = ("mean", "mean_lo", "mean_hi")
LARGEST: dict = {}  # label -> (largest relative difference, where), filled by the tests


@dataclass(frozen=True)
class Entry:
    make: Callable[[str], None]  # writes the entry's result file at the path given
    random: bool  # its numbers come from NumPy's normal stream


# ------------------------------------------------------------------------------------------
# the entries


def _short(name: str, duration: float = 2.0):
    from mcsim import load_case

    return load_case(name, {"duration": duration})


def entries() -> dict:
    """``{label: Entry}``."""
    from mcsim import builtin_case_names, load_case, paper_case_names
    from mcsim.analytic import analytic_statistics, pem_statistics
    from mcsim.engine import make_plan, run_ensemble
    from mcsim.roughness.profiles import write_profiles

    out = {}
    for name in builtin_case_names():  # the paper's gear and the oleo strut

        def mc(path, name=name):
            # the whole run, recorded every 0.1 s: the stored numbers stay small
            run_ensemble(make_plan(load_case(name), n=32, seed=3, output_dt=0.1), workers=2).to_hdf5(path)

        out[f"mc/{name}"] = Entry(mc, random=True)
        if name not in paper_case_names():
            continue  # pem is the linear gear's closed form

        def pem(path, name=name):
            pem_statistics(
                _short(name), channels=["z1.disp", "z2.acc", "wingL.3.acc", "tyre.force", "runway.contact.disp", "wingL.root_moment"]
            ).to_hdf5(path)

        out[f"pem/{name}"] = Entry(pem, random=False)

    def mc_oleo_adaptive(path):
        case = load_case("landing-1.2-oleo", {"duration": 1.0})
        plan = make_plan(case, n=8, seed=6, method="dopri54", contact="unilateral", channels=["z1.disp", "strut.force", "tyre.force"])
        run_ensemble(plan, workers=2).to_hdf5(path)

    out["mc/landing-1.2-oleo-unilateral-dopri54"] = Entry(mc_oleo_adaptive, random=True)

    def mc_control(path):
        from mcsim.analytic import control_reference

        case = load_case("taxi-60-oleo", {"duration": 1.0})
        plan = make_plan(case, n=48, seed=7, channels=["z1.acc", "tyre.force", "wingL.root_moment"], control_variate="auto", batches=3)
        run_ensemble(plan, workers=2, control_reference=control_reference(plan)).to_hdf5(path)

    out["mc/taxi-60-oleo-control"] = Entry(mc_control, random=True)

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

    out["mc/taxi-60-cov-traj"] = Entry(mc_extras, random=True)

    def mc_crossings(path):
        plan = make_plan(
            load_case("taxi-60", {"duration": 2.0}),
            n=64,
            seed=13,
            channels=["z1.disp", "z1.vel", "wingL.1.disp", "wingL.1.vel"],
            crossings=[("z1.disp", 2e-3), ("wingL.1.disp", 1e-2)],
            rate_dt=0.1,
            batches=2,
        )
        run_ensemble(plan, workers=2).to_hdf5(path)

    out["mc/taxi-60-crossings-batches"] = Entry(mc_crossings, random=True)

    def mc_unilateral(path):
        case = load_case("landing-1.2", {"duration": 3.0, "aircraft": {"strut_damping": 1e4}})
        run_ensemble(make_plan(case, n=32, seed=5, contact="unilateral"), workers=2).to_hdf5(path)

    out["mc/landing-unilateral"] = Entry(mc_unilateral, random=True)

    def mc_adaptive(path):
        case = load_case("taxi-60", {"duration": 0.4})
        run_ensemble(
            make_plan(case, n=4, seed=2, method="dopri54", contact="unilateral", channels=["z1.disp", "z2.acc", "tyre.force"]),
            workers=2,
        ).to_hdf5(path)

    out["mc/taxi-60-dopri54"] = Entry(mc_adaptive, random=True)

    for method in ("rk3", "heun2", "rk6"):

        def mc_tab(path, method=method):
            case = load_case("taxi-40", {"duration": 1.0, "dt": 5e-4})
            run_ensemble(make_plan(case, n=16, seed=4, method=method), workers=1).to_hdf5(path)

        out[f"mc/taxi-40-{method}"] = Entry(mc_tab, random=True)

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
        run_ensemble(make_plan(case, n=32, seed=9, output_dt=0.05), workers=2).to_hdf5(path)

    out["mc/takeoff-iso-patch"] = Entry(mc_iso_patch, random=True)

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

        out[f"analytic/taxi-60-frozen-{method}"] = Entry(closed, random=False)

    def published_variable(path):
        case = load_case("takeoff-1.6", {**frozen, "duration": 3.0, "motion": {"speed_kmh": 30.0}})
        analytic_statistics(case, "published", channels=["z1.disp", "z2.acc", "tyre.force"]).to_hdf5(path)

    out["analytic/takeoff-frozen-published"] = Entry(published_variable, random=False)

    def pem_runs(path):
        case = load_case("taxi-80", {"duration": 1.0, "runway": {"n_modes": 80}})
        pem_statistics(case, channels=["z1.disp", "tyre.force", "runway.contact.disp"], cov_pairs=["z1.disp:tyre.force"]).to_hdf5(path)

    out["pem/taxi-80-runs"] = Entry(pem_runs, random=False)

    def pem_iso(path):
        case = load_case("taxi-60", {"duration": 2.0, "profile": {"psd": {"kind": "iso8608"}}})
        pem_statistics(case, channels=["z1.disp", "z2.acc", "tyre.force"], cov2_pairs=["z1.disp:z1.disp"], cov2_dt=0.5).to_hdf5(path)

    out["pem/taxi-60-iso"] = Entry(pem_iso, random=False)

    def profiles(path):
        write_profiles(load_case("landing-0.9"), path, count=4, seed=8, length=300.0, slope=True)

    out["profiles/landing-0.9"] = Entry(profiles, random=True)
    return out


def compute(label: str, folder: str) -> str:
    """Run entry ``label``; returns the path of its result file in ``folder``."""
    path = os.path.join(folder, label.replace("/", "_") + ".h5")
    entries()[label].make(path)
    return path


# ------------------------------------------------------------------------------------------
# reading a result file


def read(path: str) -> tuple[dict, dict]:
    """``(datasets, attrs)`` of an HDF5 file: every dataset by its path (strings decoded), and
    every attribute of the root but the circumstances of the run."""
    import h5py

    data = {}

    def visit(name, obj):
        if isinstance(obj, h5py.Dataset):
            v = obj[()]
            if isinstance(v, np.ndarray) and v.dtype.kind in "OS":
                v = np.array([x.decode() if isinstance(x, bytes) else str(x) for x in v.ravel()], dtype=object).reshape(v.shape)
            data[name] = v
            for key, a in obj.attrs.items():  # the datasets' own attributes (units, names)
                if key not in ("sha256", "attrs_sha256", "DIMENSION_LIST", "REFERENCE_LIST", "CLASS", "NAME"):
                    data[f"{name}@{key}"] = _plain(a)

    with h5py.File(path, "r") as f:
        f.visititems(visit)
        attrs = {k: _plain(v) for k, v in f.attrs.items() if k not in _CIRCUMSTANCES}
    return data, attrs


def _plain(v):
    """An attribute as plain Python data (JSON-ready)."""
    if isinstance(v, bytes):
        return v.decode()
    if isinstance(v, np.ndarray):
        return [x.decode() if isinstance(x, bytes) else x for x in v.tolist()]
    if isinstance(v, np.generic):
        return v.item()
    return v


def _is_float(v) -> bool:
    return isinstance(v, np.ndarray) and v.dtype.kind == "f"


def _sibling(name: str, other: str) -> str:
    head, _, _ = name.rpartition("/")
    return f"{head}/{other}" if head else other


def _peak(a: np.ndarray, axis=None) -> np.ndarray:
    finite = np.where(np.isfinite(a), np.abs(a), 0.0)
    if axis is None:
        return np.full((1,) * a.ndim, finite.max(initial=0.0))
    others = tuple(k for k in range(a.ndim) if k != axis)
    return finite.max(axis=others, keepdims=True, initial=0.0)


def scale(name: str, data: dict) -> np.ndarray:
    """The scale dataset ``name`` of a file is compared against (module docstring), broadcastable
    to the dataset."""
    a = data[name]
    n_ch = len(data["channels"]) if "channels" in data and name.count("/") == 0 else None
    if n_ch and a.ndim >= 2 and a.shape[0] == n_ch:
        axis = 0
    elif n_ch and a.ndim == 3 and a.shape[1] == n_ch:
        axis = 1
    else:
        axis = None
    s = _peak(a, axis)
    base = name.rpartition("/")[2]
    var = _sibling(name, "var")
    if base in _MEAN_LIKE and var in data and data[var].shape == a.shape:
        s = _peak(data[_sibling(name, "mean")], axis) + np.sqrt(_peak(data[var], axis))
    whole = _peak(a).item()
    return np.where(s > 0, s, whole if whole > 0 else 1.0)


def _band_prediction(name: str, data: dict):
    """The Student-t / chi-square band the file's mean, variance and count give (scipy, the
    textbook formulas), or None where ``name`` is no band of a top-level statistic."""
    from scipy import stats

    if name not in ("mean_lo", "mean_hi", "var_lo", "var_hi") or "n_realizations" not in data:
        return None
    n = int(data["n_realizations"])
    if n < 2:
        return None
    mean, var = data["mean"], data["var"]
    if name.startswith("mean"):
        half = stats.t.ppf(0.975, n - 1) * np.sqrt(var / n)
        return mean - half if name == "mean_lo" else mean + half
    q = stats.chi2.ppf(0.975 if name == "var_lo" else 0.025, n - 1)
    return (n - 1) * var / q


# ------------------------------------------------------------------------------------------
# the stored numbers


def _primary_first(names) -> list:
    """Bands after the statistics they are predicted from."""
    return sorted(names, key=lambda n: (n in ("mean_lo", "mean_hi", "var_lo", "var_hi"), n))


def _encode(value: np.ndarray, s: np.ndarray, pred) -> tuple[np.ndarray, np.ndarray]:
    """``(stored integers, the value they decode to)``."""
    finite = np.isfinite(value)
    r = np.where(finite, value - (0.0 if pred is None else pred), 0.0)
    q = np.rint(r / s * 2.0**BITS).astype(np.int64)
    return (np.diff(q, axis=-1, prepend=0) if q.ndim else q), _decode(q, s, pred, value, finite)


def _decode(q, s, pred, value=None, finite=None):
    out = q * (s / 2.0**BITS) + (0.0 if pred is None else pred)
    if finite is not None and not finite.all():
        out[~finite] = value[~finite]
    return out


def store(group, data: dict, attrs: dict) -> None:
    """Write one file's :func:`read` into an HDF5 group (the encoding of the module docstring).

    A band is predicted from the *decoded* mean and variance, so that decoding repeats the very
    prediction (near a zero variance, the square root would magnify the variance's rounding)."""
    import h5py

    group.attrs["attrs"] = json.dumps(attrs, sort_keys=True)
    group.attrs["dataset_attrs"] = json.dumps({k: v for k, v in data.items() if "@" in k}, sort_keys=True)
    decoded: dict = {}
    for name in _primary_first(k for k in data if "@" not in k):
        v = data[name]
        if not _is_float(v):
            if isinstance(v, np.ndarray) and v.dtype.kind == "O":
                group.create_dataset(name, data=v.astype(str).astype(object), dtype=h5py.string_dtype())
            else:
                group.create_dataset(name, data=v)
            group[name].attrs["kind"] = "exact"
            decoded[name] = v
            continue
        s = scale(name, data)
        pred = _band_prediction(name, decoded)
        stored, decoded[name] = _encode(v, s, pred)
        ds = group.create_dataset(name, data=stored, compression="gzip", compression_opts=9, shuffle=True)
        ds.attrs["kind"] = "float"
        ds.attrs["scale"] = s
        ds.attrs["predicted"] = pred is not None
        finite = np.isfinite(v)
        if not finite.all():
            ds.attrs["nonfinite_at"] = np.flatnonzero(~finite)
            ds.attrs["nonfinite"] = v[~finite]


def load(group) -> tuple[dict, dict, dict]:
    """``(datasets, attrs, scales)`` stored by :func:`store`."""
    import h5py

    found: dict = {}

    def visit(name, obj):  # returns None: a value would stop the walk
        if isinstance(obj, h5py.Dataset):
            found[name] = obj

    group.visititems(visit)
    data, scales = {}, {}
    for name in _primary_first(found):
        ds = found[name]
        v = ds[()]
        if ds.attrs["kind"] == "exact":
            if isinstance(v, np.ndarray) and v.dtype.kind in "OS":
                v = np.array([x.decode() if isinstance(x, bytes) else str(x) for x in v.ravel()], dtype=object).reshape(v.shape)
            data[name] = v
            continue
        s = ds.attrs["scale"]
        q = np.cumsum(v, axis=-1) if v.ndim else v
        value = _decode(q, s, _band_prediction(name, data) if ds.attrs["predicted"] else None)
        if "nonfinite_at" in ds.attrs:
            flat = value.reshape(-1)
            flat[ds.attrs["nonfinite_at"]] = ds.attrs["nonfinite"]
        data[name] = value
        scales[name] = s
    data.update(json.loads(group.attrs["dataset_attrs"]))
    return data, json.loads(group.attrs["attrs"]), scales


@dataclass
class Comparison:
    """What :func:`compare` found: the problems (empty: the numbers hold) and the largest
    relative difference of any float value, with where it is."""

    problems: list
    worst: float
    where: str


def _attr_problem(key: str, now, then) -> str | None:
    if key in _ROUNDING_MEASURES:
        bound = _ROUNDING_MEASURES[key]
        values = np.abs(np.atleast_1d(np.asarray(now, dtype=float)))
        return None if np.all(values <= bound) else f"attribute {key} = {now!r} exceeds {bound:g}"
    if isinstance(then, float) and isinstance(now, float):
        ok = now == then or abs(now - then) <= RTOL * max(abs(then), abs(now))
        return None if ok else f"attribute {key}: {now!r} != {then!r}"
    return None if now == then else f"attribute {key}: {str(now)[:80]!r} != {str(then)[:80]!r}"


def compare(path: str, stored: tuple) -> Comparison:
    """Compare the result file at ``path`` with its stored numbers."""
    now, now_attrs = read(path)
    then, then_attrs, scales = stored
    problems = []
    for missing in sorted(set(then) ^ set(now)):
        problems.append(f"dataset {missing} {'missing' if missing in then else 'not in the record'}")
    for key in sorted(set(then_attrs) | set(now_attrs)):
        if key not in then_attrs or key not in now_attrs:
            problems.append(f"attribute {key} {'missing' if key in then_attrs else 'not in the record'}")
            continue
        p = _attr_problem(key, now_attrs[key], then_attrs[key])
        if p:
            problems.append(p)
    worst, where = 0.0, ""
    for name in sorted(set(then) & set(now)):
        a, b = now[name], then[name]
        if name not in scales:
            same = np.array_equal(np.asarray(a), np.asarray(b)) if isinstance(a, np.ndarray) else a == b
            if not same:
                problems.append(f"dataset {name} differs")
            continue
        if a.shape != b.shape:
            problems.append(f"dataset {name} has shape {a.shape}, recorded {b.shape}")
            continue
        fa, fb = np.isfinite(a), np.isfinite(b)
        if not (np.array_equal(fa, fb) and np.array_equal(a[~fa], b[~fb], equal_nan=True)):
            problems.append(f"dataset {name}: non-finite values moved")
            continue
        rel = np.abs(np.where(fa, a - b, 0.0)) / scales[name]
        k = int(np.argmax(rel)) if rel.size else 0
        r = float(rel.reshape(-1)[k]) if rel.size else 0.0
        if r > worst:
            worst, where = r, f"{name} at {np.unravel_index(k, rel.shape) if rel.ndim else ()}"
        if r > RTOL:
            problems.append(f"dataset {name}: {r:.3g} of its scale at {np.unravel_index(k, rel.shape)} (tolerance {RTOL:g})")
    return Comparison(problems, worst, where)


def stored_numbers() -> dict:
    """Every entry's stored numbers, ``{label: (datasets, attrs, scales)}``."""
    import h5py

    with h5py.File(NUMBERS, "r") as f:
        return {key.replace("|", "/"): load(group) for key, group in f["entries"].items()}  # labels hold no "|"


# ------------------------------------------------------------------------------------------
# the random stream's fingerprint


def stream_sample() -> np.ndarray:
    """Normal draws of two realisations' streams, as every Monte Carlo and profile entry draws them."""
    from mcsim.roughness.sampler import trace_generator

    return np.stack([trace_generator(k, s).standard_normal(2048) for k, s in ((0, 3), (7, 11))])


def stream_matches() -> bool:
    """NumPy draws the recorded normal stream (to rounding: a libm's last bit in the tails)."""
    import h5py

    with h5py.File(NUMBERS, "r") as f:
        recorded = f["stream_sample"][()]
    now = stream_sample()
    return bool(np.all(np.abs(now - recorded) <= 1e-12 * np.maximum(1.0, np.abs(recorded))))


# ------------------------------------------------------------------------------------------
# bitwise digests


def file_digest(path: str) -> str:
    """SHA-256 over every dataset of an HDF5 file (but the labels) and its number attributes."""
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
        for key in sorted(f.attrs):
            if key not in _CIRCUMSTANCES:
                v = f.attrs[key]
                h.update(key.encode())
                h.update(repr(v.tolist() if isinstance(v, np.ndarray) else v).encode())
    return h.hexdigest()


def versions() -> dict:
    import h5py
    import llvmlite
    import numba
    import scipy

    return {
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "numba": numba.__version__,
        "llvmlite": llvmlite.__version__,
        "h5py": h5py.__version__,
        "python": sys.version.split()[0],
    }


def blas_kernels() -> str:
    """The BLAS libraries NumPy and SciPy load and the kernel family each runs (threadpoolctl)."""
    import scipy.linalg  # noqa: F401  (loads SciPy's own BLAS)
    from threadpoolctl import threadpool_info

    np.linalg.eigh(np.eye(2))
    found = {f"{i.get('prefix')}:{i.get('internal_api')} {i.get('version')} {i.get('architecture')}" for i in threadpool_info()}
    return ", ".join(sorted(x for x in found if "blas" in x))


def machine() -> dict:
    """What the bitwise digests depend on: library versions and the BLAS kernels."""
    return {**versions(), "blas": blas_kernels()}


def recorded_versions() -> dict:
    """The library versions the stored numbers were recorded with."""
    import h5py

    with h5py.File(NUMBERS, "r") as f:
        return json.loads(f.attrs["versions"])


def recorded() -> dict:
    with open(DIGESTS) as fh:
        return json.load(fh)


def digests_here() -> dict | None:
    """The recorded digests of this machine's signature, or None."""
    sig = machine()
    for m in recorded()["machines"]:
        if m["signature"] == sig:
            return m["digests"]
    return None


# ------------------------------------------------------------------------------------------
# recording


def record(labels=None, *, digests_only: bool = False) -> None:
    """Re-record the numbers and this machine's digests of every entry, or of ``labels``.

    ``digests_only``: keep the numbers and add this machine's digests, after checking that every
    entry still agrees with the stored numbers (a new machine's bits, not new numbers).
    """
    import h5py

    labels = list(labels or entries())
    partial = set(labels) != set(entries())
    with tempfile.TemporaryDirectory() as tmp:
        paths = {label: compute(label, tmp) for label in labels}
        digests = {label: file_digest(p) for label, p in paths.items()}
        if digests_only:
            stored = stored_numbers()
            for label, p in paths.items():
                found = compare(p, stored[label])
                if found.problems:
                    raise SystemExit(f"{label}: the numbers differ from the record ({found.problems[0]}); record them first")
            state = recorded()
        else:
            with h5py.File(NUMBERS, "a" if partial and os.path.exists(NUMBERS) else "w") as f:
                group = f.require_group("entries")
                for label, p in paths.items():
                    key = label.replace("/", "|")
                    if key in group:
                        del group[key]
                    store(group.create_group(key), *read(p))
                if "stream_sample" in f:
                    del f["stream_sample"]
                f["stream_sample"] = stream_sample()
                f.attrs["rtol"] = RTOL
                f.attrs["bits"] = BITS
                f.attrs["versions"] = json.dumps(versions(), sort_keys=True)
            # new numbers void every machine's digests of them
            state = recorded() if partial and os.path.exists(DIGESTS) else {"machines": []}
            for m in state["machines"]:
                for label in labels:
                    m["digests"].pop(label, None)
    sig = machine()
    mine = next((m for m in state["machines"] if m["signature"] == sig), None)
    if mine is None:
        mine = {"signature": sig, "digests": {}}
        state["machines"].append(mine)
    mine["digests"].update(digests)
    with open(DIGESTS, "w") as fh:
        json.dump(state, fh, indent=1, sort_keys=True)
    print(f"{len(digests)} entries -> {'' if digests_only else NUMBERS + ', '}{DIGESTS} ({sig['blas']})")


if __name__ == "__main__":
    # python tests/golden.py [--digests] [LABEL ...]
    sys.path.insert(0, HERE)
    args = sys.argv[1:]
    only_digests = "--digests" in args
    record([a for a in args if a != "--digests"] or None, digests_only=only_digests)
