"""mcsim validate (issue 6, in part): Monte Carlo against the analytical methods."""

import json
import math
import os

import numpy as np
import pytest
from conftest import assert_figure

from mcsim import MCSimError, load_case
from mcsim.model.coupled import build_model
from mcsim.validation.validate import applicable_methods, validate


def test_frozen_case_agrees_with_exact_and_pem_and_rejects_published(tmp_path):
    case = load_case("taxi-40", {"runway": {"coupling": "frozen"}, "duration": 6.0})
    assert applicable_methods(case) == ["exact", "published", "pem"]
    out = tmp_path / "v"
    chans = [
        "z1.disp",
        "z1.vel",
        "z2.disp",
        "z2.acc",
        "tyre.force",
        "wingL.1.disp",
        "wingL.2.vel",
        "wingL.root_moment",
        "runway.1.disp",
        "runway.2.vel",
    ]
    summary = validate(case, n=2000, seed=3, out_dir=str(out), channels=chans)
    res = summary["results"]
    for m in ("exact", "pem"):
        rs = [r for r in res if r["method"] == m]
        assert rs and all(r["agrees"] for r in rs), [r for r in rs if not r["agrees"]]
        # output times are strongly correlated: the coverage of one channel is a noisy statistic,
        # its mean over the comparisons much less so
        cov = np.mean([r["coverage"] for r in rs])
        assert 0.91 <= cov <= 0.99, cov
    pub_var = [r for r in res if r["method"] == "published" and r["statistic"] == "var"]
    assert not any(r["agrees"] for r in pub_var)
    # frozen at constant speed: the run's random part came from the exact maps, so no variance
    # bias of the tableau is subtracted; the mean (the stage kernel's) keeps its measured bias
    rows = summary["integrator"]
    assert rows and all(r["variance"] == "exact maps" and r["var_bias_of_peak"] == 0.0 for r in rows)
    assert max(r["mean_bias_of_peak_sd"] for r in rows) > 0.0
    data = json.loads((out / "summary.json").read_text())
    assert data["case"] == case.name and data["n"] == 2000 and data["seed"] == 3
    assert set(data["results"][0]) >= {"channel", "method", "coverage", "max_abs_z", "rms_z", "agrees"}
    assert (out / "report.md").read_text().startswith("# Validation of")
    assert_figure(out / "tyre_force.png")


def test_moving_case_uses_pem_only_and_refusals(tmp_path):
    assert applicable_methods(load_case("taxi-60")) == ["pem"]
    iso = {"profile": {"psd": {"kind": "iso8608"}}, "runway": {"coupling": "frozen"}}
    assert applicable_methods(load_case("taxi-60", iso)) == ["pem"]  # the closed forms are Gaussian
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "f").write_text("x")
    with pytest.raises(MCSimError, match="holds files mcsim did not write"):
        validate(load_case("taxi-60", {"duration": 0.5}), n=10, out_dir=str(busy), channels=["z1.disp"])


