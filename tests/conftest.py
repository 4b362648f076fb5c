import os

import pytest

from mcsim import build_model, load_case


@pytest.fixture(scope="session")
def taxi60():
    return build_model(load_case("taxi-60"))


@pytest.hookimpl(optionalhook=True)
def pytest_xdist_auto_num_workers(config):
    """``-n auto``: two worker processes, or one on a single core. The numeric tests already run
    their ensembles on every core; a second process fills the cores while the other is in
    single-threaded work (compiling kernels, starting subprocesses, drawing figures, reading
    files), and more would only multiply the memory and the contention."""
    return min(2, os.cpu_count() or 1)


def run_cli(capsys, *args):
    """``mcsim ARGS`` in this process: ``(exit code, stdout, stderr)``."""
    from mcsim.cli.commands import main

    with pytest.raises(SystemExit) as ex:
        main([str(a) for a in args])
    out = capsys.readouterr()
    return ex.value.code, out.out, out.err


def undamped(extra=None):
    """Overrides that remove every damping (strut, tyre, wings, foundation)."""
    over = {
        "aircraft": {"strut_damping": 0.0, "tyre_damping": 0.0},
        "wing": {"damping_rate": 0.0},
        "runway": {"foundation_damping_ratio": 0.0},
    }
    for key, value in (extra or {}).items():
        over.setdefault(key, {}).update(value) if isinstance(value, dict) else over.update({key: value})
    return over


def assert_figure(path, *, min_width=400, min_height=300, min_colours=4):
    """A PNG that decodes, has a plausible size and is not blank: several colours (axes, lines,
    bands), drawn on a good part of the canvas."""
    import matplotlib.image as mpimg
    import numpy as np

    img = mpimg.imread(str(path))
    assert img.ndim == 3 and img.shape[0] >= min_height and img.shape[1] >= min_width, img.shape
    rgb = np.round(img[..., :3] * 255).astype(np.uint8).reshape(-1, 3)
    colours = np.unique(rgb, axis=0)
    assert len(colours) >= min_colours, f"{len(colours)} colours"
    ink = np.mean(np.any(rgb < 250, axis=1))
    assert 0.01 < ink < 0.9, f"ink covers {ink:.3f} of the canvas"


def _golden_largest() -> dict:
    import sys

    golden = sys.modules.get("golden")
    return dict(golden.LARGEST) if golden is not None else {}


_WORKERS_LARGEST: dict = {}  # under pytest-xdist: what each worker's golden tests found


def pytest_sessionfinish(session):
    """A pytest-xdist worker hands its golden differences to the controller, which reports them."""
    if hasattr(session.config, "workeroutput"):
        session.config.workeroutput["golden_largest"] = _golden_largest()


@pytest.hookimpl(optionalhook=True)
def pytest_testnodedown(node, error):
    _WORKERS_LARGEST.update(getattr(node, "workeroutput", {}).get("golden_largest", {}))


def pytest_terminal_summary(terminalreporter):
    """The golden comparison's largest difference, so that the margin to the tolerance is seen."""
    largest = {**_golden_largest(), **_WORKERS_LARGEST}
    if not largest:
        return
    import golden

    label, (worst, where) = max(largest.items(), key=lambda kv: kv[1][0])
    terminalreporter.write_line(
        f"golden: {len(largest)} entries within {golden.RTOL:g} of their scales; largest difference "
        f"{worst:.3g} ({label}, {where}); BLAS kernels {golden.machine()['blas']}"
    )
