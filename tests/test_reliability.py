"""Trust under misuse and faults (docs/reliability.md): every promise attacked.

A refusal is checked for what it promises: a non-zero exit, exactly one stderr line starting
``mcsim: error:``, no traceback, no file created, changed or removed, and no work done before it
(the case is never loaded when an output path is bad). Faults are injected for real: a file-size
limit, an input edited under ``--resume``, a flipped byte, SIGTERM and SIGINT mid-run, two runs on
one output, a ``kill -9``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import signal
import stat
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest

import mcsim.cli.commands
from mcsim import load_case
from mcsim.case.config import _SECTIONS, case_keys_markdown
from mcsim.cli.commands import main
from mcsim.support.digests import verify_file
from mcsim.support.errors import MCSimError

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TINY = 'base = "taxi-60"\nduration = 0.2\n'  # 320 steps: a whole run in well under a second


@pytest.fixture
def tiny(tmp_path):
    path = tmp_path / "tiny.toml"
    path.write_text(TINY)
    return str(path)


@pytest.fixture(autouse=True)
def _restore_signals():
    """``main`` installs the CLI's SIGTERM handler; give pytest its own back."""
    saved = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGXFSZ)}
    yield
    for s, h in saved.items():
        signal.signal(s, h)


def snapshot(folder) -> dict:
    """Every entry under ``folder`` with its bytes' digest and mode (to prove nothing changed)."""
    out = {}
    for dirpath, dirs, files in os.walk(folder):
        for name in dirs + files:
            p = os.path.join(dirpath, name)
            st = os.lstat(p)
            digest = hashlib.sha256(open(p, "rb").read()).hexdigest() if stat.S_ISREG(st.st_mode) else None
            out[os.path.relpath(p, folder)] = (digest, stat.S_IMODE(st.st_mode))
    return out


def cli(capsys, *args):
    with pytest.raises(SystemExit) as ex:
        main([str(a) for a in args])
    got = capsys.readouterr()
    return ex.value.code, got.out, got.err


def assert_one_line_error(code, err, *, expect_code=2, fragment=None):
    assert code == expect_code, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("mcsim: error: "), err
    assert "Traceback" not in err
    if fragment is not None:
        assert fragment in lines[0], lines[0]


def refused(capsys, folder, *args, expect_code=2, fragment=None, before_case=False, monkeypatch=None):
    """Run ``mcsim args`` in-process and assert a one-line refusal that leaves ``folder`` as it was;
    ``before_case``: the case was never loaded (the refusal came before any work)."""
    if before_case:
        monkeypatch.setattr(mcsim.cli.commands, "load_case", lambda *a, **k: pytest.fail("the case was loaded before the refusal"))
    before = snapshot(folder)
    code, _, err = cli(capsys, *args)
    assert_one_line_error(code, err, expect_code=expect_code, fragment=fragment)
    assert snapshot(folder) == before, "a refused command changed the folder"
    return err


# ------------------------------------------------------------------------------------------
# 1 and 9: output paths, the overwrite, symlink and permission policy


def test_failed_profiles_command_keeps_the_existing_file(capsys, tmp_path, monkeypatch):
    """The issue's example: p.h5 from an earlier run and a non-empty --csv folder."""
    os.chdir(tmp_path)
    code, _, _ = cli(capsys, "profiles", "taxi-60", "-n", 2, "-o", "p.h5")
    assert code == 0
    (tmp_path / "d").mkdir()
    (tmp_path / "d" / "mine.txt").write_text("user data")
    refused(
        capsys, tmp_path, "profiles", "taxi-60", "-n", 2, "-o", "p.h5", "--csv", "d", fragment="CSV folder 'd'",
        before_case=True, monkeypatch=monkeypatch,
    )  # fmt: skip


@pytest.mark.parametrize(
    "args, fragment",
    [
        (["run", "taxi-60", "--n", 16, "-o", ""], "non-empty file name"),
        (["run", "taxi-60", "--n", 16, "-o", "sub"], "is a folder"),
        (["run", "taxi-60", "--n", 16, "-o", "nowhere/r.h5"], "does not exist"),
        (["run", "taxi-60", "--n", 16, "-o", "r.h5", "--plot", "r.h5"], "also the output file"),
        (["analytic", "taxi-60", "--method", "pem", "-o", "sub"], "is a folder"),
        (["profiles", "taxi-60", "-o", "p.h5", "--plot", ""], "non-empty file name"),
        (["profiles", "taxi-60", "-o", "p.h5", "--csv", "f.txt"], "not a folder"),
        (["validate", "taxi-60", "-o", "f.txt"], "not a folder"),
        (["converge", "taxi-60", "-o", "full"], "mcsim did not write"),
        (["paper", "-o", "full", "--n", 16], "mcsim did not write"),
    ],
)
def test_every_output_path_is_checked_before_any_work(capsys, tmp_path, monkeypatch, args, fragment):
    os.chdir(tmp_path)
    (tmp_path / "sub").mkdir()
    (tmp_path / "f.txt").write_text("x")
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "notes.md").write_text("mine")
    refused(capsys, tmp_path, *args, fragment=fragment, before_case=True, monkeypatch=monkeypatch)


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_read_only_folder_and_file_are_refused_up_front(capsys, tmp_path, monkeypatch):
    ro = tmp_path / "ro"
    ro.mkdir()
    os.chmod(ro, 0o555)
    refused(
        capsys,
        tmp_path,
        "run",
        "taxi-60",
        "--n",
        16,
        "-o",
        ro / "r.h5",
        fragment="not writable",
        before_case=True,
        monkeypatch=monkeypatch,
    )
    locked = tmp_path / "locked.h5"
    locked.write_text("x")
    os.chmod(locked, 0o444)
    refused(
        capsys, tmp_path, "run", "taxi-60", "--n", 16, "-o", locked, fragment="read-only", before_case=True, monkeypatch=monkeypatch
    )