@pytest.mark.slow  # a study: the convergence tables of docs/validation.md on small ensembles (23 s)
def test_convergence_studies():
    from mcsim.validation.converge import dt_study, n_study, np_study

    case = load_case("taxi-40", {"runway": {"coupling": "frozen"}, "duration": 2.0})
    N = n_study(case, counts=(125, 250, 500, 1000, 2000), replications=4)
    assert N["reference"] == "exact"
    assert abs(N["slope"] + 0.5) < 0.1, N
    D = dt_study(load_case("landing-1.2", {"duration": 1.0, "motion": {"acceleration": 0.0}}), steps=(5e-4, 2.5e-4, 1.25e-4))
    assert abs(D["slope"] - 4.0) < 0.3, D
    P = np_study(load_case("taxi-60"), modes=(3, 30, 300, 1200, 3000), n=64, duration=0.5)
    rows = {(r["n_p"], r["residual"]): r for r in P["rows"] if not r["pairs"]}
    # the bowl under the wheel (conventions §3) needs of the order of a thousand modes: with the
    # paper's three the runway is almost rigid; the differences shrink monotonically
    assert abs(rows[3, False]["contact_mean_rel"]) > 0.9 and abs(rows[1200, False]["contact_mean_rel"]) < 0.15
    errs = [abs(rows[m, False]["contact_mean_rel"]) for m in (3, 30, 300, 1200)]
    assert all(a > b for a, b in zip(errs, errs[1:]))
    assert abs(rows[1200, False]["tyre_var_rel"]) < 0.02 < abs(rows[3, False]["tyre_var_rel"])
    # residual flexibility: the bowl at any n_p (the run is 0.5 s: the start-up transient is
    # part of the end value, so a 1e-3 band), and the tyre force near the converged variance;
    # the common seeds make each ratio's paired standard error small
    for m in (3, 30, 300, 1200):
        r = rows[m, True]
        assert abs(r["contact_mean_rel"]) < 1e-3, r
        assert abs(r["tyre_var_rel"]) < 0.01 and abs(r["tyre_var_rel"]) < abs(rows[m, False]["tyre_var_rel"]) / 4, r
        assert 0 < r["tyre_var_se"] < 0.01
    # the residual pairs at the paper's three modes: the bowl still exact, the contact deflection's
    # variance nearer the converged one than the quasi-static residual's
    paired = next(r for r in P["rows"] if r["pairs"])
    assert paired["n_p"] == 3 and abs(paired["contact_mean_rel"]) < 1e-3
    assert abs(paired["contact_var_rel"]) < abs(rows[3, True]["contact_var_rel"])


def test_contact_model_form_study_runs_and_reports_liftoff():
    from mcsim.validation.model_form import contact_study

    rows = contact_study(("landing-1.2",), n=32)
    name, lin_fraction, peak_fraction, uni_fraction, change = rows[0]
    assert name == "landing-1.2" and 0 < lin_fraction <= 1 and uni_fraction == lin_fraction
    assert change["tyre.force"] > 0.01


def test_coupling_model_form_study():
    from mcsim.validation.model_form import coupling_study

    rows = {c: (end, peak) for c, end, peak in coupling_study()}
    assert abs(rows["z1.disp"][0]) < 1e-3 and abs(rows["runway.contact.disp"][0]) > 0.1


@pytest.mark.slow  # a study: the paper's statements checked on small ensembles (39 s)
def test_paper_statements_on_small_ensembles(tmp_path):
    """`mcsim paper` end to end on 16 realisations a case; one statement is decided by the
    linear model itself: the variance cannot depend on the sink velocity (superposition)."""
    from mcsim.validation.paper import paper

    res = paper(str(tmp_path / "p"), n=16, seed=1, analytic="none")
    st = res["statements"]
    assert len(st) >= 15 and all({"section", "statement", "criterion", "holds", "evidence"} <= set(s) for s in st)
    sink = [s for s in st if "sink velocity by more than" in s["criterion"]][0]
    vals = [float(v) for v in sink["evidence"].values()]
    assert not sink["holds"] and (max(vals) - min(vals)) <= 1e-6 * max(vals)
    files = sorted(os.listdir(tmp_path / "p"))
    assert "paper.md" in files and sum(f.startswith("figure") for f in files) == 6


def test_integrator_bias_is_measured_and_removed_where_a_variance_nearly_vanishes():
    """Early in a take-off the switch-on ringing of wing mode 3 (216 rad/s, zeta 3e-4) makes its
    acceleration variance nearly vanish at some output times; there the engine's RK4 differs from
    the sixth-order reference by far more than the sampling error. With its measured bias b(t)
    subtracted, Monte Carlo and pem agree; without it, the test flags the integrator."""
    from mcsim.analytic import analytic_statistics
    from mcsim.engine import make_plan, run_ensemble
    from mcsim.validation.validate import compare, integrator_bias

    case = load_case("takeoff-2.0", {"duration": 2.0})
    chans = ["wingL.3.acc", "z1.disp", "tyre.force"]
    pem = analytic_statistics(case, "pem", channels=chans)
    mc = run_ensemble(make_plan(case, n=2000, seed=4, channels=chans), workers=2, progress=False)
    bias, rows = integrator_bias(case, "rk4", chans, pem, n=2000)
    n_compared = 2 * len(chans) * mc.t.size
    raw = {(r["channel"], r["statistic"]): r for r in compare(mc, pem, "pem", n_compared)}
    fixed = {(r["channel"], r["statistic"]): r for r in compare(mc, pem, "pem", n_compared, bias)}
    assert not raw[("wingL.3.acc", "var")]["agrees"]
    assert all(r["agrees"] for r in fixed.values()), [r for r in fixed.values() if not r["agrees"]]
    # the bias is an integrator effect: tiny against each channel's peak
    assert all(r["negligible"] and r["var_bias_of_peak"] < 5e-3 for r in rows)
    assert integrator_bias(case, "dopri54", chans, pem) == (None, [])


