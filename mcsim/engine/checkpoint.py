"""Checkpoint backends: where the running fold of an ensemble is kept between blocks.

One interface (:class:`CheckpointBackend`) with an HDF5 file implementation for real runs and an
in-memory one for tests and embedding. The HDF5 checkpoint is one fletcher32 + SHA-256 file,
replaced atomically; its commit marker (``committed_chunks``) is written last, and a resume
verifies the file in full.
"""

from __future__ import annotations

import hashlib
import os

import numpy as np

from ..errors import MCSimError
from ..stats import EnsembleMoments

__all__ = ["CheckpointBackend", "HDF5Checkpoint", "MemoryCheckpoint", "SCHEMA"]

SCHEMA = "mcsim.checkpoint/1"


class CheckpointBackend:
    """Keeps the state of an :class:`~mcsim.stats.EnsembleMoments` fold for one plan."""

    def exists(self) -> bool:
        raise NotImplementedError

    def write(self, plan, acc: EnsembleMoments) -> None:
        """Replace the stored state with ``acc``'s, all or nothing."""
        raise NotImplementedError

    def read(self, plan, acc: EnsembleMoments) -> None:
        """Load the stored state into ``acc``; refuse one of another plan or a damaged one."""
        raise NotImplementedError

    def describe(self) -> str:
        return type(self).__name__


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


def _digest(arrays, scalars, plan) -> str:
    return _payload_digest({**arrays, **{k: np.int64(v) for k, v in scalars.items()}}, plan.to_json())


class HDF5Checkpoint(CheckpointBackend):
    """A checkpoint file at ``path``."""

    def __init__(self, path: str):
        self.path = os.fspath(path)

    def describe(self) -> str:
        return f"checkpoint '{self.path}'"

    def exists(self) -> bool:
        return os.path.exists(self.path)

    def write(self, plan, acc: EnsembleMoments) -> None:
        import h5py

        from ..io import atomic_path

        arrays, scalars = _split(acc)
        digest = _digest(arrays, scalars, plan)
        with atomic_path(self.path) as tmp:
            with h5py.File(tmp, "w") as f:
                f.attrs["schema"] = SCHEMA
                f.attrs["plan"] = plan.to_json()
                for k, v in arrays.items():
                    f.create_dataset(k, data=v, fletcher32=True, chunks=True if v.size else None)
                for k, v in scalars.items():
                    f.attrs[k] = v
                f.attrs["sha256"] = digest
                f.attrs["committed_chunks"] = scalars["chunks_done"]  # commit marker, written last
                f.flush()

    def read(self, plan, acc: EnsembleMoments) -> None:
        import h5py

        path = self.path
        try:
            with h5py.File(path, "r") as f:
                if f.attrs.get("schema") != SCHEMA or "committed_chunks" not in f.attrs:
                    raise MCSimError(f"checkpoint '{path}' is incomplete or not an mcsim checkpoint")
                if f.attrs["plan"] != plan.to_json():
                    raise MCSimError(
                        f"checkpoint '{path}' belongs to a different run (case, n, seed, block, "
                        "method, contact, channels or grid differ); accepted: the same command"
                    )
                arrays = {k: f[k][...] for k in EnsembleMoments.ARRAYS}
                scalars = {k: int(f.attrs[k]) for k in EnsembleMoments.SCALARS}
                digest = f.attrs["sha256"]
                committed = int(f.attrs["committed_chunks"])
        except OSError as exc:
            raise MCSimError(f"checkpoint '{path}' cannot be read ({' '.join(str(exc).split())}); delete it to start afresh") from None
        if committed != scalars["chunks_done"] or _digest(arrays, scalars, plan) != digest:
            raise MCSimError(f"checkpoint '{path}' fails its checksum; delete it to start afresh")
        acc.load_state({**arrays, **scalars})


class MemoryCheckpoint(CheckpointBackend):
    """A checkpoint held in memory (copies of the state), with the same checks as the file."""

    def __init__(self):
        self._stored = None

    def describe(self) -> str:
        return "memory checkpoint"

    def exists(self) -> bool:
        return self._stored is not None

    def write(self, plan, acc: EnsembleMoments) -> None:
        arrays, scalars = _split(acc)
        self._stored = (plan.to_json(), {k: v.copy() for k, v in arrays.items()}, dict(scalars), _digest(arrays, scalars, plan))

    def read(self, plan, acc: EnsembleMoments) -> None:
        if self._stored is None:
            raise MCSimError("resume: the memory checkpoint is empty")
        plan_json, arrays, scalars, digest = self._stored
        if plan_json != plan.to_json():
            raise MCSimError("the memory checkpoint belongs to a different run; accepted: the same plan")
        if _digest(arrays, scalars, plan) != digest:
            raise MCSimError("the memory checkpoint fails its checksum")
        acc.load_state({**{k: v.copy() for k, v in arrays.items()}, **scalars})