def test_a_failure_late_in_a_command_removes_only_its_own_files(capsys, tmp_path, monkeypatch):
    """The figure fails after the profiles were sampled and written: the old file stays, the
    CSV folder is not created, no temporary is left."""
    os.chdir(tmp_path)
    assert cli(capsys, "profiles", "taxi-60", "-n", 2, "-o", "p.h5")[0] == 0
    before = snapshot(tmp_path)

    def broken(*a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr("mcsim.roughness.profiles.plot_profiles", broken)
    code, _, err = cli(capsys, "profiles", "taxi-60", "-n", 3, "-o", "p.h5", "--csv", "csv", "--plot", "p.png")
    assert_one_line_error(code, err, expect_code=1, fragment="the disk is full")
    assert snapshot(tmp_path) == before


def test_replace_policy_symlinks_umask_and_modes(capsys, tmp_path):
    os.chdir(tmp_path)
    old = os.umask(0o027)
    try:
        (tmp_path / "tiny.toml").write_text(TINY)
        assert cli(capsys, "run", "tiny.toml", "--n", 16, "-o", "a.h5", "-q")[0] == 0
        assert stat.S_IMODE(os.stat("a.h5").st_mode) == 0o640  # the umask, not 0600
        first = open("a.h5", "rb").read()
        os.chmod("a.h5", 0o600)
        assert cli(capsys, "run", "tiny.toml", "--n", 32, "-o", "a.h5", "-q")[0] == 0
        assert stat.S_IMODE(os.stat("a.h5").st_mode) == 0o600  # a replaced file keeps its mode
        assert open("a.h5", "rb").read() != first and verify_file("a.h5") == []
        # an output that is a symbolic link: the target is replaced, the link kept
        (tmp_path / "store").mkdir()
        os.symlink("store/target.h5", "link.h5")
        assert cli(capsys, "run", "tiny.toml", "--n", 16, "-o", "link.h5", "-q")[0] == 0
        assert os.path.islink("link.h5") and verify_file("store/target.h5") == []
        # folders: a new folder gets the umask; an earlier mcsim output folder is replaced whole
        assert cli(capsys, "profiles", "tiny.toml", "-n", 2, "-o", "p.h5", "--csv", "traces")[0] == 0
        assert stat.S_IMODE(os.stat("traces").st_mode) == 0o750
        assert cli(capsys, "profiles", "tiny.toml", "-n", 3, "-o", "p.h5", "--csv", "traces")[0] == 0
        assert sorted(os.listdir("traces")) == [".mcsim-output"] + [f"trace_{k:05d}.csv" for k in range(3)]
    finally:
        os.umask(old)
    assert not [f for f in os.listdir(tmp_path) if f.endswith((".part", ".lock", "-lock"))]


# ------------------------------------------------------------------------------------------
# 2: a checkpoint is bound to the content of every input


def _table_case(tmp_path, rows):
    (tmp_path / "psd.csv").write_text("".join(f"{w},{p}\n" for w, p in rows))
    case_file = tmp_path / "table.toml"
    case_file.write_text('base = "taxi-60"\nduration = 0.5\n[profile.psd]\nkind = "table"\nfile = "psd.csv"\n')
    return str(case_file)


ROWS = [(0.01, 1e-4), (1.0, 1e-6), (10.0, 1e-9)]


def test_resume_refuses_an_edited_psd_table(capsys, tmp_path):
    from mcsim.engine import make_plan, run_ensemble

    case_file = _table_case(tmp_path, ROWS)
    ckpt = str(tmp_path / "r.h5.ckpt")
    plan = make_plan(load_case(case_file), n=64, seed=0, block=16)
    assert run_ensemble(plan, checkpoint=ckpt, stop_after_blocks=1, progress=False) is None
    _table_case(tmp_path, [(0.01, 2e-4), *ROWS[1:]])  # edited between the interrupt and --resume
    with pytest.raises(MCSimError, match=r"the PSD table file '.*psd.csv' changed \(sha256 [0-9a-f]{12}\.\.\. then"):
        run_ensemble(make_plan(load_case(case_file), n=64, seed=0, block=16), checkpoint=ckpt, resume=True, progress=False)
    # the same through the CLI, which names the change in one line and touches nothing
    os.rename(ckpt, tmp_path / "out.h5.ckpt")
    refused(
        capsys,
        tmp_path,
        "run",
        case_file,
        "--n",
        64,
        "--block",
        16,
        "-o",
        tmp_path / "out.h5",
        "--resume",
        fragment="psd.csv' changed",
    )
    # any other change is named too
    _table_case(tmp_path, ROWS)
    err = refused(capsys, tmp_path, "run", case_file, "--n", 128, "--block", 16, "-o", tmp_path / "out.h5", "--resume")
    assert "n was 64, now 128" in err


def test_resume_refuses_other_libraries_or_blas_threads(tmp_path, monkeypatch):
    """The last bits follow the library versions and the BLAS thread count: a resume under
    others would fold two slightly different models into one result."""
    import mcsim.engine.checkpoint as checkpoint
    from mcsim.engine import make_plan, run_ensemble

    plan = make_plan(load_case("taxi-60", {"duration": 0.2}), n=64, seed=0, block=16)
    ckpt = str(tmp_path / "r.ckpt")
    run_ensemble(plan, checkpoint=ckpt, stop_after_blocks=1, progress=False)
    real = checkpoint.numerical_environment
    monkeypatch.setattr(checkpoint, "numerical_environment", lambda: {**real(), "numpy": "0.0.1"})
    with pytest.raises(MCSimError, match=r"numpy was '[0-9.]+', now '0.0.1'"):
        run_ensemble(plan, checkpoint=ckpt, resume=True, progress=False)
    monkeypatch.setattr(checkpoint, "numerical_environment", real)
    # a BLAS that could not run the pinned thread count (simulated by pinning another count)
    monkeypatch.setattr("mcsim.support.blas.BLAS_THREADS", 1)
    run_ensemble(plan, checkpoint=ckpt, stop_after_blocks=1, progress=False)
    monkeypatch.undo()
    with pytest.raises(MCSimError, match=r"blas_threads was '[^']*:1.*OPENBLAS_NUM_THREADS"):
        run_ensemble(plan, checkpoint=ckpt, resume=True, progress=False)


@pytest.mark.parametrize("command", ["run", "analytic"])
def test_numbers_do_not_depend_on_the_blas_thread_setting(tmp_path, command):
    """The model's linear algebra runs on a pinned BLAS thread count (mcsim.support.blas): the same
    datasets, bit for bit, under OPENBLAS_NUM_THREADS=1 or OMP_NUM_THREADS=1 as by default."""
    (tmp_path / "c.toml").write_text('base = "taxi-60"\nduration = 1.0\n')
    args = ["run", "c.toml", "--n", "32", "-q"] if command == "run" else ["analytic", "c.toml", "--method", "pem"]
    base = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    digests = []
    for extra in ({}, {"OPENBLAS_NUM_THREADS": "1"}, {"OMP_NUM_THREADS": "1"}):
        out = f"o{len(digests)}.h5"
        proc = subprocess.run(
            [sys.executable, "-m", "mcsim", *args, "-o", out],
            cwd=tmp_path,
            env={**base, **extra},
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert proc.returncode == 0, proc.stderr
        with h5py.File(tmp_path / out, "r") as f:
            digests.append({k: f[k].attrs["sha256"] for k in ("mean", "var")})
    assert digests[0] == digests[1] == digests[2]


def test_a_case_pins_its_table_and_refuses_a_changed_file(tmp_path):
    case_file = _table_case(tmp_path, ROWS)
    case = load_case(case_file)
    digest = hashlib.sha256((tmp_path / "psd.csv").read_bytes()).hexdigest()
    assert case.profile.psd.sha256 == digest  # recorded when the case loads
    from mcsim.case.config import case_to_toml, loads_case

    text = case_to_toml(case)
    assert loads_case(text).profile.psd.sha256 == digest
    _table_case(tmp_path, [(0.01, 3e-4), *ROWS[1:]])
    with pytest.raises(MCSimError, match="changed since the case was loaded"):
        loads_case(text)  # a result file's case replayed against an edited table


# ------------------------------------------------------------------------------------------
# 3: every dataset checksummed, every reader checks


def _flip(path, dataset, at=3):
    with h5py.File(path, "r") as f:
        ds = f[dataset]
        off = ds.id.get_chunk_info(0).byte_offset if ds.chunks else ds.id.get_offset()
    data = bytearray(open(path, "rb").read())
    data[off + at] ^= 0x01
    open(path, "wb").write(bytes(data))


def test_verify_and_readers_catch_a_flipped_byte(capsys, tmp_path, tiny):
    from mcsim.analytic import AnalyticResult
    from mcsim.ensemble.results import EnsembleResult

    os.chdir(tmp_path)
    assert cli(capsys, "run", tiny, "--n", 16, "-o", "r.h5", "-q", "--trajectories", 2)[0] == 0
    assert cli(capsys, "analytic", tiny, "--method", "pem", "-o", "a.h5")[0] == 0
    assert cli(capsys, "profiles", tiny, "-n", 3, "-o", "p.h5")[0] == 0
    code, out, _ = cli(capsys, "verify", "r.h5", "a.h5", "p.h5")
    assert code == 0 and out.split() == ["r.h5:", "ok", "a.h5:", "ok", "p.h5:", "ok"]
    good = open("r.h5", "rb").read()
    for dataset, reason in (
        ("t", "fails its fletcher32 checksum"),
        ("n_realizations", "differs from its digest"),
        ("mean", "fletcher32"),
    ):
        open("r.h5", "wb").write(good)
        _flip("r.h5", dataset)
        code, out, err = cli(capsys, "verify", "r.h5")
        assert code == 1 and f"dataset '{dataset}'" in out and reason in out and "damaged" in out
        assert_one_line_error(code, err, expect_code=1)
        with pytest.raises(MCSimError, match=f"result file 'r.h5' is damaged: dataset '{dataset}'"):
            EnsembleResult.from_hdf5("r.h5")
    # an attribute changed by hand (the seed) is caught by the file's attribute digest
    open("r.h5", "wb").write(good)
    with h5py.File("r.h5", "r+") as f:
        f.attrs["seed"] = 7
    assert verify_file("r.h5") == ["the file's attributes differ from their digest"]
    with pytest.raises(MCSimError, match="damaged"):
        EnsembleResult.from_hdf5("r.h5")
    _flip("a.h5", "var")
    with pytest.raises(MCSimError, match="result file 'a.h5' is damaged: dataset 'var'"):
        AnalyticResult.from_hdf5("a.h5")
    _flip("p.h5", "h")
    assert "dataset 'h' fails its fletcher32 checksum" in verify_file("p.h5")[0]
    assert verify_file("missing.h5") == ["the file does not exist"]


# ------------------------------------------------------------------------------------------
# 4: sizes and steps estimated before allocation


@pytest.mark.parametrize(
    "args, fragment",
    [
        (["run", "taxi-60", "--n", 10**12, "-o", "r.h5"], "n = 1000000000000: accepted an integer in [2,"),
        (["run", "taxi-60", "--n", 10**8, "--trajectories", 10**7, "-o", "r.h5"], "of memory; this machine has"),
        (["run", "taxi-60", "--n", 16, "--output-dt", 1e6, "-o", "r.h5"], "<= duration = 20"),
        (["run", "taxi-60", "--n", 16, "--seed", 2**64, "-o", "r.h5"], "seed = 18446744073709551616"),
        (["run", "taxi-60", "--n", 16, "--block", 10**9, "-o", "r.h5"], "block = 1000000000"),
        (["profiles", "taxi-60", "--dx", 1e-9, "-o", "p.h5"], "profile points"),
        (["profiles", "taxi-60", "--length", 1e12, "-o", "p.h5"], "profile points"),
        (["profiles", "taxi-60", "--count", 10**12, "-o", "p.h5"], "count = 1000000000000"),
        (["profiles", "taxi-60", "--count", 10**6, "--dx", 0.01, "-o", "p.h5"], "free"),
        (["analytic", "taxi-60", "--method", "pem", "--output-dt", 1e6, "-o", "a.h5"], "<= duration"),
    ],
)
def test_sizes_are_checked_before_allocation(capsys, tmp_path, args, fragment):
    os.chdir(tmp_path)
    t0 = time.perf_counter()
    refused(capsys, tmp_path, *args, fragment=fragment)
    assert time.perf_counter() - t0 < 60  # an answer, not hours of work (a generous bound; typically < 2 s)


@pytest.mark.parametrize(
    "case_text, fragment",
    [
        ("dt = 1e-300\n", "case key 'dt' = 1e-300"),
        ("dt = 1e-9\n", "steps per realisation"),
        ("[runway]\nn_modes = 100000000\n", "runway.n_modes"),
        ("[runway]\nn_modes = 1e8\n", "runway.n_modes"),
        ("[wing]\nfe_elements = 100000000\n", "wing.left.fe_elements"),
    ],
)
def test_case_sizes_are_refused_when_the_case_loads(capsys, tmp_path, case_text, fragment):
    path = tmp_path / "c.toml"
    path.write_text('base = "taxi-60"\n' + case_text)
    refused(capsys, tmp_path, "run", path, "--n", 16, "-o", tmp_path / "r.h5", fragment=fragment)


def test_a_step_changed_by_output_rounding_is_reported(capsys, tmp_path, tiny):
    code, _, err = cli(capsys, "run", tiny, "--n", 16, "--output-dt", 0.015, "-o", tmp_path / "r.h5", "-q")
    assert code == 0
    assert err.count("mcsim: warning: output_dt = 0.015 s with dt = 0.000625 s") == 1 and "steps of" in err


# ------------------------------------------------------------------------------------------
# 5: physical ranges, and a run whose numbers are not finite never succeeds


@pytest.mark.parametrize(
    "override, key",
    [
        ({"aircraft": {"sprung_mass": 1e300}}, "aircraft.sprung_mass"),
        ({"aircraft": {"gravity": 1e308}}, "aircraft.gravity"),
        ({"profile": {"psd": {"kind": "iso8608", "waviness": 500.0}}}, "profile.psd.waviness"),
    ],
)
def test_values_that_broke_the_numbers_are_refused(override, key):
    with pytest.raises(MCSimError, match=key.replace(".", r"\.")):
        load_case("taxi-60", override)


def test_a_table_whose_integral_overflows_is_refused(tmp_path):
    case_file = _table_case(tmp_path, [(1e-300, 1e300), (1e300, 1e300)])
    with pytest.raises(MCSimError, match="variance\\) is not finite"):
        load_case(case_file)


_ALL_NONFINITE = "all 32 realisations failed: the state or an output became non-finite"


def test_all_failed_or_non_finite_runs_exit_non_zero_and_write_nothing(capsys, tmp_path, tiny, monkeypatch):
    from mcsim.engine import worker
    from mcsim.support.status import STATUS_NONFINITE

    real, road = worker.integrate, worker._road

    def failing(plan, indices, inputs=None, **kw):
        Y, rec, steps = real(plan, indices, inputs, **kw)
        rec.status[:] = STATUS_NONFINITE
        return Y, rec, steps

    with monkeypatch.context() as m:  # the stored path (the folded one never reports a failure)
        m.setattr(worker, "_folded_block", lambda plan, idx, prep: None)
        m.setattr(worker, "integrate", failing)
        out = tmp_path / "r.h5"
        code, _, err = cli(capsys, "run", tiny, "--n", 32, "-o", out, "-q")
        assert_one_line_error(code, err, expect_code=1, fragment=_ALL_NONFINITE)
        assert not os.path.exists(out) and not os.path.exists(str(out) + ".ckpt")

        def nan_outputs(plan, indices, inputs=None, **kw):
            Y, rec, steps = real(plan, indices, inputs, **kw)
            Y[:, 0, :] = np.inf  # a channel overflowing while the status says ok
            return Y, rec, steps

        m.setattr(worker, "integrate", nan_outputs)
        code, _, err = cli(capsys, "run", tiny, "--n", 32, "-o", out, "-q")
        assert code == 1 and "mcsim: error:" in err and not os.path.exists(out)

    def overflowing(prep, plan, indices):  # traces that overflow every output, through the kernels
        tr = road(prep, plan, indices)
        return tr._replace(height=np.full_like(tr.height, 1e308), slope=np.full_like(tr.slope, 1e308))

    for extra in ((), ("--trajectories", 2)):  # a plain run folds its moments in the maps; the other stores
        monkeypatch.setattr(worker, "_road", overflowing)
        code, _, err = cli(capsys, "run", tiny, "--n", 32, "-o", out, "-q", *extra)
        assert_one_line_error(code, err, expect_code=1, fragment=_ALL_NONFINITE)
        assert not os.path.exists(out) and not os.path.exists(str(out) + ".ckpt")


# ------------------------------------------------------------------------------------------
# 6: a full disk (file-size limit), for real

_FSIZE = """
import resource, sys
import mcsim.cli.commands, mcsim.engine, mcsim.roughness.profiles
import mcsim.support.budget as budget
if sys.argv[2] == "unforeseen":  # as if the up-front estimate had not seen the limit coming
    original = budget.check_disk
    for module in list(sys.modules.values()):  # every module that bound it at import
        if getattr(module, "check_disk", None) is original:
            module.check_disk = lambda *a, **k: None
resource.setrlimit(resource.RLIMIT_FSIZE, (int(sys.argv[1]), int(sys.argv[1])))
from mcsim.cli.commands import main
main(sys.argv[3:])
"""


@pytest.mark.parametrize("mode", ["foreseen", "unforeseen"])
@pytest.mark.parametrize("limit", [100_000, 2_500_000])  # nothing fits; the checkpoint fits, the result not
def test_file_size_limit_is_one_line_and_keeps_files(tmp_path, mode, limit):
    script = tmp_path / "fsize.py"
    script.write_text(_FSIZE)
    (tmp_path / "tiny.toml").write_text('base = "taxi-60"\nduration = 2.0\n')
    (tmp_path / "r.h5").write_text("an earlier result")
    before = snapshot(tmp_path)
    run = ["run", "tiny.toml", "--n", "64", "--block", "16", "-o", "r.h5", "-q", "--checkpoint-every", "0", "--output-dt", "0.00125"]
    for args in (run, ["profiles", "tiny.toml", "-n", "300", "-o", "r.h5"]):
        proc = subprocess.run(
            [sys.executable, str(script), str(limit), mode, *args], cwd=tmp_path, capture_output=True, text=True, timeout=300
        )
        assert proc.returncode in (1, 2), proc.stderr  # an exit status, not a signal
        assert_one_line_error(proc.returncode, proc.stderr, expect_code=proc.returncode)
        # unforeseen: the write itself hit the limit, not the estimate before any work
        assert ("ulimit -f" in proc.stderr) == (mode == "foreseen"), proc.stderr
        assert (tmp_path / "r.h5").read_text() == "an earlier result"
        left = {k for k in snapshot(tmp_path) if k not in before}
        assert not [k for k in left if k.endswith((".part", ".lock", "-lock"))], left
        assert left <= {"r.h5.ckpt"}
        if left:  # the last checkpoint is intact and the message says how to continue
            assert verify_file(str(tmp_path / "r.h5.ckpt")) == [] and "--resume" in proc.stderr
            os.remove(tmp_path / "r.h5.ckpt")


# ------------------------------------------------------------------------------------------
# 7: one line where a traceback was


@pytest.mark.parametrize(
    "case_text, fragment",
    [
        ("[name]\nx = 1\n", "case key 'name'"),
        ("duration = " + "[" * 900 + "]" * 900 + "\n", "nested too deeply"),
        ("x = " + "{a = " * 20000 + "1" + "}" * 20000 + "\n", "nested too deeply"),
    ],
)
def test_malformed_cases_are_one_line(capsys, tmp_path, case_text, fragment):
    path = tmp_path / "c.toml"
    path.write_text('base = "taxi-60"\n' + case_text)
    for cmd in (["modes", path], ["run", path, "--n", 16, "-o", tmp_path / "r.h5"]):
        refused(capsys, tmp_path, *cmd, fragment=fragment)


@pytest.mark.parametrize(
    "args, fragment",
    [
        (["run", "taxi-60", "--n", 16, "-o", "r.h5", "--dask", "no scheduler here"], "dask = 'no scheduler here'"),
        (["run", "taxi-60", "--n", 16, "-o", "r.h5", "--dask", "local:0"], "local:K with 1 <= K"),
        (["run", "taxi-60", "--n", 16, "-o", "r.h5", "--checkpoint-every", "nan"], "checkpoint-every = nan"),
        (["converge", "taxi-60", "--replications", 0], "replications = 0"),
        (["run", "taxi-60", "--n", 16, "-o", "r.h5", "--resume"], "no checkpoint"),
    ],
)
def test_options_that_gave_tracebacks(capsys, tmp_path, args, fragment, monkeypatch):
    os.chdir(tmp_path)
    refused(capsys, tmp_path, *args, fragment=fragment, before_case=True, monkeypatch=monkeypatch)


def test_an_unreachable_dask_scheduler_is_one_line(capsys, tmp_path, tiny, monkeypatch):
    pytest.importorskip("distributed")
    monkeypatch.setattr("mcsim.engine.executors.DASK_CONNECT_TIMEOUT", 1.0)
    refused(
        capsys,
        tmp_path,
        "run",
        tiny,
        "--n",
        16,
        "-o",
        tmp_path / "r.h5",
        "--dask",
        "tcp://127.0.0.1:9",
        fragment="no scheduler answered",
    )


def test_a_stationary_aircraft_runs_and_agrees_with_pem(tmp_path):
    """speed_kmh = 0 named no key; now it runs: the gear sits on one random height, so the
    response's variance tends to the static response to that height, as pem gives it."""
    from mcsim.analytic import analytic_statistics
    from mcsim.engine import make_plan, run_ensemble

    case = load_case("taxi-60", {"duration": 3.0, "motion": {"speed_kmh": 0.0}, "runway": {"coupling": "frozen"}})
    mc = run_ensemble(make_plan(case, n=512, seed=3, channels=["z1.disp", "tyre.force"]), progress=False)
    assert mc.untrustworthy() is None
    pem = analytic_statistics(case, "pem", channels=["z1.disp", "tyre.force"])
    i = -1
    for c in range(2):
        se = mc.var[c, i] * math.sqrt(2.0 / (mc.n_realizations - 1))
        assert abs(mc.var[c, i] - pem.var[c, i]) < 5 * se + 1e-3 * pem.var[c, i]


# ------------------------------------------------------------------------------------------
# 8: concurrency and signals, for real


def _start(tmp_path, *args):
    return subprocess.Popen(
        [sys.executable, "-m", "mcsim", *map(str, args)], cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


def _wait_for(path, proc, timeout=120.0):
    t0 = time.time()
    while not os.path.exists(path):
        assert proc.poll() is None, proc.communicate()
        assert time.time() - t0 < timeout
        time.sleep(0.05)


LONG = 'base = "taxi-60"\nduration = 2.0\n'  # 3200 steps; n = 20000 is about 10 s of work on one thread
N_LONG = 20000
# interrupted as soon as its first block is checkpointed, then resumed and run whole: about 5 s
# of work on one thread leaves the signal ample time, and the two full runs stay short
N_SIGNAL = 6000


@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_signals_checkpoint_and_resume_to_the_same_numbers(tmp_path, sig, code):
    (tmp_path / "long.toml").write_text(LONG)
    args = ["run", "long.toml", "--n", N_SIGNAL, "--block", 64, "--workers", 1, "-o", "r.h5", "-q", "--checkpoint-every", 0]
    proc = _start(tmp_path, *args)
    _wait_for(tmp_path / "r.h5.ckpt", proc)  # a block is folded: the run is integrating
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == code, err
    lines = [x for x in err.strip().splitlines() if not x.startswith("mcsim: note: about")]  # the run's time estimate
    assert len(lines) == 1 and "Traceback" not in err and "realisations are saved in the checkpoint 'r.h5.ckpt'" in lines[0]
    assert lines[0].endswith("--resume") and "continue with: mcsim run long.toml" in lines[0]
    assert not (tmp_path / "r.h5").exists() and verify_file(str(tmp_path / "r.h5.ckpt")) == []
    if sig != signal.SIGTERM:
        return
    args[args.index("--workers") + 1] = 2  # the numbers do not depend on the thread count: resumed on two
    proc = subprocess.run(
        [sys.executable, "-m", "mcsim", *map(str, args), "--resume"], cwd=tmp_path, capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, proc.stderr
    from mcsim.ensemble.results import EnsembleResult

    resumed = EnsembleResult.from_hdf5(str(tmp_path / "r.h5"))
    # the reference is the same command uninterrupted, in a process of the same environment (the
    # model's last bits follow the BLAS thread count, which an earlier Dask test may have set)
    args[args.index("r.h5")] = "whole.h5"
    proc = subprocess.run([sys.executable, "-m", "mcsim", *map(str, args)], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    whole = EnsembleResult.from_hdf5(str(tmp_path / "whole.h5"))
    assert np.array_equal(resumed.mean, whole.mean) and np.array_equal(resumed.var, whole.var)
    assert np.array_equal(resumed.status, whole.status)
    # the counters are the whole run's, not the resumed part's
    assert resumed.attrs["steps_total"] == whole.attrs["steps_total"] == N_SIGNAL * 3200
    assert sorted(os.listdir(tmp_path)) == ["long.toml", "r.h5", "whole.h5"]


def test_two_runs_on_one_output(tmp_path):
    (tmp_path / "long.toml").write_text(LONG)
    first = _start(tmp_path, "run", "long.toml", "--n", N_LONG, "--workers", 1, "-o", "r.h5", "-q")
    _wait_for(tmp_path / ".r.h5.mcsim-lock", first)
    second = subprocess.run(
        [sys.executable, "-m", "mcsim", "run", "long.toml", "--n", "32", "-o", "r.h5", "-q"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert_one_line_error(second.returncode, second.stderr, fragment=f"being written by another mcsim command (pid {first.pid})")
    first.send_signal(signal.SIGTERM)
    first.communicate(timeout=120)
    assert first.returncode == 143


def test_kill_9_leftovers_are_cleaned_by_the_next_run(tmp_path):
    (tmp_path / "long.toml").write_text(LONG)
    args = ["run", "long.toml", "--n", 2000, "--block", 16, "--workers", 1, "-o", "r.h5", "-q", "--checkpoint-every", 0]
    proc = _start(tmp_path, *args)
    _wait_for(tmp_path / "r.h5.ckpt", proc)
    time.sleep(1.0)
    proc.kill()
    proc.communicate()
    # and one temporary left for certain, by a process that is gone
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    (tmp_path / f".r.h5.{gone.pid}.x1y2z3.part").write_bytes(b"half a file")
    (tmp_path / f".r.h5.ckpt.{gone.pid}.a1b2c3.part").write_bytes(b"half a checkpoint")
    proc = subprocess.run(
        [sys.executable, "-m", "mcsim", *map(str, args), "--resume"], cwd=tmp_path, capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, proc.stderr
    assert sorted(os.listdir(tmp_path)) == ["long.toml", "r.h5"]


# ------------------------------------------------------------------------------------------
# the property: every numeric case key and every CLI number, attacked

BAD_VALUES = [math.nan, math.inf, -math.inf, 0, -1, 1e300, 1e-300, "x", 10**30]


def _numeric_keys():
    """``(label, override builder)`` for every numeric case key (arrays as one-element arrays)."""
    context = {
        "profile.psd (iso8608)": {"kind": "iso8608"},
        "profile.modulation": {"shape": "patch", "start": 150.0, "end": 200.0},
    }
    out = [("duration", lambda v: {"duration": v}), ("dt", lambda v: {"dt": v})]
    for prefix, cls in _SECTIONS:
        section = prefix.split(" ")[0]
        for f in dataclasses.fields(cls):
            check = f.metadata["check"]
            if check.startswith("choice:") or check in ("bool", "string", "optional_sha256", "stores"):
                continue
            array = check in ("poly", "polyx")
            extra = context.get(prefix, {})

            def build(v, section=section, name=f.name, array=array, extra=extra):
                v = [v] if array else v
                if section == "wing.stores[i]":
                    store = {"position": 0.5, "mass": 10.0, name: v}
                    return {"wing": {"stores": [store]}}
                layer = {**extra, name: v}
                for part in reversed(section.split(".")):
                    layer = {part: layer}
                return layer

            out.append((f"{section}.{f.name}", build))
    return out


NUMERIC_KEYS = _numeric_keys()


def test_the_property_covers_every_numeric_key():
    labels = {k for k, _ in NUMERIC_KEYS}
    assert {
        "aircraft.sprung_mass",
        "wing.fe_elements",
        "wing.stores[i].mass",
        "profile.psd.waviness",
        "profile.modulation.taper",
    } <= labels
    assert len(labels) >= 50


@pytest.mark.parametrize("label, build", NUMERIC_KEYS, ids=[k for k, _ in NUMERIC_KEYS])
def test_every_numeric_case_key_refuses_in_one_line_or_runs_finite(label, build):
    from mcsim.engine import make_plan, run_ensemble

    for v in BAD_VALUES:
        over = build(v)
        over.setdefault("duration", 0.2)
        try:
            case = load_case("taxi-60", over)
            result = run_ensemble(make_plan(case, n=16, seed=0, channels=["z1.disp", "tyre.force"]), workers=1, progress=False)
        except MCSimError as exc:
            msg = str(exc)
            assert "\n" not in msg and msg, (label, v)
            leaf = label.split(".")[-1].split("[")[0]
            assert leaf in msg or label.split(".")[0] in msg, (label, v, msg)
            continue
        assert result.untrustworthy() is None, (label, v, result.untrustworthy())


def _cli_numbers():
    """``(command args before the option, option, default)`` for every numeric CLI option."""
    return [
        (["run", "{tiny}", "--n", "16", "-o", "r.h5", "-q"], "--n", None),
        (["run", "{tiny}", "-o", "r.h5", "-q", "--n", "16"], "--seed", "0"),
        (["run", "{tiny}", "--n", "16", "-o", "r.h5", "-q"], "--block", None),
        (["run", "{tiny}", "--n", "16", "-o", "r.h5", "-q"], "--workers", None),
        (["run", "{tiny}", "--n", "16", "-o", "r.h5", "-q"], "--output-dt", None),
        (["run", "{tiny}", "--n", "16", "-o", "r.h5", "-q", "--cov2", "z1.disp:z1.disp"], "--cov2-dt", None),
        (["run", "{tiny}", "--n", "16", "-o", "r.h5", "-q"], "--trajectories", "0"),
        (["run", "{tiny}", "--n", "16", "-o", "r.h5", "-q", "--method", "dopri54"], "--rtol", None),
        (["run", "{tiny}", "--n", "16", "-o", "r.h5", "-q", "--method", "dopri54"], "--atol", None),
        (["run", "{tiny}", "--n", "16", "-o", "r.h5", "-q"], "--checkpoint-every", None),
        (["profiles", "{tiny}", "-o", "p.h5"], "--count", None),
        (["profiles", "{tiny}", "-o", "p.h5"], "--seed", "0"),
        (["profiles", "{tiny}", "-o", "p.h5"], "--length", None),
        (["profiles", "{tiny}", "-o", "p.h5"], "--dx", None),
        (["analytic", "{tiny}", "--method", "pem", "-o", "a.h5"], "--output-dt", None),
        (["analytic", "{tiny}", "--method", "pem", "-o", "a.h5", "--cov2", "z1.disp:z1.disp"], "--cov2-dt", None),
        (["validate", "{tiny}", "-o", "v"], "--n", None),
        (["validate", "{tiny}", "-o", "v", "--n", "16"], "--seed", "0"),
        (["validate", "{tiny}", "-o", "v", "--n", "16"], "--workers", None),
        (["converge", "{tiny}", "-o", "c"], "--max-n", None),
        (["converge", "{tiny}", "-o", "c"], "--replications", None),
        (["converge", "{tiny}", "-o", "c"], "--workers", None),
        (["paper", "-o", "pp"], "--n", None),
        (["paper", "-o", "pp", "--n", "16"], "--seed", "0"),
        (["paper", "-o", "pp", "--n", "16"], "--workers", None),
        (["bench", "--no-scaling"], "--n", None),
        (["bench", "--no-scaling"], "--workers", None),
        (["bench", "--no-scaling"], "--baseline-duration", None),
    ]


CLI_NUMBERS = _cli_numbers()


@pytest.mark.parametrize("args, option, default", CLI_NUMBERS, ids=[f"{a[0]}{o}" for a, o, _ in CLI_NUMBERS])
def test_every_cli_number_refuses_in_one_line_or_finishes_finite(capsys, tmp_path, args, option, default):
    os.chdir(tmp_path)
    (tmp_path / "tiny.toml").write_text(TINY)
    for v in BAD_VALUES:
        text = repr(v) if isinstance(v, float) else str(v)
        if text == default:
            continue  # the documented default is not a bad value
        argv = [a.replace("{tiny}", "tiny.toml") for a in args] + [option, text]
        before = snapshot(tmp_path)
        code, _, err = cli(capsys, *argv)
        assert "Traceback" not in err and code in (0, 2), (argv, code, err)
        if code == 2:
            assert_one_line_error(code, err)
            assert snapshot(tmp_path) == before, argv
            continue
        # finished: its numbers are finite and its file whole
        for name in ("r.h5", "a.h5", "p.h5"):
            if os.path.exists(name):
                assert verify_file(name) == [], (argv, name)
                with h5py.File(name, "r") as f:
                    for key in ("mean", "var", "h"):
                        if key in f:
                            assert np.all(np.isfinite(f[key][...])), (argv, key)
                os.remove(name)
        for folder in ("v", "c", "pp"):
            if os.path.isdir(folder):
                import shutil

                shutil.rmtree(folder)


# ------------------------------------------------------------------------------------------
# the documentation holds the one table of case keys


def test_reliability_doc_holds_the_case_key_table_and_names_its_tests():
    doc = open(os.path.join(ROOT, "docs", "reliability.md")).read()
    start = doc.index("<!-- case-keys:start -->") + len("<!-- case-keys:start -->\n")
    end = doc.index("<!-- case-keys:end -->")
    assert doc[start:end] == case_keys_markdown(), (
        "regenerate with: python -c 'from mcsim.case.config import case_keys_markdown as t; print(t())'"
    )
    import re

    named = set(re.findall(r"`(?:tests/(\w+)\.py::)?(test_\w+)`", doc))
    assert len(named) >= 20
    for module, name in named:
        source = open(os.path.join(ROOT, "tests", f"{module or 'test_reliability'}.py")).read()
        assert f"def {name}(" in source, (module, name)


@pytest.mark.parametrize(
    "error, code, fragment",
    [
        (RuntimeError("a bug"), 70, "internal error (RuntimeError: a bug); nothing was written; please report it"),
        (MemoryError(), 1, "out of memory"),
        (OSError(5, "Input/output error", "x.h5"), 1, "Input/output error ('x.h5')"),
    ],
)
def test_unexpected_failures_are_one_line_with_their_exit_status(capsys, monkeypatch, error, code, fragment):
    """Whatever escapes the checks (a bug, memory, the operating system) is still one line, with
    the documented exit status; MCSIM_DEBUG=1 shows the traceback of a bug instead."""

    def broken(model):
        raise error

    monkeypatch.setattr(mcsim.cli.commands, "modes_summary", broken)
    got = cli(capsys, "modes", "taxi-60")
    assert_one_line_error(got[0], got[2], expect_code=code, fragment=fragment)
    if code == 70:
        monkeypatch.setenv("MCSIM_DEBUG", "1")
        with pytest.raises(RuntimeError, match="a bug"):
            main(["modes", "taxi-60"])


def test_a_benchmark_result_never_writes_over_one_of_the_same_day(tmp_path):
    """Two benchmarks on one day keep both results: the second takes the next free suffix."""
    from mcsim.cli.bench import record_results

    first = record_results({"x": 1}, "bench", str(tmp_path))
    second = record_results({"x": 2}, "bench", str(tmp_path))
    assert first != second and os.path.basename(second) == os.path.basename(first)[: -len(".json")] + "b.json"
    assert json.load(open(first))["x"] == 1 and json.load(open(second))["x"] == 2


def test_a_benchmark_result_that_cannot_be_written_leaves_nothing(tmp_path, monkeypatch):
    """A full disk while a result is written: an error, and no partial result file, nor its
    temporary, in the folder; the day's earlier result untouched."""
    import errno

    from mcsim.cli import bench

    first = bench.record_results({"x": 1}, "bench", str(tmp_path))
    before = open(first).read()

    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(bench.os, "fsync", full)
    with pytest.raises(OSError, match="No space"):
        bench.record_results({"x": 2}, "bench", str(tmp_path))
    assert sorted(os.listdir(tmp_path)) == [os.path.basename(first)] and open(first).read() == before
