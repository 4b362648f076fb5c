"""Trust on the newer surfaces (docs/reliability.md): inputs never overwritten, locks that cannot
be turned against a file, a digest over every attribute, references read as strictly as cases,
bounded reads, and options that need another refused without it. Each attack class is tried
over every combination it has (every command x every input path as output; every attribute of
every file kind changed)."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import threading

import h5py
import numpy as np
import pytest
from test_reliability import TINY, assert_one_line_error, cli, snapshot

from mcsim.cli.commands import OPTION_NEEDS
from mcsim.support.digests import verify_file


@pytest.fixture(autouse=True)
def _restore_signals():
    saved = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGXFSZ)}
    yield
    for s, h in saved.items():
        signal.signal(s, h)


TABLE = "# W (rad/m), Phi (m^3/rad)\n0.01,1e-4\n1.0,1e-6\n20.0,1e-10\n"


@pytest.fixture
def inputs(tmp_path):
    """A case whose PSD is a table, the case through a symbolic and a hard link, and a reference."""
    (tmp_path / "psd.csv").write_text(TABLE)
    (tmp_path / "case.toml").write_text(TINY + '[profile.psd]\nkind = "table"\nfile = "psd.csv"\n')
    os.symlink("case.toml", tmp_path / "link.toml")
    os.link(tmp_path / "case.toml", tmp_path / "hard.toml")
    (tmp_path / "ref.csv").write_text("t,z1.disp.mean,z1.disp.var\n0,0,0\n1,0,1e-6\n")
    return tmp_path


# ------------------------------------------------------------------------------------------
# 1: an input named as an output


COMMANDS = {
    "run": (["run", "case.toml", "--n", "16", "-q"], ["-o", "--plot"]),
    "analytic": (["analytic", "case.toml", "--method", "pem"], ["-o"]),
    "profiles": (["profiles", "case.toml", "-n", "2"], ["-o", "--plot"]),
    "validate": (["validate", "case.toml", "--n", "16", "--reference", "mine=ref.csv"], ["-o"]),
}
INPUT_PATHS = ["case.toml", "link.toml", "hard.toml", "psd.csv", "ref.csv"]


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_no_command_writes_over_one_of_its_inputs(inputs, capsys, monkeypatch, command):
    """Every output option of every command, set to every input path (through a symbolic link,
    a hard link, the case's PSD table, a reference): one line, exit 2, nothing touched."""
    monkeypatch.chdir(inputs)
    base, options = COMMANDS[command]
    for option in options:
        for target in INPUT_PATHS:
            if target == "ref.csv" and command != "validate":
                continue
            args = list(base)
            required = {"-o": "out.h5"} if option != "-o" and command != "validate" else {}
            for opt, value in required.items():
                args += [opt, value]
            args += [option, target]
            before = snapshot(inputs)
            code, _, err = cli(capsys, *args)
            assert_one_line_error(code, err)
            if command != "validate":  # validate's -o is a folder: a file there is refused as such
                assert "input" in err, (command, option, target, err)
            assert snapshot(inputs) == before, (command, option, target)


def test_an_output_folder_that_holds_an_input_is_refused(inputs, capsys, monkeypatch):
    """validate writes case.toml into its folder: the folder of an earlier validation cannot be
    both the case's home and the output that replaces it."""
    monkeypatch.chdir(inputs)
    (inputs / "v").mkdir()
    (inputs / "v" / "case.toml").write_text(TINY)
    (inputs / "v" / ".mcsim-output").write_text('{"files": ["case.toml"]}')
    before = snapshot(inputs)
    code, _, err = cli(capsys, "validate", "v/case.toml", "--n", "16", "-o", "v")
    assert_one_line_error(code, err, fragment="holds the case file")
    assert snapshot(inputs) == before


# ------------------------------------------------------------------------------------------
# 2: locks


def test_a_link_at_the_lock_path_is_never_followed(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "tiny.toml").write_text(TINY)
    (tmp_path / "lk").mkdir()
    (tmp_path / "important.txt").write_text("important")
    os.symlink("../important.txt", tmp_path / "lk" / ".x.h5.mcsim-lock")
    before = snapshot(tmp_path)
    code, _, err = cli(capsys, "run", "tiny.toml", "--n", "16", "-o", "lk/x.h5", "-q")
    assert_one_line_error(code, err, fragment="lock path")
    assert snapshot(tmp_path) == before and os.path.islink(tmp_path / "lk" / ".x.h5.mcsim-lock")


def test_a_users_file_named_like_a_lock_is_refused_never_removed(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "tiny.toml").write_text(TINY)
    (tmp_path / ".x.h5.mcsim-lock").write_text("my notes")
    before = snapshot(tmp_path)
    code, _, err = cli(capsys, "run", "tiny.toml", "--n", "16", "-o", "x.h5", "-q")
    assert_one_line_error(code, err, fragment="mcsim did not write")
    assert snapshot(tmp_path) == before


@pytest.mark.parametrize("name", [".r.h5.mcsim-lock", ".r.h5.1234.abcd_123.part"])
def test_an_output_named_as_mcsim_names_its_locks_and_temporaries_is_refused(tmp_path, capsys, monkeypatch, name):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "tiny.toml").write_text(TINY)
    code, _, err = cli(capsys, "run", "tiny.toml", "--n", "16", "-o", "r.h5", "-q", "--plot", name)
    assert_one_line_error(code, err, fragment="names its locks")
    assert sorted(os.listdir(tmp_path)) == ["tiny.toml"]