def test_integrator_bias_of_exact_maps_is_pem_s_mean_bias_whatever_the_reference_s_channels():
    """Where the random part comes from the exact maps only the mean has a bias, and it is taken
    from one deterministic run instead of a whole pem: the same numbers as pem's mean, with the
    reference's channels in another order and more of them than asked."""
    from mcsim.analytic.pem import pem_statistics
    from mcsim.validation.validate import integrator_bias

    case = load_case("taxi-60", {"duration": 1.0, "runway": {"coupling": "frozen"}})
    assert build_model(case).time_invariant
    chans = ["tyre.force", "z1.disp"]
    ref = pem_statistics(case, channels=["z2.vel", "z1.disp", "wingL.1.acc", "tyre.force"])
    (b_mean, b_var), rows = integrator_bias(case, "rk4", chans, ref, n=2000, exact_variance=True)
    rk4 = pem_statistics(case, channels=chans, integrator="rk4")
    for k, ch in enumerate(chans):
        np.testing.assert_array_equal(b_mean[k], rk4.mean[k] - ref.mean[ref.channel(ch)])
        assert np.any(b_mean[k] != 0.0)
    assert not np.any(b_var) and [r["variance"] for r in rows] == ["exact maps"] * 2
    (m2, v2), _ = integrator_bias(case, "rk4", chans, ref, n=2000)  # the variance bias too: pem's
    np.testing.assert_array_equal(m2, b_mean)
    np.testing.assert_array_equal(v2[1], rk4.var[1] - ref.var[ref.channel("z1.disp")])


@pytest.mark.slow
@pytest.mark.parametrize("name", ["takeoff-2.0", "landing-1.2"])
def test_long_variable_speed_cases_validate_against_pem(tmp_path, name):
    """The built-in take-off and landing in full (30 s, 40 s; N = 2000): every default channel's
    mean and variance agree with pem, and the engine's RK4 bias stays below one standard error
    of the variance at every channel's peak."""
    summary = validate(load_case(name), n=2000, seed=0, out_dir=str(tmp_path / "v"))
    bad = [r for r in summary["results"] if not r["agrees"]]
    assert not bad, bad
    assert all(r["var_bias_of_peak"] < math.sqrt(2 / 1999) for r in summary["integrator"])


def test_validate_command_line(tmp_path, capsys):
    from mcsim.cli.commands import main

    toml = tmp_path / "short.toml"
    toml.write_text('base = "takeoff-2.0"\nduration = 1.0\n')
    out = tmp_path / "v"
    with pytest.raises(SystemExit) as ex:
        main(["validate", str(toml), "--n", "64", "--channels", "z1.disp,wingL.3.acc", "-o", str(out)])
    text = capsys.readouterr().out
    assert ex.value.code == 0 and "pem: 4 of 4 comparisons agree" in text and "integrator: rk4 bias" in text
    assert (out / "report.md").exists() and (out / "wingL_3_acc.png").exists()
    bad = tmp_path / "b"
    with pytest.raises(SystemExit) as ex:
        main(["validate", str(toml), "--n", "1", "-o", str(bad)])
    err = capsys.readouterr().err
    assert ex.value.code == 2 and err.count("\n") == 1 and "n = 1" in err and not bad.exists()


