"""Refactorings change no number: every command path's result file holds its recorded numbers
within rounding on any machine, and bit for bit on a machine whose signature was recorded
(``tests/golden.py`` says how, and why the two differ)."""

import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import golden  # noqa: E402

LABELS = sorted(golden.entries())
STRICT = os.environ.get(golden.STRICT) == "1"


@pytest.fixture(scope="session")
def golden_files(tmp_path_factory):
    """Each entry's result file, computed once per session when a test first asks for it."""
    folder = str(tmp_path_factory.mktemp("golden"))
    made: dict = {}

    def path(label):
        if label not in made:
            made[label] = golden.compute(label, folder)
        return made[label]

    return path


@pytest.fixture(scope="session")
def stored():
    return golden.stored_numbers()


def _cannot_compare(reason: str):
    if STRICT:
        pytest.fail(f"{reason} (a skipped golden comparison fails under {golden.STRICT}=1)")
    pytest.skip(reason)


def test_every_entry_is_recorded(stored):
    assert set(stored) == set(LABELS)


@pytest.mark.parametrize("label", LABELS)
def test_numbers_hold_within_rounding(label, golden_files, stored):
    if golden.entries()[label].random and not golden.stream_matches():
        _cannot_compare(f"NumPy {np.__version__} draws another normal stream than the one recorded: {label} cannot be compared")
    found = golden.compare(golden_files(label), stored[label])
    golden.LARGEST[label] = (found.worst, found.where)
    assert not found.problems, f"{label}: " + "; ".join(found.problems[:5])


@pytest.mark.parametrize("label", LABELS)
def test_numbers_hold_bit_for_bit_on_a_recorded_machine(label, golden_files):
    digests = golden.digests_here()
    if digests is None or label not in digests:
        pytest.skip(f"no digests recorded for this machine ({golden.machine()['blas']}); the numbers are held within rounding")
    assert golden.file_digest(golden_files(label)) == digests[label], f"{label}: a bit changed"


def test_ci_runs_the_recorded_library_versions():
    """Under CI's pinned environment the guard cannot go quiet: the versions are the recorded ones."""
    if not STRICT:
        pytest.skip(f"checked where {golden.STRICT}=1 (CI)")
    assert golden.versions() == golden.recorded_versions()


def _perturbed(src, dst, name, index, delta):
    import shutil

    import h5py

    shutil.copyfile(src, dst)
    with h5py.File(dst, "r+") as f:
        ds = f[name]
        v = ds[()]
        v.reshape(-1)[index] += delta
        ds[...] = v


@pytest.mark.parametrize("label", ["pem/taxi-60", "mc/taxi-60-cov-traj", "analytic/taxi-60-frozen-exact"])
def test_a_change_of_1e_9_of_a_scale_fails_and_rounding_passes(label, golden_files, stored, tmp_path):
    """Every float dataset of the file, changed in one value (at its largest): 1e-9 of its scale
    is seen, 1e-11 is rounding."""
    path = golden_files(label)
    data, _, scales = stored[label]
    for name in scales:
        s = np.broadcast_to(scales[name], data[name].shape).reshape(-1)
        k = int(np.argmax(np.abs(np.nan_to_num(data[name])).reshape(-1)))
        for factor, seen in ((1e-9, True), (1e-11, False)):
            dst = str(tmp_path / f"{name.replace('/', '_')}-{factor:g}.h5")
            _perturbed(path, dst, name, k, factor * s[k])
            problems = golden.compare(dst, stored[label]).problems
            if seen:
                assert any(p.startswith(f"dataset {name}:") for p in problems), (name, problems)
            else:
                assert not problems, (name, problems)


def test_a_changed_attribute_or_unit_fails(golden_files, stored, tmp_path):
    import shutil

    import h5py

    path = golden_files("pem/taxi-60")
    for target, key, value in (("/", "case_toml", "x"), ("var", "units", "mm^2"), ("/", "W_max", 14.0)):
        dst = str(tmp_path / f"{key}.h5")
        shutil.copyfile(path, dst)
        with h5py.File(dst, "r+") as f:
            f[target].attrs[key] = value
        assert golden.compare(dst, stored["pem/taxi-60"]).problems, key


def test_the_store_decodes_to_the_recorded_numbers_within_its_resolution(golden_files, stored):
    """The encoding (integers of 2**-40 of a scale, bands against their textbook formulas) loses
    only what :data:`golden.BITS` says."""
    import h5py

    path = golden_files("mc/taxi-60-cov-traj")
    now, attrs = golden.read(path)
    with h5py.File(str(path) + ".store", "w") as f:
        golden.store(f.create_group("e"), now, attrs)
        back, back_attrs, scales = golden.load(f["e"])
    assert back_attrs == attrs and set(back) == set(now)
    for name, s in scales.items():
        assert np.all(np.abs(back[name] - now[name]) <= 2.0**-(golden.BITS) * s * 4), name