def test_a_stale_lock_of_a_killed_command_is_taken_over_and_removed(tmp_path, capsys, monkeypatch):
    """mcsim's own lock file that no live process holds (its command was killed) is reused, and
    removed when the new command ends."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "tiny.toml").write_text(TINY)
    (tmp_path / ".x.h5.mcsim-lock").write_text("mcsim lock, pid 999999\n")
    code, _, err = cli(capsys, "run", "tiny.toml", "--n", "16", "-o", "x.h5", "-q")
    assert code == 0, err
    assert sorted(os.listdir(tmp_path)) == ["tiny.toml", "x.h5"]


def test_a_held_lock_refuses_a_second_command_naming_its_pid(tmp_path, capsys, monkeypatch):
    from mcsim.support.io import Outputs

    monkeypatch.chdir(tmp_path)
    (tmp_path / "tiny.toml").write_text(TINY)
    with Outputs() as held:
        held.file("x.h5")
        code, _, err = cli(capsys, "run", "tiny.toml", "--n", "16", "-o", "x.h5", "-q")
        assert_one_line_error(code, err, fragment=f"pid {os.getpid()}")
    assert sorted(os.listdir(tmp_path)) == ["tiny.toml"]


# ------------------------------------------------------------------------------------------
# 3: the digest covers every attribute of every object, of every file kind


@pytest.fixture(scope="module")
def sealed_files(tmp_path_factory):
    """A run (crossings and covariances included), an analytic, a profile and a checkpoint file."""
    from mcsim import load_case
    from mcsim.analytic import analytic_statistics
    from mcsim.engine import make_plan, run_ensemble
    from mcsim.roughness.profiles import write_profiles

    folder = tmp_path_factory.mktemp("sealed")
    case = load_case("taxi-60", {"duration": 0.4})
    plan = make_plan(
        case, n=32, seed=1, block=16, channels=["z1.disp", "z1.vel"], crossings=[("z1.disp", 1e-3)], cov_pairs=["z1.disp:z1.vel"]
    )
    run_ensemble(plan, workers=1).to_hdf5(str(folder / "run.h5"))
    run_ensemble(plan, workers=1, checkpoint=str(folder / "ckpt.h5"), stop_after_blocks=1, checkpoint_every=0.0)
    analytic_statistics(case, "pem", channels=["z1.disp"]).to_hdf5(str(folder / "pem.h5"))
    write_profiles(case, str(folder / "profiles.h5"), count=2, seed=1, length=50.0)
    return {kind: str(folder / f"{kind}.h5") for kind in ("run", "ckpt", "pem", "profiles")}


_SEAL = {"sha256", "attrs_sha256", "content_sha256", "committed_chunks", "DIMENSION_LIST", "REFERENCE_LIST"}


def _attributes(path) -> list:
    found = []
    with h5py.File(path, "r") as f:
        for name, obj in [("/", f)] + [(n, o) for n, o in _walk(f)]:
            found += [(name, key) for key in obj.attrs if key not in _SEAL]
    return found


def _walk(f):
    out = []
    f.visititems(lambda n, o: out.append((n, o)) and None)
    return out


def _changed(value):
    if isinstance(value, (bytes, str)):
        return value + ("x" if isinstance(value, str) else b"x")
    a = np.asarray(value)
    if a.dtype.kind in "OSU":
        return np.array([str(x) + "x" for x in a.ravel()], dtype=h5py.string_dtype()).reshape(a.shape)
    return a + 1 if a.dtype.kind in "iub" else a * (1 + 1e-12) + 1e-300


@pytest.mark.parametrize("kind", ["run", "ckpt", "pem", "profiles"])
def test_verify_fails_on_any_changed_added_or_removed_attribute(sealed_files, tmp_path, kind):
    """Every attribute of every object (the root, groups such as ``crossings``, datasets such as
    ``var``) changed in place, deleted, or a new one added: ``verify`` names the damage."""
    src = sealed_files[kind]
    assert verify_file(src) == []
    attributes = _attributes(src)
    assert len(attributes) > 20, attributes  # units, long names, the crossings group's window...
    for name, key in attributes:
        for action in ("change", "delete"):
            dst = str(tmp_path / "f.h5")
            shutil.copyfile(src, dst)
            with h5py.File(dst, "r+") as f:
                obj = f if name == "/" else f[name]
                if action == "change":
                    obj.attrs[key] = _changed(obj.attrs[key])
                else:
                    del obj.attrs[key]
            assert verify_file(dst), (kind, name, key, action)
    dst = str(tmp_path / "f.h5")
    shutil.copyfile(src, dst)
    with h5py.File(dst, "r+") as f:
        _walk(f)[0][1].attrs["note"] = "added"
    assert verify_file(dst)


@pytest.mark.parametrize("kind", ["run", "pem"])
def test_verify_says_ok_only_for_a_file_that_reads_as_written(sealed_files, tmp_path, kind):
    """A byte flipped anywhere in the first metadata block (object headers, attributes, the
    heap of their strings): either ``verify`` reports damage, or every object and attribute reads
    exactly as before. Unreadable attributes are damage, never an internal error."""
    src = sealed_files[kind]
    original = _everything(src)
    raw = bytearray(open(src, "rb").read())
    dst = str(tmp_path / "flip.h5")
    for offset in range(96, min(len(raw), 6000), 7):
        flipped = bytearray(raw)
        flipped[offset] ^= 0x5A
        open(dst, "wb").write(flipped)
        problems = verify_file(dst)
        if not problems:
            assert _everything(dst) == original, offset


def _everything(path):
    """Every attribute and dataset of a file as comparable text (or the error reading it)."""
    try:
        with h5py.File(path, "r") as f:
            out = []
            for name, obj in [("/", f)] + _walk(f):
                attrs = sorted(
                    (k, repr(np.asarray(obj.attrs[k]).tolist())) for k in obj.attrs if k not in ("DIMENSION_LIST", "REFERENCE_LIST")
                )
                data = repr(np.asarray(obj[()]).tolist()) if isinstance(obj, h5py.Dataset) else None
                out.append((name, attrs, data))
            return out
    except Exception as exc:  # noqa: BLE001 - the comparison's other side
        return f"error: {type(exc).__name__}"


# ------------------------------------------------------------------------------------------
# 4, 5: references read as strictly as cases


def _reference_file(path, *, t=None, channels=("z1.disp",), mean=None, var=None, attrs=None):
    T = np.linspace(0.0, 0.2, 21) if t is None else t
    with h5py.File(path, "w") as f:
        if isinstance(T, str):
            f.create_group("t")
        else:
            f["t"] = T
        if channels is not None:
            f["channels"] = channels if isinstance(channels, np.ndarray) else np.array(list(channels), dtype=h5py.string_dtype())
        n = 1 if channels is None or np.ndim(channels) == 0 else len(channels)
        f["mean"] = np.zeros((n, 21)) if mean is None else mean
        f["var"] = np.full((n, 21), 1e-8) if var is None else var
        for (ds, key), value in (attrs or {}).items():
            f[ds].attrs[key] = value


BAD_REFERENCES = {
    "duplicate rows": (dict(channels=("z1.disp", "z1.disp"), mean=np.zeros((2, 21)), var=np.full((2, 21), 1e-8)), "appears twice"),
    "complex mean": (dict(mean=np.zeros((1, 21)) + 1e-3j), "accepted real numbers"),
    "a bogus unit": (dict(attrs={("mean", "units"): "furlong"}), "no unit of 'm'"),
    "t a group": (dict(t="group"), "one-dimensional array of times"),
    "channels a scalar": (dict(channels=np.array("z1.disp", dtype=h5py.string_dtype())), "one-dimensional array of names"),
    "string mean": (dict(mean=np.array([["a"] * 21], dtype=h5py.string_dtype())), "accepted real numbers"),
    "string t": (dict(t=np.array(["0"] * 21, dtype=h5py.string_dtype())), "accepted real numbers"),
    "non-UTF-8 names": (dict(channels=np.array([b"z1.\xff"], dtype="S5")), "not UTF-8"),
    "a negative variance": (dict(var=np.full((1, 21), -1e-8)), "negative"),
}


@pytest.mark.parametrize("what", sorted(BAD_REFERENCES))
def test_malformed_hdf5_references_are_refused_in_one_line(tmp_path, capsys, monkeypatch, what):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "tiny.toml").write_text(TINY)
    kw, fragment = BAD_REFERENCES[what]
    _reference_file(tmp_path / "ref.h5", **kw)
    code, _, err = cli(capsys, "validate", "tiny.toml", "--n", "16", "--reference", "r=ref.h5", "-o", "v")
    assert_one_line_error(code, err, fragment=fragment)
    assert not (tmp_path / "v").exists()


def test_a_reference_in_scaled_units_is_converted(tmp_path):
    """The same numbers in mm and mm^2 with their units attributes read as the m and m^2 ones."""
    from mcsim.validation.references import reference_statistics

    t = np.linspace(0.0, 0.2, 21)
    _reference_file(tmp_path / "m.h5", mean=np.full((1, 21), 2e-3), var=np.full((1, 21), 4e-6))
    _reference_file(
        tmp_path / "mm.h5",
        mean=np.full((1, 21), 2.0),
        var=np.full((1, 21), 4.0),
        attrs={("mean", "units"): "mm", ("var", "units"): "mm^2", ("t", "units"): "s"},
    )
    a = reference_statistics(str(tmp_path / "m.h5"), t, label="m", channel_names=["z1.disp"])
    b = reference_statistics(str(tmp_path / "mm.h5"), t, label="mm", channel_names=["z1.disp"])
    np.testing.assert_allclose(b.mean, a.mean, rtol=1e-15)
    np.testing.assert_allclose(b.var, a.var, rtol=1e-15)


def test_csv_references_with_a_byte_order_mark_or_through_a_pipe_are_read(tmp_path):
    from mcsim.validation.references import reference_statistics

    t = np.linspace(0.0, 0.2, 21)
    text = "t,z1.disp.mean,z1.disp.var\n" + "".join(f"{x:.3f},0,1e-8\n" for x in t)
    (tmp_path / "bom.csv").write_bytes(b"\xef\xbb\xbf" + text.encode())
    a = reference_statistics(str(tmp_path / "bom.csv"), t, label="bom", channel_names=["z1.disp"])
    r, w = os.pipe()
    writer = threading.Thread(target=lambda: (os.write(w, text.encode()), os.close(w)))
    writer.start()
    b = reference_statistics(f"/dev/fd/{r}", t, label="pipe", channel_names=["z1.disp"])
    writer.join()
    os.close(r)
    np.testing.assert_array_equal(a.var, b.var)


def test_a_callable_reference_must_give_real_non_negative_numbers():
    from mcsim.support.errors import MCSimError
    from mcsim.validation.references import reference_statistics

    t = np.linspace(0.0, 0.2, 21)
    for bad, fragment in (
        (lambda t: {"z1.disp": (t * 1j, None)}, "complex"),
        (lambda t: {"z1.disp": (None, -t - 1.0)}, "negative"),
        (lambda t: {"z1.disp": ("abc", None)}, "not an array of numbers"),
    ):
        with pytest.raises(MCSimError, match=fragment):
            reference_statistics(bad, t, label="f", channel_names=["z1.disp"])
    rounding = reference_statistics(lambda t: {"z1.disp": (None, t - 1e-20)}, t, label="f", channel_names=["z1.disp"])
    assert np.all(rounding.var >= 0.0)


# ------------------------------------------------------------------------------------------
# 7: bounded reads


@pytest.mark.parametrize("where", ["--reference", "case"])
def test_devices_are_refused_and_a_fifo_without_a_writer_does_not_hang(tmp_path, capsys, monkeypatch, where):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "tiny.toml").write_text(TINY)
    os.mkfifo(tmp_path / "fifo.csv")
    for source, fragment in (("/dev/zero", "is a device"), ("fifo.csv", "empty")):
        if where == "case":
            if source == "fifo.csv":
                os.mkfifo(tmp_path / "fifo.toml")
                source = "fifo.toml"
            args = ["run", source, "--n", "16", "-o", "r.h5", "-q"]
        else:
            args = ["validate", "tiny.toml", "--n", "16", "--reference", f"r={source}", "-o", "v"]
        code, _, err = cli(capsys, *args)
        assert_one_line_error(code, err)
        assert fragment in err or "not valid TOML" in err or "base" in err, err


def test_an_input_read_stops_at_its_limit_whatever_the_size_it_reports(tmp_path, monkeypatch):
    """A pipe reports size 0: the bound is on the bytes that arrive."""
    from mcsim.support import inputs
    from mcsim.support.errors import MCSimError

    r, w = os.pipe()
    writer = threading.Thread(target=lambda: (os.write(w, b"x" * 70_000), os.close(w)))
    writer.start()
    with pytest.raises(MCSimError, match="yields more than"):
        inputs.read_input(f"/dev/fd/{r}", "the test pipe", 65_536)
    writer.join()
    os.close(r)


def test_a_large_csv_reference_takes_about_twice_its_size_in_memory(tmp_path):
    """Two streaming passes fill one array: the parse keeps no list of rows."""
    import tracemalloc

    from mcsim.validation.references import read_reference_csv

    n = 200_000
    t = np.linspace(0.0, 20.0, n)
    path = tmp_path / "big.csv"
    with open(path, "w") as fh:
        fh.write("t,z1.disp.mean,z1.disp.var\n")
        np.savetxt(fh, np.stack([t, np.zeros(n), np.full(n, 1e-8)], axis=1), delimiter=",", fmt="%.9g")
    size = os.path.getsize(path)
    tracemalloc.start()
    read_reference_csv(str(path), "big")
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 3.0 * size, (peak, size)


# ------------------------------------------------------------------------------------------
# 8: options that need another, and refusals that say what is wrong


RUN = ["run", "{tiny}", "--n", "16", "-o", "r.h5", "-q"]
_EXAMPLES = {
    "levels": (RUN, ["--levels", "3x"], ["--crossings", "z1.disp"]),
    "rate_dt": (RUN, ["--rate-dt", "-5"], ["--crossings", "z1.disp"]),
    "cov2_dt": (["analytic", "{tiny}", "--method", "pem", "-o", "a.h5"], ["--cov2-dt", "0.05"], ["--cov2", "z1.disp:z1.disp"]),
    "csv_layout": (["profiles", "{tiny}", "-n", "2", "-o", "p.h5"], ["--csv-layout", "wide"], ["--csv", "csv"]),
    "rtol": (RUN, ["--rtol", "1e-5"], ["--method", "dopri54"]),
    "atol": (RUN, ["--atol", "1e-9"], ["--method", "dopri54"]),
}


@pytest.mark.parametrize("option", sorted(OPTION_NEEDS))
def test_an_option_without_the_option_it_needs_is_refused(tmp_path, capsys, monkeypatch, option):
    """Every entry of the one table of option dependencies: refused alone, in one line naming both;
    accepted (not refused by the dependency) with its partner."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "tiny.toml").write_text(TINY)
    base, given, partner = _EXAMPLES[option]
    base = [a.replace("{tiny}", "tiny.toml") for a in base]
    code, _, err = cli(capsys, *base, *given)
    assert_one_line_error(code, err, fragment="means something only with")
    code, _, err = cli(capsys, *base, *given, *partner)
    assert "means something only with" not in err


