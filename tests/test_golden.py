"""Refactorings change no number: every command path's result file hashes as it did when the
digests were recorded (``python tests/golden.py``; see ``tests/golden.py``)."""

import json
import os
import sys

import pytest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import golden  # noqa: E402


def _stored():
    with open(golden.STORE) as fh:
        return json.load(fh)


def test_every_result_file_is_bit_for_bit_what_it_was():
    stored = _stored()
    now = golden.versions()
    moved = {k: (v, now.get(k)) for k, v in stored["versions"].items() if now.get(k) != v}
    if moved:
        # random streams and LAPACK's last bits are stable only within one set of versions
        pytest.skip(f"digests were recorded with other library versions: {moved}")
    digests = golden.compute()
    assert set(digests) == set(stored["digests"])
    changed = sorted(k for k in digests if digests[k] != stored["digests"][k])
    assert not changed, f"numbers changed in: {', '.join(changed)}"
