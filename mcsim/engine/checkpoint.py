"""Checkpoint backends: where the running fold of an ensemble is kept between blocks.

One interface (:class:`CheckpointBackend`) with an HDF5 file implementation for real runs and an
in-memory one for tests and embedding. The HDF5 checkpoint is one fletcher32 + SHA-256 file,
replaced atomically; its commit marker (``committed_chunks``) is written last, and a resume
verifies the file in full.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import tomllib

import h5py
import numba
import numpy as np
import scipy

from ..ensemble.stats import EnsembleMoments
from ..model.channels import channel_unit, product_unit
from ..support.blas import blas_threads
from ..support.digests import seal
from ..support.errors import MCSimError
from ..support.io import hdf5_output, label
from ..support.version import __version__

__all__ = ["CheckpointBackend", "HDF5Checkpoint", "MemoryCheckpoint", "SCHEMA"]

SCHEMA = "mcsim.checkpoint/1"
# counters of the work done so far, carried across a resume so that the result's totals are the
# whole run's (integration steps, and seconds spent in the fold loop)
PROGRESS = {"steps_total": 0, "wall_time": 0.0}


def _progress(progress: dict | None) -> dict:
    out = dict(PROGRESS)
    out.update({k: type(PROGRESS[k])(v) for k, v in (progress or {}).items() if k in PROGRESS})
    return out


class CheckpointBackend:
    """Keeps the state of an :class:`~mcsim.ensemble.stats.EnsembleMoments` fold for one plan."""

    def exists(self) -> bool:
        raise NotImplementedError

    def write(self, plan, acc: EnsembleMoments, progress: dict | None = None) -> None:
        """Replace the stored state with ``acc``'s (and the run's ``progress`` counters,
        :data:`PROGRESS`), all or nothing."""
        raise NotImplementedError

    def read(self, plan, acc: EnsembleMoments) -> dict:
        """Load the stored state into ``acc`` and return the progress counters stored with it;
        refuse one of another plan or a damaged one."""
        raise NotImplementedError

    def describe(self) -> str:
        return type(self).__name__


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        key = f"{prefix}.{k}" if prefix else str(k)
        if isinstance(v, dict):
            out.update(_flatten(v, key))
        else:
            out[key] = v
    return out


def _short(v) -> str:
    text = repr(v)
    return text if len(text) <= 40 else text[:37] + "..."


def plan_difference(stored_json: str, plan) -> str:
    """What differs between a stored plan and ``plan``, in one phrase naming the keys."""
    old, new = json.loads(stored_json), json.loads(plan.to_json())
    changes = []
    for key in sorted(set(old) | set(new)):
        if old.get(key) == new.get(key):
            continue
        if key == "case_toml" and key in old and key in new:
            a, b = _flatten(tomllib.loads(old[key])), _flatten(tomllib.loads(new[key]))
            for ck in sorted(set(a) | set(b)):
                if a.get(ck) != b.get(ck):
                    if ck.endswith("psd.sha256"):
                        file = b.get(ck[: -len("sha256")] + "file", a.get(ck[: -len("sha256")] + "file"))
                        changes.append(
                            f"the PSD table file {file!r} changed (sha256 {str(a.get(ck))[:12]}... then, {str(b.get(ck))[:12]}... now)"
                        )
                    else:
                        changes.append(f"case key '{ck}' was {_short(a.get(ck))}, now {_short(b.get(ck))}")
        else:
            changes.append(f"{key} was {_short(old.get(key))}, now {_short(new.get(key))}")
    shown = "; ".join(changes[:3]) + ("; ..." if len(changes) > 3 else "")
    return shown or "the plans differ"


def numerical_environment() -> dict:
    """What besides the plan changes a run's last bits: the library versions and the BLAS
    thread count the model's linear algebra runs on (pinned, :mod:`mcsim.support.blas`; it differs only
    where a BLAS cannot run that many). A resume must match it."""
    return {
        "mcsim": __version__,
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "numba": numba.__version__,
        "python": platform.python_version(),
        "blas_threads": blas_threads(),  # as the pinned computations see it (mcsim.support.blas)
    }


def environment_difference(stored_json: str) -> str | None:
    """What differs between a stored :func:`numerical_environment` and this process's, or None."""

    old, new = json.loads(stored_json), numerical_environment()
    changes = [f"{k} was {old.get(k)!r}, now {new.get(k)!r}" for k in sorted(set(old) | set(new)) if old.get(k) != new.get(k)]
    if not changes:
        return None
    hint = " (set OPENBLAS_NUM_THREADS / OMP_NUM_THREADS as for the interrupted run)" if any("blas" in c for c in changes) else ""
    return "; ".join(changes) + hint


