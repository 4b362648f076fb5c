"""Content digests: every file mcsim writes is sealed, and every reader and ``mcsim verify`` check
the seal before trusting a number.

A sealed file (``digest_scheme = "mcsim.digest/2"``) carries

* on each dataset ``sha256``, the SHA-256 of its type, shape and bytes;
* on each dataset and group (the root included) ``attrs_sha256``, the SHA-256 of its attributes:
  names, types, shapes and values (an object reference by the name of what it refers to);
* on the root ``content_sha256``, over the names of every object with both digests.

So a changed dataset, a changed, added, removed or unreadable attribute anywhere (the ``units``
of a variance, a crossings group's window length), or a renamed object, fails :func:`verify_file`
and :func:`check_sealed`, naming the object. The ``fletcher32`` filter on array datasets turns a
flipped byte in the data into a read error. Files sealed before the scheme existed (root
attributes and datasets only) are still read and verified by that older rule.

A checkpoint's commit marker (``committed_chunks``) is written after the seal and checked
against the sealed count by its reader.
"""

from __future__ import annotations

import hashlib

import h5py
import numpy as np

from .errors import MCSimError

__all__ = ["DIGEST_ATTR", "SCHEME", "seal", "verify_file", "check_sealed", "file_problems"]

DIGEST_ATTR = "content_sha256"
SCHEME_ATTR = "digest_scheme"
SCHEME = "mcsim.digest/2"
_DATA_ATTR = "sha256"
_ATTRS_ATTR = "attrs_sha256"
_UNSEALED = {DIGEST_ATTR, "committed_chunks", _DATA_ATTR, _ATTRS_ATTR}


class _Unreadable(Exception):
    """An object, an attribute or a dataset that HDF5 cannot read (a damaged file)."""


def _text(exc: BaseException) -> str:
    return " ".join(str(exc).split())[:120] or type(exc).__name__


def _dataset_digest(ds) -> str:
    """SHA-256 of a dataset's type, shape and bytes (strings by their UTF-8 bytes)."""
    v = ds[()]
    h = hashlib.sha256()
    if isinstance(v, np.ndarray) and v.dtype.kind == "O":
        h.update(b"strings")
        for x in v.ravel():
            h.update((x if isinstance(x, bytes) else str(x).encode()) + b"\0")
    else:
        v = np.ascontiguousarray(v)
        h.update(f"{v.dtype.str}{v.shape}".encode())
        h.update(v.tobytes())
    return h.hexdigest()


def _attr_bytes(value, f) -> bytes:
    if isinstance(value, bytes):
        return b"b" + value
    if isinstance(value, str):
        return b"s" + value.encode()
    if isinstance(value, h5py.Reference):
        return b"r" + (f[value].name.encode() if value else b"")
    a = np.asarray(value)
    if a.dtype.names:  # a compound (a dimension scale's REFERENCE_LIST): field by field
        return b"c" + b"".join(_attr_bytes(row[k], f) + b"\0" for row in a.ravel() for k in a.dtype.names)
    if a.dtype.kind == "O":  # strings or references, element by element
        return b"o" + repr(a.shape).encode() + b"".join(_attr_bytes(x, f) + b"\0" for x in a.ravel())
    if a.dtype.kind in "US":
        return b"u" + repr(a.tolist()).encode()
    a = np.ascontiguousarray(a)
    return f"{a.dtype.str}{a.shape}".encode() + a.tobytes()


def _legacy_attr_bytes(value) -> bytes:
    """Root attributes as the older rule hashed them."""
    if isinstance(value, bytes):
        return b"b" + value
    if isinstance(value, str):
        return b"s" + value.encode()
    a = np.ascontiguousarray(np.asarray(value))
    if a.dtype.kind in "OUS":
        return b"o" + repr(a.tolist()).encode()
    return f"{a.dtype.str}{a.shape}".encode() + a.tobytes()


def _attrs_digest(obj, f) -> str:
    """SHA-256 of an object's attributes but the seal's own; :class:`_Unreadable` names the
    attribute HDF5 cannot read."""
    h = hashlib.sha256()
    try:
        keys = sorted(obj.attrs.keys())
    except (OSError, RuntimeError, KeyError, ValueError) as exc:
        raise _Unreadable(f"the attributes of '{obj.name}' cannot be read ({_text(exc)})") from None
    for key in keys:
        if key in _UNSEALED:
            continue
        try:
            value = obj.attrs[key]
            data = _attr_bytes(value, f)
        except (OSError, RuntimeError, KeyError, ValueError, TypeError, UnicodeDecodeError) as exc:
            raise _Unreadable(f"attribute '{key}' of '{obj.name}' cannot be read ({_text(exc)})") from None
        h.update(key.encode() + b"=" + data + b";")
    return h.hexdigest()


