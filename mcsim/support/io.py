"""Files: the output policy of every command, atomic writes and provenance.

Policy (the same for every command; ``docs/reliability.md``):

* every output path is checked before any work (:meth:`Outputs.file`, :meth:`Outputs.folder`):
  not empty, not a folder where a file is asked (or the reverse), its folder exists and is
  writable, an existing file is writable;
* a file is written under a temporary name beside its destination (``.NAME.PID.XXXX.part``),
  flushed and fsync'd, and moved into place with ``os.replace`` only when the whole command has
  succeeded: a reader never sees half a file, and a failed command leaves every existing file as
  it was and removes only the temporaries it created itself;
* an existing file is replaced (atomically, after success); an existing folder is replaced only
  when it is empty or an earlier mcsim output folder holding nothing but what mcsim wrote
  (its ``.mcsim-output`` manifest lists it), otherwise the command refuses before any work;
* an output path that is a symbolic link is followed: the file it points to is replaced and the
  link kept;
* new files and folders get the permissions of the user's umask; a replaced file keeps its mode;
* no output is one of the command's inputs (the case file, its PSD table, a reference; through
  symbolic and hard links), and no output folder holds one (:meth:`Outputs.input`);
* one command at a time per output: an advisory lock (``.NAME.mcsim-lock``, made exclusively and
  never through a link; an existing file there is used only if it is mcsim's own lock and no
  live command holds it) refuses a second command on the same output; temporaries left by a
  killed command (``kill -9``) are removed by the next one that holds the lock; an output named
  as mcsim names its locks and temporaries is refused;
* a write that fails (a full disk, a file-size limit) is one :class:`~mcsim.support.errors.OutputError`
  naming the file, with the temporaries removed and the previous file (and the last checkpoint)
  intact.
"""

from __future__ import annotations

import contextlib
import contextvars
import datetime
import errno
import fcntl
import glob
import hashlib
import json
import os
import platform
import re
import shutil
import stat
import tempfile

import h5py
import numpy
import numpy as np
import scipy

from .budget import check_disk
from .errors import MCSimError, OutputError
from .version import __version__

__all__ = [
    "Outputs",
    "atomic_path",
    "atomic_directory",
    "provenance",
    "check_writable",
    "file_sha256",
    "umask",
    "MANIFEST",
    "outputs",
    "hdf5_output",
    "label",
    "dimension",
    "attach",
]

MANIFEST = ".mcsim-output"  # the list of files an mcsim output folder holds

_ACTIVE: contextvars.ContextVar = contextvars.ContextVar("mcsim_outputs", default=None)


def umask() -> int:
    """The process's umask (read without changing it where the platform allows)."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except OSError:
        pass
    old = os.umask(0o022)  # pragma: no cover - platforms without /proc
    os.umask(old)  # pragma: no cover
    return old  # pragma: no cover


def file_sha256(path: str) -> str:
    """SHA-256 of a file's bytes (inputs a case reads, bound into checkpoints and results)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _os_reason(exc: OSError) -> str:
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return "the disk is full"
    if exc.errno == errno.EFBIG:
        return "the file-size limit was reached"
    text = exc.strerror or " ".join(str(exc).split())
    return text or type(exc).__name__


def _resolve(path) -> str:
    path = os.fspath(path)
    if not isinstance(path, str) or path.strip() == "":
        raise MCSimError(f"output path {path!r}: accepted a non-empty file name")
    if "\0" in path:
        raise MCSimError(f"output path {path!r}: accepted a path without NUL characters")
    path = path.rstrip(os.sep) or path  # 'traces/' is the folder 'traces'
    # a symbolic link is followed: its target is what gets replaced
    return os.path.realpath(path) if os.path.islink(path) else path


def check_writable(path, what: str = "output file") -> str:
    """Refuse an output file path that cannot be written, before any work; return it resolved.

    Raises a one-line :class:`~mcsim.support.errors.MCSimError` for an empty path, a folder, a missing or
    read-only folder, or an existing file that is not writable.
    """
    shown = os.fspath(path) if isinstance(path, (str, os.PathLike)) else path
    path = _resolve(path)
    folder = os.path.dirname(os.path.abspath(path)) or "."
    if os.path.isdir(path):
        raise MCSimError(f"{what} '{shown}' is a folder; accepted a file path")
    if not os.path.isdir(folder):
        raise MCSimError(f"{what} '{shown}': folder '{folder}' does not exist")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise MCSimError(f"{what} '{shown}': folder '{folder}' is not writable")
    if os.path.exists(path) and not os.path.isfile(path):
        raise MCSimError(f"{what} '{shown}' exists and is not a regular file; accepted a file path")
    if os.path.exists(path) and not os.access(path, os.W_OK):
        raise MCSimError(f"{what} '{shown}' exists and is read-only; accepted a writable or new file")
    return path