def _state_labels(plan) -> dict:
    """Units and descriptions of the fold's state arrays (:class:`~mcsim.ensemble.stats.EnsembleMoments`):
    per channel along the channel axis, per pair along the pair axis."""
    units = [channel_unit(c) for c in plan.channels] + ["1"] * (5 * len(plan.crossings))  # crossing series: counts
    pair = lambda pairs: [product_unit(channel_unit(a), channel_unit(b)) for a, b in pairs]  # noqa: E731
    return {
        "mean": (units, "running mean, (n_out, n_ch): units per channel"),
        "m2": ([product_unit(u, u) for u in units], "running sum of squared deviations, (n_out, n_ch)"),
        "co": (pair(plan.cov_pairs) or "1", "running co-moments of the covariance pairs, (n_pairs, n_out)"),
        "co2": (pair(plan.cov2_pairs) or "1", "running co-moments of the two-time pairs"),
        "liftoff": ("1", "lifted-off realisations per output time"),
        "stops": ("1", "realisations at the oleo strut's top-out and bottoming stops per output time, (2, n_out)"),
        "stopped": ("1", "realisations that reached each stop, (2,)"),
        "status": ("1", "status per realisation (-1 not yet run)"),
        "trajectories": (units, "kept trajectories, (M, n_ch, n_out): units per channel"),
        "batch_count": ("1", "successful realisations per batch"),
        "batch_mean": (units, "running mean of each batch, (K, n_out, n_ch)"),
        "batch_m2": ([product_unit(u, u) for u in units], "running sum of squared deviations of each batch"),
        # a control twin's (mcsim.ensemble.control): Y, X in the channels' units, U, W squared
        "control_mean": ("1", "running means of (Y, X, U, W), (4, n_out, n_ch), in channel units and their squares"),
        "control_co": ("1", "running co-moments of (Y, X, U, W), (10, n_out, n_ch), pairs as mcsim.ensemble.control.PAIRS"),
        "control_batch_count": ("1", "successful realisations per batch"),
        "control_batch_mean": ("1", "running means of (Y, X, U, W) of each batch, (K, 4, n_out, n_ch)"),
        "exceed": ("1", "realisations beyond each exceedance criterion per output time, (n_crit, n_out)"),
        "exceeded": ("1", "realisations beyond each exceedance criterion at some output time, (n_crit,)"),
    }


def _payload_digest(arrays: dict, plan_json: str) -> str:
    h = hashlib.sha256(plan_json.encode())
    for k in sorted(arrays):
        v = np.ascontiguousarray(arrays[k])
        h.update(k.encode())
        h.update(str(v.dtype).encode())
        h.update(str(v.shape).encode())
        h.update(v.tobytes())
    return h.hexdigest()


def _split(acc: EnsembleMoments):
    state = acc.state()
    arrays = {k: v for k, v in state.items() if isinstance(v, np.ndarray)}
    scalars = {k: v for k, v in state.items() if not isinstance(v, np.ndarray)}
    return arrays, scalars


def _digest(arrays, scalars, plan, progress: dict) -> str:
    return _payload_digest(
        {**arrays, **{k: np.int64(v) for k, v in scalars.items()}, **{f"progress.{k}": np.float64(v) for k, v in progress.items()}},
        plan.to_json(),
    )