def _objects(f) -> list:
    """``[(name, object)]`` of every group and dataset, the root first, by name."""
    found = [("/", f)]

    def visit(name, obj):
        found.append((name, obj))

    try:
        f.visititems(visit)
    except (OSError, RuntimeError, KeyError, ValueError) as exc:
        raise _Unreadable(f"the file's structure cannot be walked ({_text(exc)})") from None
    return sorted(found, key=lambda item: item[0])


def _content_digest(entries: list) -> str:
    h = hashlib.sha256()
    for name, kind, data, attrs in entries:
        h.update(f"{name}:{kind}:{data}:{attrs};".encode())
    return h.hexdigest()


def seal(f) -> None:
    """Store the digests of every object on it and the content digest on the file (call last)."""
    f.flush()
    f.attrs[SCHEME_ATTR] = SCHEME
    entries = []
    for name, obj in _objects(f):
        data = _dataset_digest(obj) if isinstance(obj, h5py.Dataset) else ""
        if data:
            obj.attrs[_DATA_ATTR] = data
        attrs = _attrs_digest(obj, f)
        obj.attrs[_ATTRS_ATTR] = attrs
        entries.append((name, "dataset" if data else "group", data, attrs))
    f.attrs[DIGEST_ATTR] = _content_digest(entries)
    f.flush()


def _legacy_problems(f) -> list:
    """The older rule (datasets and root attributes) for files sealed before the scheme."""
    problems, digests = [], {}
    datasets = sorted(name for name, obj in _objects(f) if isinstance(obj, h5py.Dataset))
    for name in datasets:
        try:
            digests[name] = _dataset_digest(f[name])
        except OSError as exc:
            problems.append(_read_problem(name, exc))
            continue
        recorded = f[name].attrs.get(_DATA_ATTR)
        if recorded is None:
            problems.append(f"dataset '{name}' has no digest")
        elif recorded != digests[name]:
            problems.append(f"dataset '{name}' differs from its digest")
    if not problems:
        h = hashlib.sha256()
        for name in sorted(digests):
            h.update(f"{name}:{digests[name]};".encode())
        for key in sorted(f.attrs):
            if key not in _UNSEALED:
                h.update(key.encode() + b"=" + _legacy_attr_bytes(f.attrs[key]) + b";")
        if h.hexdigest() != f.attrs.get(DIGEST_ATTR):
            problems.append("its attributes differ from the content digest")
    return problems


def _read_problem(name: str, exc: BaseException) -> str:
    text = _text(exc)
    why = "fails its fletcher32 checksum" if "filter returned failure" in text else f"cannot be read ({text})"
    return f"dataset '{name}' {why}"


def file_problems(f) -> list:
    """The damage found in an open file: ``[]`` when every digest holds, else one phrase each."""
    try:
        recorded = f.attrs.get(DIGEST_ATTR)
        scheme = f.attrs.get(SCHEME_ATTR)
    except (OSError, RuntimeError, KeyError, ValueError, TypeError, UnicodeDecodeError) as exc:
        return [f"the file's attributes cannot be read ({_text(exc)})"]
    if recorded is None:
        return ["the file has no content digest (not written by this version of mcsim)"]
    try:
        if scheme is None:
            return _legacy_problems(f)
        if scheme != SCHEME:
            return [f"its digest scheme {scheme!r} is not one this version reads ({SCHEME})"]
        problems, entries = [], []
        for name, obj in _objects(f):
            data = ""
            if isinstance(obj, h5py.Dataset):
                try:
                    data = _dataset_digest(obj)
                except (OSError, RuntimeError, ValueError, TypeError) as exc:
                    problems.append(_read_problem(name, exc))
                    continue
                if obj.attrs.get(_DATA_ATTR) != data:
                    problems.append(f"dataset '{name}' differs from its digest")
            try:
                attrs = _attrs_digest(obj, f)
            except _Unreadable as exc:
                problems.append(str(exc))
                continue
            if obj.attrs.get(_ATTRS_ATTR) != attrs:
                where = "the file's attributes" if name == "/" else f"the attributes of '{name}'"
                problems.append(f"{where} differ from their digest")
            entries.append((name, "dataset" if data else "group", data, attrs))
        if not problems and _content_digest(entries) != recorded:
            problems.append("its objects differ from the content digest (one added, removed or renamed)")
        return problems
    except _Unreadable as exc:
        return [str(exc)]


def verify_file(path: str) -> list:
    """The damage found in an mcsim HDF5 file: ``[]`` when every dataset passes its fletcher32
    checksum and its SHA-256, every object's attributes their digest and the content digest
    holds; otherwise one phrase per problem."""
    try:
        with h5py.File(path, "r") as f:
            return file_problems(f)
    except FileNotFoundError:
        return ["the file does not exist"]
    except OSError as exc:
        return [f"not a readable HDF5 file ({_text(exc)})"]


def check_sealed(f, path: str, what: str = "result file") -> None:
    """Refuse an open file whose content fails its digests (readers call this first)."""
    problems = file_problems(f)
    if problems:
        raise MCSimError(f"{what} '{path}' is damaged: {'; '.join(problems[:3])}; run 'mcsim verify {path}' for the full list")