def _sine_figure(path, k):
    from mcsim.support.plotting import pyplot, save_png

    fig, ax = pyplot().subplots()
    x = np.linspace(0, 1, 200)
    ax.plot(x, np.sin(2 * np.pi * (k + 1) * x), label=f"k = {k}")
    ax.legend()
    save_png(fig, path, dpi=60)


def _broken_figure():
    raise MCSimError("figure 3 cannot be drawn")


def test_figures_drawn_in_worker_processes_are_the_serial_ones(tmp_path):
    """validate's figures are drawn by forked workers: every file is there, byte for byte what
    one process draws, and a figure that fails fails the call."""
    import functools

    from mcsim.support.plotting import draw_all

    for name, workers in (("serial", 1), ("forked", 2)):
        (tmp_path / name).mkdir()
        draw_all([functools.partial(_sine_figure, str(tmp_path / name / f"{k}.png"), k) for k in range(5)], workers=workers)
    for k in range(5):
        assert (tmp_path / "forked" / f"{k}.png").read_bytes() == (tmp_path / "serial" / f"{k}.png").read_bytes()
        assert_figure(tmp_path / "forked" / f"{k}.png", min_width=300, min_height=200)
    tasks = [functools.partial(_sine_figure, str(tmp_path / f"x{k}.png"), k) for k in range(3)] + [_broken_figure]
    with pytest.raises(MCSimError, match="figure 3"):
        draw_all(tasks, workers=2)


_FORK_SCRIPT = """
import os, sys, threading, time
from mcsim.support.plotting import draw_all

held = threading.Lock()

def task(path):
    with held:  # what the allocator or logging does inside a figure
        with open(path, "w") as fh:
            fh.write(str(os.getpid()))

def tasks(tag):
    return [lambda k=k: task(os.path.join(sys.argv[1], f"{tag}{k}")) for k in range(4)]

draw_all(tasks("alone"), workers=2)  # only this thread: forked workers
ready, done = threading.Event(), threading.Event()

def holder():  # holds the lock when draw_all starts and lets go a moment later; alive until the end
    with held:
        ready.set()
        time.sleep(0.5)
    done.wait()

other = threading.Thread(target=holder)
other.start()
ready.wait()
draw_all(tasks("beside"), workers=2)
done.set()
other.join()
"""


def test_figures_are_drawn_in_this_process_while_another_thread_is_alive(tmp_path):
    """A fork copies only the calling thread: a lock another thread holds at that moment stays
    held in the child for ever. So with another thread alive (a notebook, a Dask client) the
    figures are drawn one after the other here, and finish; alone, in forked workers."""
    import os
    import signal
    import subprocess
    import sys

    script = tmp_path / "draw.py"
    script.write_text(_FORK_SCRIPT)
    proc = subprocess.Popen([sys.executable, str(script), str(tmp_path)], stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        _, err = proc.communicate(timeout=120)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)  # and the forked workers stuck on the copied lock
        proc.communicate()
        pytest.fail("draw_all forked beside a thread holding a lock: its workers never finished")
    assert proc.returncode == 0, err
    pid = {p.name: int(p.read_text()) for p in tmp_path.iterdir() if p.name != "draw.py"}
    assert len(pid) == 8
    beside = {pid[f"beside{k}"] for k in range(4)}
    alone = {pid[f"alone{k}"] for k in range(4)}
    assert len(beside) == 1, "with another thread alive, every figure is drawn by the calling process"
    assert not alone & beside, "alone, the figures are drawn by forked workers"


class _Stats:
    """Just what validate's channel figure reads of a result (Monte Carlo or a closed form)."""

    def __init__(self, channels, t, rng, n=None, **attrs):
        self.channels, self.t, self.attrs = list(channels), t, attrs
        shape = (len(channels), t.size)
        self.mean = np.cumsum(rng.standard_normal(shape), axis=1)
        self.var = 1.0 + np.cumsum(rng.random(shape), axis=1)
        self.mean_lo, self.mean_hi = self.mean - 0.5, self.mean + 0.5
        self.var_lo, self.var_hi = 0.9 * self.var, 1.1 * self.var
        self.n_realizations, self.control = n, None

    def channel(self, name):
        return self.channels.index(name)