def test_zero_standard_deviations_and_padded_labels_are_refused_saying_why(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "tiny.toml").write_text(TINY)
    code, _, err = cli(capsys, "run", "tiny.toml", "--n", "16", "-o", "r.h5", "--crossings", "z1.disp", "--levels", "0s")
    assert_one_line_error(code, err, fragment="must be > 0")
    _reference_file(tmp_path / "ref.h5")
    code, _, err = cli(capsys, "validate", "tiny.toml", "--n", "16", "--reference", " pem=ref.h5", "-o", "v")
    assert_one_line_error(code, err, fragment="without surrounding spaces")


# ------------------------------------------------------------------------------------------
# the residual pairs' fit: an exact Jacobian


def test_the_pair_fits_jacobian_is_the_misfits_derivative():
    """The variable-projection Jacobian (Golub-Pereyra) against central differences, for every
    numerator form the fit offers."""
    from mcsim import build_model, load_case
    from mcsim.model import receptance

    model = build_model(load_case("landing-1.2", {"duration": 1.0, "runway": {"residual_flexibility": True}}))
    data = [receptance._fit_data(model, V, 120) for V in (20.0, 50.0)]
    p = np.log([80.0, 0.3 / 0.7, 150.0, 0.2 / 0.8, 300.0, 1.0])

    def unpack(q):
        return np.stack([np.exp(q[0::2]), 1.0 / (1.0 + np.exp(-q[1::2]))], axis=1)

    for general, proper in ((True, True), (True, False), (False, False)):
        J = receptance._Projection(data, unpack, general, proper).jacobian(p)
        f = lambda q: receptance._project(data, unpack(q), general, proper, False)[1]  # noqa: E731
        fd = np.stack([(f(p + e) - f(p - e)) / 2e-6 for e in 1e-6 * np.eye(p.size)], axis=1)
        assert np.linalg.norm(J - fd) < 1e-6 * np.linalg.norm(fd), (general, proper)


def test_cli_subprocess_reads_a_reference_through_process_substitution(tmp_path):
    """The shell's ``<(cat file)``: a pipe, read once (sniffing its kind must not consume it)."""
    t = np.linspace(0.0, 0.2, 21)
    (tmp_path / "tiny.toml").write_text(TINY)
    (tmp_path / "good.csv").write_text("t,z1.disp.mean,z1.disp.var\n" + "".join(f"{x:.3f},0,1e-8\n" for x in t))
    script = f"{sys.executable} -m mcsim validate tiny.toml --n 16 --channels z1.disp --reference mine=<(cat good.csv) -o v"
    out = subprocess.run(["bash", "-c", script], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    assert "mine" in out.stdout and "has no header" not in out.stderr
