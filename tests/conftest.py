import pytest

from mcsim import build_model, load_case


@pytest.fixture(scope="session")
def taxi60():
    return build_model(load_case("taxi-60"))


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


def pytest_terminal_summary(terminalreporter):
    """The golden comparison's largest difference, so that the margin to the tolerance is seen."""
    import sys

    golden = sys.modules.get("golden")
    if golden is None or not golden.LARGEST:
        return
    label, (worst, where) = max(golden.LARGEST.items(), key=lambda kv: kv[1][0])
    terminalreporter.write_line(
        f"golden: {len(golden.LARGEST)} entries within {golden.RTOL:g} of their scales; largest difference "
        f"{worst:.3g} ({label}, {where}); BLAS kernels {golden.machine()['blas']}"
    )