def test_channel_figures_do_not_depend_on_what_was_drawn_before(tmp_path):
    """validate draws every channel on one figure per process: each file is byte for byte
    the one a new figure gives, whichever channels came before it (so the figures do not
    depend on how they were shared out between the drawing processes)."""
    import mcsim.validation.validate as V

    rng = np.random.default_rng(4)
    t = np.linspace(0.0, 3.0, 301)
    chans = ["z1.disp", "tyre.force", "wingL.root_moment"]
    mc = _Stats(chans, t, rng, n=400, case="taxi-60", seed=2)
    analytics = {"pem": _Stats(chans, t, rng, contact="linear"), "exact": _Stats(chans[:2], t, rng, contact="linear")}
    for ch in chans:  # alone, each on a new figure
        V._channel_figure.clear()
        V._figure(str(tmp_path / f"alone_{ch}.png"), ch, mc, analytics, None, 0.0 if ch != "z1.disp" else 0.5)
    V._channel_figure.clear()
    for ch in reversed(chans):  # one after the other on the same one
        V._figure(str(tmp_path / f"after_{ch}.png"), ch, mc, analytics, None, 0.0 if ch != "z1.disp" else 0.5)
    for ch in chans:
        assert (tmp_path / f"after_{ch}.png").read_bytes() == (tmp_path / f"alone_{ch}.png").read_bytes(), ch
    assert_figure(tmp_path / "after_z1.disp.png")


def test_channel_figures_drawn_over_their_kept_time_axes_are_a_full_draw(tmp_path):
    """Each channel figure draws only what changed over a copy of its time axes' pixels: the
    file is byte for byte matplotlib's full draw of the same figure, for channels whose
    tick labels differ in width, a start line, and a run of another length (a new copy)."""
    import mcsim.validation.validate as V
    from mcsim.support.plotting import save_png

    rng = np.random.default_rng(9)
    V._channel_figure.clear()
    for T, chans in ((3.0, ["z1.disp", "tyre.force"]), (7.5, ["wingL.root_moment"])):
        t = np.linspace(0.0, T, 301)
        mc = _Stats(chans, t, rng, n=400, case="taxi-60", seed=2)
        mc.mean[0] *= 1e5  # wide tick labels
        analytics = {"pem": _Stats(chans, t, rng, contact="linear")}
        for ch in chans:
            kept, full = tmp_path / f"kept_{T}_{ch}.png", tmp_path / f"full_{T}_{ch}.png"
            V._figure(str(kept), ch, mc, analytics, None, 0.5 if ch == "z1.disp" else 0.0)
            save_png(V._channel_figure[0], str(full), dpi=90, close=False)
            assert kept.read_bytes() == full.read_bytes(), (T, ch)
    assert V._channel_figure[0]._mcsim_still[0][0] == V._channel_figure[1][0].get_xlim()
    import matplotlib as mpl

    with mpl.rc_context({"savefig.facecolor": "0.8", "savefig.bbox": "tight"}):  # a user's rc settings
        V._figure(str(tmp_path / "rc_kept.png"), "wingL.root_moment", mc, analytics, None, 0.0)
        save_png(V._channel_figure[0], str(tmp_path / "rc_full.png"), dpi=90, close=False)
    assert (tmp_path / "rc_kept.png").read_bytes() == (tmp_path / "rc_full.png").read_bytes()


def test_validate_passes_its_notify_to_the_monte_carlo(tmp_path, monkeypatch):
    """A long validation's Monte Carlo tells its time to go through validate's ``notify``, as
    ``mcsim run`` does (the CLI prints it as a note)."""
    import mcsim.validation.validate as module

    seen = []
    real = module.run_ensemble

    def spy(plan, **kw):
        seen.append(kw.get("notify"))
        return real(plan, **kw)

    monkeypatch.setattr(module, "run_ensemble", spy)
    heard: list[str] = []
    validate(load_case("taxi-60", {"duration": 0.5}), n=32, out_dir=str(tmp_path / "v"), channels=["z1.disp"], notify=heard.append)
    assert seen == [heard.append]
