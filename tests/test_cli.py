"""The command line: cases, show, modes, and one-line errors with exit status 2."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from mcsim.cli.commands import main


def run(capsys, *args):
    with pytest.raises(SystemExit) as ex:
        main(list(args))
    out = capsys.readouterr()
    return ex.value.code, out.out, out.err


def test_cases_lists_the_nine_and_the_oleo_variants(capsys):
    code, out, _ = run(capsys, "cases")
    lines = out.strip().splitlines()
    assert code == 0 and len(lines) == 12 and "oleo-pneumatic" in lines[9]
    assert lines[1].startswith("taxi-60") and "60 km/h" in lines[1]


def test_modes_json(capsys, tmp_path):
    code, out, _ = run(capsys, "modes", "taxi-60", "--json")
    data = json.loads(out)
    assert code == 0
    assert len(data["wing"]["L"]["omega"]) == 3 and len(data["wing"]["R"]["omega"]) == 3
    assert len(data["runway"]["omega"]) == 3
    assert len(data["eigenvalues"]) == 2 * 11
    # frequencies in rad/s: the runway's sqrt((E I k^4 + k_f) / m_p)
    k = np.pi / 1400.0
    assert data["runway"]["omega"][0] == pytest.approx(np.sqrt((1.38e7 * k**4 + 1.7e8) / 3620.0))
    # a TOML path works the same way and its changes show
    path = tmp_path / "stiff.toml"
    path.write_text('base = "taxi-60"\n[wing.left]\nroot_stiffness = 2.8696e7\n')
    code, out, _ = run(capsys, "modes", str(path), "--json")
    d2 = json.loads(out)
    assert d2["wing"]["L"]["omega"][0] > 1.9 * data["wing"]["L"]["omega"][0]
    assert d2["wing"]["R"]["omega"] == data["wing"]["R"]["omega"]


def test_modes_table_and_show(capsys):
    code, out, _ = run(capsys, "modes", "landing-0.6")
    assert code == 0 and "wing L: 3 modes" in out and "-423.6" in out
    code, out, _ = run(capsys, "show", "takeoff-2.0")
    assert code == 0 and 'base = "takeoff-2.0"' in out and "acceleration = 2.0" in out


@pytest.mark.parametrize(
    "args, fragment",
    [
        (["modes", "no-such-case"], "neither a built-in case"),
        (["show"], "Missing argument"),
        (["frobnicate"], "No such command"),
        (["modes", "taxi-60", "--bogus"], "No such option"),
    ],
)
def test_errors_are_one_line_exit_2(capsys, args, fragment):
    code, out, err = run(capsys, *args)
    assert code == 2
    assert err.startswith("mcsim: error:") and fragment in err
    assert err.count("\n") == 1 and "Traceback" not in err


def test_the_command_leaves_at_once_with_its_status_and_every_line(tmp_path):
    """The command ends without the interpreter's teardown: its status, and everything it wrote
    to a pipe, unbuffered text included, arrive; a thread still at work is waited for."""
    leave = "from mcsim.cli.commands import _leave\n"
    buffered = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}  # as a user's shell has it
    proc = subprocess.run(
        [sys.executable, "-c", leave + "import sys\nprint('last line', end='')\nsys.stderr.write('err')\n_leave(3)"],
        capture_output=True,
        text=True,
        env=buffered,
    )
    assert (proc.returncode, proc.stdout, proc.stderr) == (3, "last line", "err")
    flag = tmp_path / "done"
    work = f"(time.sleep(0.5), open({str(flag)!r}, 'w').write('x'))"
    worker = f"import threading, time\nthreading.Thread(target=lambda: {work}).start()\n"
    proc = subprocess.run([sys.executable, "-c", leave + worker + "_leave(0)"], capture_output=True, text=True)
    assert proc.returncode == 0 and flag.read_text() == "x"
    proc = subprocess.run([sys.executable, "-c", leave + "_leave(None)"], capture_output=True, text=True)
    assert proc.returncode == 0
    out = tmp_path / "r.h5"
    (tmp_path / "short.toml").write_text('base = "taxi-60"\nduration = 0.5\n')
    proc = subprocess.run(
        [sys.executable, "-m", "mcsim", "run", "short.toml", "--n", "16", "-o", str(out)],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.rstrip().endswith(str(out)) and out.exists()


def test_console_script_bad_file(tmp_path):
    """The installed entry point, as a user runs it: no traceback, exit 2, nothing written."""
    bad = tmp_path / "bad.toml"
    bad.write_text('base = "taxi-60"\n[aircraft]\nsprung_mass = -3\n')
    before = set(os.listdir(tmp_path))
    proc = subprocess.run([sys.executable, "-m", "mcsim", "modes", str(bad)], capture_output=True, text=True, cwd=tmp_path)
    assert proc.returncode == 2
    assert proc.stderr.strip() == ("mcsim: error: case key 'aircraft.sprung_mass' = -3: accepted a finite number in [1, 1e+07] (kg)")
    assert proc.stdout == "" and set(os.listdir(tmp_path)) == before


def test_bench_prints_the_cases_warnings_as_lines_each_once(capsys, monkeypatch):
    """``mcsim bench`` runs built-in cases whose output grids warn (take-off 1.8's 33.33 s): the
    warnings reach the user as ``mcsim: warning:`` lines, each once, not as Python's warnings
    with their source lines, once per run."""
    import warnings

    import mcsim.cli.bench as bench
    from mcsim.support.errors import MCSimWarning

    def fake_bench(**kw):
        for _ in range(3):
            warnings.warn("output_dt = 0.01 s with dt = 0.000625 s over 33.3333 s", MCSimWarning, stacklevel=1)
        return {}

    monkeypatch.setattr(bench, "run_bench", fake_bench)
    monkeypatch.setattr(bench, "format_table", lambda res: "table")
    code, out, err = run(capsys, "bench")
    assert code == 0 and out.strip() == "table"
    assert err.splitlines() == ["mcsim: warning: output_dt = 0.01 s with dt = 0.000625 s over 33.3333 s"]


def test_the_worst_channel_s_error_carries_an_interval_for_every_channel_at_once():
    """The headline picks the worst of m channels, so its interval is the one that holds for all
    m at once (Bonferroni over them, Student's t with the K - 1 batches' degrees of freedom): a
    channel that is off by chance alone does not read as a significant error."""
    from scipy.stats import t as student

    from mcsim.cli.commands import _how_far_text

    def row(channel, err, half, K=5):
        return {"statistic": "var", "channel": channel, "rel_error": err, "rel_error_ci": [err - half, err + half], "batches": K}

    rows = [row("a", 0.01, 0.03), row("b", 0.0739, 0.0384), row("c", -0.02, 0.03)] + [row(f"d{k}", 0.0, 0.02) for k in range(24)]
    rows.append({"statistic": "mean", "channel": "b", "rel_error": 0.9, "rel_error_ci": [0.8, 1.0], "batches": 5})
    text = _how_far_text(rows)
    half = 0.0384 * student.isf(0.025 / 27, 4) / student.isf(0.025, 4)
    assert half > 0.0739  # the pointwise interval excludes zero, the family's does not
    band = f"[{100 * (0.0739 - half):+.2f}, {100 * (0.0739 + half):+.2f}]"
    assert text == f"; variance off by +7.39 % on average (b; {band} at 95 % over the 27 channels)"
    # one channel, or no batches: its own interval, said to be at 95 %
    assert _how_far_text([row("b", 0.0739, 0.0384)]) == "; variance off by +7.39 % on average (b; [+3.55, +11.23] at 95 %)"
    assert (
        _how_far_text([{"statistic": "var", "channel": "b", "rel_error": 0.05, "rel_error_ci": None}])
        == "; variance off by +5.00 % on average (b)"
    )
    assert _how_far_text([]) == ""
