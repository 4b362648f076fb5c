"""Files users' own tools read: every dataset of every file kind carries units, and result,
analytic and profile files open as labelled arrays in xarray (netCDF-4 dimension scales)."""

from __future__ import annotations

import os

import h5py
import numpy as np
import pytest

from mcsim import load_case
from mcsim.analytic import analytic_statistics
from mcsim.engine import make_plan, run_ensemble
from mcsim.roughness.profiles import write_profiles

CASE = {"duration": 0.5, "runway": {"coupling": "frozen"}}


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """One file of every kind the tool writes, with every optional part present."""
    folder = tmp_path_factory.mktemp("files")
    case = load_case("taxi-60", CASE)
    plan = make_plan(
        case, n=64, seed=4, block=16, cov_pairs=["z1.disp:tyre.force"], cov2_pairs=["z1.disp:z1.disp"], cov2_dt=0.1, trajectories=3
    )
    out = {}
    res = run_ensemble(plan, checkpoint=str(folder / "stop.ckpt"), stop_after_blocks=1, progress=False, workers=1)
    assert res is None  # the checkpoint of an interrupted run
    out["checkpoint"] = str(folder / "stop.ckpt")
    full = make_plan(
        case,
        n=64,
        seed=4,
        block=16,
        cov_pairs=["z1.disp:tyre.force"],
        cov2_pairs=["z1.disp:z1.disp"],
        cov2_dt=0.1,
        trajectories=3,
        batches=2,
        crossings=[("z1.disp", 0.002), ("wingL.1.vel", 0.01)],
        rate_dt=0.1,
    )
    res = run_ensemble(full, progress=False)
    out["run"] = str(folder / "run.h5")
    res.to_hdf5(out["run"])
    for method in ("exact", "pem"):
        an = analytic_statistics(case, method, cov_pairs=["z1.disp:tyre.force"], cov2_pairs=["z1.disp:z1.disp"], cov2_dt=0.1)
        out[method] = str(folder / f"{method}.h5")
        an.to_hdf5(out[method])
    out["profiles"] = str(folder / "profiles.h5")
    write_profiles(case, out["profiles"], count=4, seed=2, length=50.0, slope=True)
    return out


def _datasets(path):
    found = []
    with h5py.File(path, "r") as f:
        f.visititems(lambda name, obj: found.append((name, dict(obj.attrs), obj.shape)) if isinstance(obj, h5py.Dataset) else None)
    return found


@pytest.mark.parametrize("kind", ["run", "exact", "pem", "profiles", "checkpoint"])
def test_every_dataset_of_every_file_kind_has_units(files, kind):
    datasets = _datasets(files[kind])
    assert len(datasets) >= 5
    for name, attrs, shape in datasets:
        assert "units" in attrs, f"{kind}: dataset '{name}' has no units"
        units = attrs["units"]
        if not isinstance(units, str):  # one per channel (or pair) along that axis
            assert len(units) in shape and all(isinstance(u, str) and u for u in units), (kind, name, units)


def test_units_are_the_channels_si_units(files):
    with h5py.File(files["run"], "r") as f:
        channels = [c.decode() for c in f["channels"][...]]
        units = dict(zip(channels, [u.decode() if isinstance(u, bytes) else u for u in f["mean"].attrs["units"]]))
        var_units = dict(zip(channels, list(f["var"].attrs["units"])))
        assert units["z1.disp"] == "m" and units["z1.vel"] == "m/s" and units["z2.acc"] == "m/s^2"
        assert units["tyre.force"] == "N" and units["wingL.root_moment"] == "N m" and units["runway.contact.disp"] == "m"
        assert var_units["z1.disp"] == "m^2" and var_units["wingL.root_moment"] == "(N m)^2"
        assert f["t"].attrs["units"] == "s" and f["cov/z1.disp|tyre.force"].attrs["units"] == "m N"
        assert f["cov2/z1.disp|z1.disp"].attrs["units"] == "m^2"
    with h5py.File(files["profiles"], "r") as f:
        assert f["x"].attrs["units"] == "m" and f["h"].attrs["units"] == "m" and "random part" in f["h"].attrs["long_name"]


@pytest.mark.parametrize("kind", ["run", "exact", "pem"])
def test_results_open_in_xarray_with_named_dimensions(files, kind):
    xr = pytest.importorskip("xarray")
    pytest.importorskip("h5netcdf")
    with xr.open_dataset(files[kind], engine="h5netcdf") as ds:
        assert ds["mean"].dims == ("channels", "t") and ds["var"].dims == ("channels", "t")
        value = float(ds["var"].sel(channels="tyre.force", t=0.3))
        assert str(ds["mean"].sel(channels="tyre.force").channel_units.values) == "N"
        if kind == "run":
            assert ds["status"].dims == ("realisation",) and ds["trajectories"].dims == ("trajectory", "channels", "t")
            assert ds["batch_var"].dims == ("batch", "channels", "t") and ds["batch_count"].dims == ("batch",)
    with h5py.File(files[kind], "r") as f:
        channels = [c.decode() for c in f["channels"][...]]
        t = f["t"][...]
        assert value == f["var"][channels.index("tyre.force"), int(np.argmin(np.abs(t - 0.3)))]
    with xr.open_dataset(files[kind], engine="h5netcdf", group="cov2") as g:
        assert g["z1.disp|z1.disp"].dims == ("t", "t2")


def test_profiles_open_in_xarray(files):
    xr = pytest.importorskip("xarray")
    pytest.importorskip("h5netcdf")
    with xr.open_dataset(files["profiles"], engine="h5netcdf") as ds:
        assert ds["h"].dims == ("trace", "x") and ds["h_mean"].dims == ("x",)
        one = ds["h"].sel(trace=2, x=25.0, method="nearest")
        with h5py.File(files["profiles"], "r") as f:
            x = f["x"][...]
            assert float(one) == f["h"][2, int(np.argmin(np.abs(x - 25.0)))]


def test_labelled_files_read_back_and_verify(files):
    from mcsim.analytic import AnalyticResult
    from mcsim.ensemble.results import EnsembleResult
    from mcsim.support.digests import verify_file

    for kind in files:
        assert verify_file(files[kind]) == [], kind
    res = EnsembleResult.from_hdf5(files["run"])
    assert res.cov2_t is not None and list(res.cov2) == ["z1.disp|z1.disp"] and res.trajectories.shape[0] == 3
    assert res.batch_var.shape == (2, len(res.channels), res.t.size) and list(res.batch_count) == [32, 32]
    an = AnalyticResult.from_hdf5(files["pem"])
    assert list(an.cov2) == ["z1.disp|z1.disp"] and os.path.exists(files["exact"])