def _foreign_entries(path: str) -> list:
    """Entries of an existing folder that an earlier mcsim output did not write."""
    entries = set(os.listdir(path))
    if not entries:
        return []
    try:
        with open(os.path.join(path, MANIFEST)) as fh:
            listed = set(json.load(fh)["files"])
    except (OSError, ValueError, KeyError, TypeError):
        return sorted(entries)
    return sorted(entries - listed - {MANIFEST})


def check_folder(path, what: str = "output folder") -> str:
    """Refuse an output folder that cannot be (re)placed, before any work; return it resolved."""
    shown = os.fspath(path) if isinstance(path, (str, os.PathLike)) else path
    path = _resolve(path)
    parent = os.path.dirname(os.path.abspath(path)) or "."
    if os.path.exists(path) and not os.path.isdir(path):
        raise MCSimError(f"{what} '{shown}' exists and is not a folder; accepted a new, empty or earlier mcsim output folder")
    if os.path.isdir(path):
        foreign = _foreign_entries(path)
        if foreign:
            raise MCSimError(
                f"{what} '{shown}' holds files mcsim did not write ({', '.join(foreign[:3])}"
                f"{', ...' if len(foreign) > 3 else ''}); accepted a new, empty or earlier mcsim output folder"
            )
    if not os.path.isdir(parent):
        raise MCSimError(f"{what} '{shown}': parent folder '{parent}' does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise MCSimError(f"{what} '{shown}': parent folder '{parent}' is not writable")
    return path


def _tmp_prefix(path: str) -> str:
    return f".{os.path.basename(path)}.{os.getpid()}."


def _remove(tmp: str) -> None:
    with contextlib.suppress(FileNotFoundError):
        if os.path.isdir(tmp) and not os.path.islink(tmp):
            shutil.rmtree(tmp)
        else:
            os.remove(tmp)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale_temporaries(path: str) -> list:
    """Remove temporaries of ``path`` left by killed mcsim processes (their pid is gone)."""
    folder = os.path.dirname(os.path.abspath(path))
    removed = []
    for tmp in glob.glob(os.path.join(glob.escape(folder), glob.escape(f".{os.path.basename(path)}.") + "*.part")):
        pid = os.path.basename(tmp)[len(os.path.basename(path)) + 2 :].split(".", 1)[0]
        if pid.isdigit() and int(pid) != os.getpid() and not _pid_alive(int(pid)):
            _remove(tmp)
            removed.append(tmp)
    return removed


def _new_mode(path: str, directory: bool) -> int:
    if not directory and os.path.isfile(path):
        return stat.S_IMODE(os.stat(path).st_mode)  # a replaced file keeps its mode
    return (0o777 if directory else 0o666) & ~umask()


def _fsync(path: str) -> None:
    with open(path, "rb+") as fh:
        os.fsync(fh.fileno())


@contextlib.contextmanager
def atomic_path(path, *, now: bool = False):
    """Yield a temporary path beside ``path``; on success it becomes ``path``.

    Inside an :class:`Outputs` that declared ``path`` (and unless ``now``), the move is deferred
    until the whole command has succeeded. A failed write is an
    :class:`~mcsim.support.errors.OutputError` naming ``path``; the temporary is removed either way.
    """
    path = _resolve(path)
    folder = os.path.dirname(os.path.abspath(path))
    try:
        fd, tmp = tempfile.mkstemp(prefix=_tmp_prefix(path), suffix=".part", dir=folder)
    except OSError as exc:
        raise OutputError(f"cannot create a file in '{folder}' for '{path}': {_os_reason(exc)}") from None
    os.close(fd)
    outputs = _ACTIVE.get()
    deferred = not now and outputs is not None and outputs.declares(path)
    done = False
    try:
        try:
            yield tmp
            _fsync(tmp)
            os.chmod(tmp, _new_mode(path, directory=False))
            if deferred:
                outputs.stage(tmp, path)
            else:
                os.replace(tmp, path)
            done = True
        except OSError as exc:
            raise OutputError(f"writing '{path}' failed: {_os_reason(exc)}; no file was replaced") from None
    finally:
        if not done:
            _remove(tmp)


@contextlib.contextmanager
def atomic_directory(path):
    """Yield a temporary folder beside ``path``; on success it becomes ``path`` (which must be
    new, empty or an earlier mcsim output folder; see the module docstring)."""
    path = check_folder(path)
    parent = os.path.dirname(os.path.abspath(path))
    try:
        tmp = tempfile.mkdtemp(prefix=_tmp_prefix(path), suffix=".part", dir=parent)
    except OSError as exc:
        raise OutputError(f"cannot create a folder in '{parent}' for '{path}': {_os_reason(exc)}") from None
    outputs = _ACTIVE.get()
    deferred = outputs is not None and outputs.declares(path)
    done = False
    try:
        try:
            yield tmp
            written = sorted(os.listdir(tmp))
            with open(os.path.join(tmp, MANIFEST), "w") as fh:
                json.dump({"files": written}, fh)
            os.chmod(tmp, _new_mode(path, directory=True))
            if deferred:
                outputs.stage(tmp, path)
            else:
                _replace_folder(tmp, path)
            done = True
        except OSError as exc:
            raise OutputError(f"writing folder '{path}' failed: {_os_reason(exc)}; nothing was replaced") from None
    finally:
        if not done:
            _remove(tmp)


IMAGE_LIMIT = 2**30  # bytes: HDF5 files up to this size are built in memory, then written


@contextlib.contextmanager
def hdf5_output(path, *, estimated_bytes: float = 0.0, what: str = "output file", now: bool = False):
    """An ``h5py.File`` open for writing that becomes ``path`` atomically (:func:`atomic_path`).

    A file estimated at up to :data:`IMAGE_LIMIT` bytes is built in memory and then written with
    plain ``write`` calls, so that a full disk or a file-size limit mid-write is one clean
    :class:`~mcsim.support.errors.OutputError` (HDF5 itself, failing inside a write, leaves its objects
    in a state that crashes the process when they are freed). The estimate is also checked
    against the free disk and the file-size limit before anything is written.
    """
    check_disk(what, os.fspath(path), estimated_bytes)
    with atomic_path(path, now=now) as tmp:
        if estimated_bytes <= IMAGE_LIMIT:
            f = h5py.File(tmp, "w", driver="core", backing_store=False)
            try:
                yield f
                f.flush()
                image = f.id.get_file_image()
            finally:
                f.close()
            with open(tmp, "wb") as fh:
                view = memoryview(image)
                while view:
                    view = view[fh.write(view) :]
        else:
            with h5py.File(tmp, "w") as f:
                yield f


def _replace_folder(tmp: str, path: str) -> None:
    check_folder(path)  # still new, empty or ours
    if os.path.isdir(path):
        old = tempfile.mkdtemp(prefix=_tmp_prefix(path), suffix=".part", dir=os.path.dirname(os.path.abspath(path)))
        os.rmdir(old)
        os.replace(path, old)
        os.replace(tmp, path)
        _remove(old)
    else:
        os.replace(tmp, path)


_LOCK_SIGNATURE = "mcsim lock, pid"
_LOCK_SUFFIX = ".mcsim-lock"
_RESERVED = re.compile(r"^\..+(\.mcsim-lock|\.[0-9]+\.[^.]+\.part)$")  # locks and temporaries


def lock_path_of(path: str) -> str:
    """Where the lock of output ``path`` lives: ``.NAME.mcsim-lock`` beside it."""
    return os.path.join(os.path.dirname(path), f".{os.path.basename(path)}{_LOCK_SUFFIX}")


def _refuse_reserved(path: str, what: str, shown) -> None:
    """Outputs named as mcsim names its own locks and temporaries are refused: a lock or a
    temporary of another command could otherwise be written over, or the output removed."""
    if _RESERVED.match(os.path.basename(path)):
        raise MCSimError(
            f"{what} '{shown}' is named as mcsim names its locks and temporary files (.NAME.mcsim-lock, "
            ".NAME.PID.XXXX.part); accepted another name"
        )


def _open_lock(lock_path: str, what: str, shown) -> int | None:
    """A descriptor on the lock file, made exclusively and never through a link; an existing file
    is opened only if it is a regular file holding mcsim's lock signature (a user's own file
    named like it is refused, never truncated or removed). None: it vanished meanwhile."""
    flags = os.O_RDWR | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        return os.open(lock_path, flags | os.O_CREAT | os.O_EXCL, 0o666 & ~umask())
    except FileExistsError:
        pass
    except OSError as exc:
        raise MCSimError(f"{what} '{shown}': cannot create its lock '{lock_path}': {_os_reason(exc)}") from None
    try:
        fd = os.open(lock_path, flags | getattr(os, "O_NONBLOCK", 0))
    except FileNotFoundError:
        return None
    except OSError as exc:  # a link (ELOOP), a folder, a FIFO without reader...
        raise MCSimError(
            f"{what} '{shown}': its lock path '{lock_path}' is taken by something mcsim did not make "
            f"({_os_reason(exc)}); accepted an output whose lock path is free"
        ) from None
    try:
        st = os.fstat(fd)
        content = os.pread(fd, 128, 0).decode(errors="replace") if stat.S_ISREG(st.st_mode) else ""
    except OSError:
        content = ""
    if not content.startswith(_LOCK_SIGNATURE):
        os.close(fd)
        raise MCSimError(
            f"{what} '{shown}': its lock path '{lock_path}' holds a file mcsim did not write; "
            "accepted an output whose lock path is free (move that file)"
        )
    return fd


def _same_file(a: str, b: str) -> bool:
    """``a`` and ``b`` name one file: the same path through links, or one inode (a hard link)."""
    if os.path.realpath(a) == os.path.realpath(b):
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def _refuse_overlap(input_path: str, in_what: str, output: str, out_what: str, shown) -> None:
    """An output that is an input of the same command, or an output folder that holds one, is
    refused before any work: the command would destroy what it reads."""
    if _same_file(input_path, output):
        raise MCSimError(
            f"{out_what} '{shown}' is the {in_what} '{input_path}' of this command; accepted an output that is not an input"
        )
    real_in, real_out = os.path.realpath(input_path), os.path.realpath(output)
    if os.path.isdir(real_out) and real_in.startswith(real_out.rstrip(os.sep) + os.sep):
        raise MCSimError(
            f"{out_what} '{shown}' holds the {in_what} '{input_path}' of this command, and would be replaced; "
            "accepted a folder that holds none of the command's inputs"
        )


class Outputs:
    """The output files and folders of one command: checked before any work, locked, and
    moved into place together when the command succeeds (see the module docstring).

    Use as a context manager around the work::

        with Outputs() as out:
            out.file(path, "output file"); out.folder(csv, "CSV folder")   # checks, locks
            ...                                                              # the work
        # every staged output is now in place; on an exception, none is touched
    """

    def __init__(self):
        self._declared: dict = {}  # resolved output path -> (what, as given)
        self._inputs: list = []  # (path, what) the command reads
        self._staged: list = []
        self._locks: list = []
        self._after: list = []
        self._token = None

    # declaration ------------------------------------------------------------------------
    def file(self, path, what: str = "output file") -> str:
        """Declare an output file (checked now, against the outputs and inputs declared so far);
        returns the path as given."""
        resolved = check_writable(path, what)
        self._claim(resolved, what, path)
        return os.fspath(path)

    def folder(self, path, what: str = "output folder") -> str:
        """Declare an output folder (checked now); returns the path as given."""
        resolved = check_folder(path, what)
        self._claim(resolved, what, path)
        return os.fspath(path)

    def input(self, path, what: str = "input file") -> None:
        """Declare a file the command reads: no output may be it (through links and hard links
        too) or hold it (an output folder replaced with the file inside)."""
        for key, (out_what, shown) in self._declared.items():
            _refuse_overlap(os.fspath(path), what, key, out_what, shown)
        self._inputs.append((os.fspath(path), what))

    def _claim(self, resolved: str, what: str, shown) -> None:
        key = os.path.abspath(resolved)
        _refuse_reserved(key, what, shown)
        for other, (other_what, _) in self._declared.items():
            if other == key:
                if other_what == what:
                    return  # declared again by the library function the command calls
                raise MCSimError(f"{what} '{shown}' is also the {other_what}; accepted distinct output paths")
        for path, in_what in self._inputs:
            _refuse_overlap(path, in_what, key, what, shown)
        self._lock(key, what, shown)
        self._declared[key] = (what, shown)
        remove_stale_temporaries(key)

    def declares(self, path: str) -> bool:
        return os.path.abspath(_resolve(path)) in self._declared

    # locking ----------------------------------------------------------------------------
    def _lock(self, path: str, what: str, shown) -> None:
        """An advisory lock beside the output, in a file only mcsim makes: created exclusively
        and never through a link; an existing one is taken over only when it is mcsim's own lock
        and no live command holds it (its holder was killed)."""
        lock_path = lock_path_of(path)
        for _ in range(5):
            fd = _open_lock(lock_path, what, shown)
            if fd is None:
                continue  # removed between our look and our open: look again
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                owner = ""
                with contextlib.suppress(OSError, ValueError, IndexError):
                    owner = f" (pid {int(os.pread(fd, 64, 0).decode().split()[-1])})"
                os.close(fd)
                raise MCSimError(
                    f"{what} '{shown}' is being written by another mcsim command{owner}; accepted one command per output at a time"
                ) from None
            # the lock file may have been removed by its previous holder between open and flock
            try:
                same = os.path.samestat(os.fstat(fd), os.lstat(lock_path))
            except FileNotFoundError:
                same = False
            if same:
                os.ftruncate(fd, 0)
                os.pwrite(fd, f"{_LOCK_SIGNATURE} {os.getpid()}\n".encode(), 0)
                self._locks.append((fd, lock_path))
                return
            os.close(fd)
        raise MCSimError(f"{what} '{shown}': its lock '{lock_path}' keeps changing; accepted one command per output at a time")

    def _unlock(self) -> None:
        for fd, lock_path in self._locks:
            with contextlib.suppress(OSError):
                if os.path.samestat(os.fstat(fd), os.lstat(lock_path)):  # still ours: nobody replaced it
                    os.unlink(lock_path)
            os.close(fd)
        self._locks = []

    # staging and commit -----------------------------------------------------------------
    def stage(self, tmp: str, path: str) -> None:
        self._staged.append((tmp, path))

    def after_commit(self, action) -> None:
        """Run ``action()`` once every output is in place, while the outputs are still locked
        (the run command removes its checkpoint this way)."""
        self._after.append(action)

    def staged(self, path) -> str:
        """Where a declared output is while the command runs (its temporary once written)."""
        key = os.path.abspath(_resolve(path))
        for tmp, final in reversed(self._staged):
            if os.path.abspath(final) == key:
                return tmp
        return os.fspath(path)

    def __enter__(self):
        self._token = _ACTIVE.set(self)
        return self

    def __exit__(self, exc_type, exc, tb):
        _ACTIVE.reset(self._token)
        try:
            if exc_type is None:
                try:
                    for tmp, path in self._staged:
                        if os.path.isdir(tmp):
                            _replace_folder(tmp, path)
                        else:
                            os.replace(tmp, path)
                except OSError as err:
                    raise OutputError(f"moving the outputs into place failed: {_os_reason(err)}") from None
                for action in self._after:
                    action()
        finally:
            for tmp, _ in self._staged:
                if os.path.exists(tmp):
                    _remove(tmp)
            self._staged = []
            self._unlock()
        return False


@contextlib.contextmanager
def outputs():
    """The active :class:`Outputs` of the command, or a new one for the duration of the block
    (library calls get the same up-front checks and all-or-nothing commit as the CLI)."""
    current = _ACTIVE.get()
    if current is not None:
        yield current
        return
    with Outputs() as out:
        yield out


# --------------------------------------------------------------------------------------------
# labels: units and dimensions, so that a file opens as labelled arrays
# (``xarray.open_dataset(path, engine="h5netcdf")``) and stays plain HDF5 for h5py


def label(ds, units, long_name: str | None = None):
    """Set a dataset's ``units`` (a string, or one per row for per-channel arrays) and
    ``long_name``; returns the dataset."""
    if isinstance(units, str):
        ds.attrs["units"] = units
    else:
        ds.attrs["units"] = np.array(list(units), dtype=h5py.string_dtype())
    if long_name:
        ds.attrs["long_name"] = long_name
    return ds


def dimension(ds, name: str, units, long_name: str):
    """Make ``ds`` the dimension scale (coordinate) ``name``, labelled."""
    ds.make_scale(name)
    return label(ds, units, long_name)


def attach(ds, *scales):
    """Attach one dimension scale per axis of ``ds`` (netCDF-4 dimensions)."""
    for axis, scale in enumerate(scales):
        ds.dims[axis].attach_scale(scale)
    return ds


def provenance() -> dict:
    """Versions and time for the attributes of a result file."""
    return {
        "mcsim_version": __version__,
        "numpy_version": numpy.__version__,
        "scipy_version": scipy.__version__,
        "h5py_version": h5py.__version__,
        "python_version": platform.python_version(),
        "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
    }