class HDF5Checkpoint(CheckpointBackend):
    """A checkpoint file at ``path``."""

    def __init__(self, path: str):
        self.path = os.fspath(path)

    def describe(self) -> str:
        return f"checkpoint '{self.path}'"

    def exists(self) -> bool:
        return os.path.exists(self.path)

    def write(self, plan, acc: EnsembleMoments, progress: dict | None = None) -> None:

        arrays, scalars = _split(acc)
        progress = _progress(progress)
        digest = _digest(arrays, scalars, plan, progress)
        size = float(sum(v.nbytes for v in arrays.values())) + 65536.0
        labels = _state_labels(plan)
        with hdf5_output(self.path, estimated_bytes=size, what="checkpoint", now=True) as f:
            f.attrs["schema"] = SCHEMA
            f.attrs["plan"] = plan.to_json()
            f.attrs["environment"] = json.dumps(numerical_environment(), sort_keys=True)
            for k, v in arrays.items():
                label(f.create_dataset(k, data=v, fletcher32=True, chunks=True if v.size else None), *labels[k])
            for k, v in scalars.items():
                f.attrs[k] = v
            for k, v in progress.items():
                f.attrs[f"progress.{k}"] = v
            f.attrs["sha256"] = digest
            seal(f)
            f.attrs["committed_chunks"] = scalars["chunks_done"]  # commit marker, written last
            f.flush()

    def read(self, plan, acc: EnsembleMoments) -> dict:

        path = self.path
        try:
            with h5py.File(path, "r") as f:
                if f.attrs.get("schema") != SCHEMA or "committed_chunks" not in f.attrs:
                    raise MCSimError(f"checkpoint '{path}' is incomplete or not an mcsim checkpoint")
                if f.attrs["plan"] != plan.to_json():
                    raise MCSimError(
                        f"checkpoint '{path}' belongs to a different run: {plan_difference(f.attrs['plan'], plan)}; "
                        "accepted: the same command and inputs (or delete the checkpoint to start afresh)"
                    )
                if "environment" in f.attrs:
                    changed = environment_difference(f.attrs["environment"])
                    if changed:
                        raise MCSimError(
                            f"checkpoint '{path}' was written where the numbers' last bits differ: {changed}; "
                            "accepted: resume with the same libraries and BLAS threads (or delete it to start afresh)"
                        )
                missing = [k for k in EnsembleMoments.ARRAYS if k not in f]
                if missing:
                    raise MCSimError(
                        f"checkpoint '{path}' lacks {', '.join(missing)} (an older mcsim wrote it); delete it to start afresh"
                    )
                arrays = {k: f[k][...] for k in EnsembleMoments.ARRAYS}
                scalars = {k: int(f.attrs[k]) for k in EnsembleMoments.SCALARS}
                progress = _progress({k: f.attrs[f"progress.{k}"] for k in PROGRESS if f"progress.{k}" in f.attrs})
                digest = f.attrs["sha256"]
                committed = int(f.attrs["committed_chunks"])
        except OSError as exc:
            raise MCSimError(f"checkpoint '{path}' cannot be read ({' '.join(str(exc).split())}); delete it to start afresh") from None
        if committed != scalars["chunks_done"] or _digest(arrays, scalars, plan, progress) != digest:
            raise MCSimError(f"checkpoint '{path}' fails its checksum; delete it to start afresh")
        acc.load_state({**arrays, **scalars})
        return progress


class MemoryCheckpoint(CheckpointBackend):
    """A checkpoint held in memory (copies of the state), with the same checks as the file."""

    def __init__(self):
        self._stored = None

    def describe(self) -> str:
        return "memory checkpoint"

    def exists(self) -> bool:
        return self._stored is not None

    def write(self, plan, acc: EnsembleMoments, progress: dict | None = None) -> None:
        arrays, scalars = _split(acc)
        progress = _progress(progress)
        self._stored = (
            plan.to_json(),
            {k: v.copy() for k, v in arrays.items()},
            dict(scalars),
            progress,
            _digest(arrays, scalars, plan, progress),
        )

    def read(self, plan, acc: EnsembleMoments) -> dict:
        if self._stored is None:
            raise MCSimError("resume: the memory checkpoint is empty")
        plan_json, arrays, scalars, progress, digest = self._stored
        if plan_json != plan.to_json():
            raise MCSimError(f"the memory checkpoint belongs to a different run: {plan_difference(plan_json, plan)}")
        if _digest(arrays, scalars, plan, progress) != digest:
            raise MCSimError("the memory checkpoint fails its checksum")
        acc.load_state({**{k: v.copy() for k, v in arrays.items()}, **scalars})
        return dict(progress)
