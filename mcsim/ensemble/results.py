"""Ensemble results: raw arrays with provenance, HDF5 export and import, plotting on the side.

HDF5 layout (``schema = "mcsim.ensemble/1"``): ``t`` (n_t, s), ``channels`` (n_ch strings),
``mean``, ``var``, ``mean_lo``, ``mean_hi``, ``var_lo``, ``var_hi`` (n_ch x n_t; 95 % intervals,
Student-t for the mean, chi-square for the variance), ``n_realizations`` (successful ones),
``status`` (per realisation, :class:`mcsim.support.status.Status`: 0 ok, 1 non-finite, 2 max steps), ``liftoff_fraction`` (n_t);
optionally ``cov/<a>|<b>`` (n_t, equal-time covariance), ``cov2/t`` and ``cov2/<a>|<b>``
(n_c x n_c, two-time covariance ``K(t1, t2)``), ``trajectories`` (M x n_ch x n_t), ``batch_*``
(independent sub-ensembles), and the group ``crossings`` (``channel``, ``level``, ``mean`` and
``var`` of each barrier's series, :class:`mcsim.ensemble.barriers.CrossingStatistics`). Attributes:
the resolved case as TOML, seed, method, contact, dt, the run plan, versions.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import h5py
import numpy as np

from ..model.channels import channel_long_name, channel_unit, product_unit
from ..support.digests import check_sealed, seal
from ..support.errors import MCSimError
from ..support.io import attach, dimension, hdf5_output, label, provenance
from ..support.plotting import pyplot, save_png
from ..support.status import Status
from .barriers import N_SERIES, CrossingStatistics
from .control import control_estimates, control_interval
from .exceedance import ExceedanceStatistics
from .stats import mean_interval, variance_interval

__all__ = ["Statistics", "EnsembleResult", "STOPS", "CONTROL_ARRAYS"]

STOPS = ("topout", "bottoming")  # an oleo strut's stops, in the order of their bits (mcsim.model.oleo)

# the group "control" of a run with control variates: (unit kind, meaning); mean and var are the
# control-variate estimates then, these the plain ones beside them and what the controls gave
CONTROL_ARRAYS = {
    "mean_plain": ("mean", "the plain ensemble mean (no control)"),
    "var_plain": ("var", "the plain ensemble variance (no control)"),
    "se_mean": ("mean", "standard error of the control-variate mean"),
    "se_var": ("var", "standard error of the control-variate variance"),
    "se_mean_plain": ("mean", "standard error of the plain mean, sqrt(var(Y) / N)"),
    "se_var_plain": ("var", "standard error of the plain variance from the fourth moment, sqrt(var((Y - mean Y)^2) / N)"),
    "vrf_mean": ("1", "variance reduction factor of the mean: plain estimator's variance / control-variate one's"),
    "vrf_var": ("1", "variance reduction factor of the variance"),
    "twin_correlation": ("1", "correlation of each channel with the control twin's over the realisations"),
}


class Statistics:
    """Second-order statistics of named channels on a time grid, whatever produced them.

    The Monte Carlo ensemble (:class:`EnsembleResult`) and the analytical methods
    (:class:`mcsim.analytic.AnalyticResult`) share this type, its ``channel`` lookup and the
    part of the HDF5 layout written by :meth:`to_hdf5`, so that comparisons are array against
    array. Arrays are ``(n_ch, n_t)`` unless stated.

    Attributes
    ----------
    t : (n_t,) output times (s)
    channels : channel names (:mod:`mcsim.model.channels`)
    mean, var : (n_ch, n_t)
    cov : ``"a|b"`` -> (n_t,) equal-time covariance
    cov2_t : (n_c,) times of the two-time covariance grid, or None
    cov2 : ``"a|b"`` -> (n_c, n_c) two-time covariance ``K(t1, t2)``
    attrs : provenance (case as TOML, method, versions, ...), written as HDF5 attributes
    """

    SCHEMA = "mcsim.statistics/1"
    _EXTRA: tuple = ()  # further (n_ch, n_t) or 1-d datasets a subclass writes and reads

    t: np.ndarray
    channels: list
    mean: np.ndarray
    var: np.ndarray
    cov: dict
    cov2_t: np.ndarray | None
    cov2: dict
    attrs: dict

    def channel(self, name: str) -> int:
        """Row of channel ``name``; :class:`~mcsim.support.errors.MCSimError` naming the channels it has."""
        try:
            return self.channels.index(name)
        except ValueError:
            raise MCSimError(f"channel {name!r} is not in this result; it has {', '.join(self.channels)}") from None

    # ------------------------------------------------------------------------------------
    # HDF5

    # units of the extra datasets: "mean" / "var" take the channels' units (squared), else as given
    _EXTRA_UNITS: dict = {}

    def _write_layout(self, f) -> None:
        """The shared layout, labelled: ``t`` and ``channels`` are dimension scales (with
        ``channel_units`` a coordinate along ``channels``), every dataset has ``units``."""
        units = [channel_unit(c) for c in self.channels]
        squared = [product_unit(u, u) for u in units]
        t = dimension(f.create_dataset("t", data=self.t, fletcher32=True), "t", "s", "time")
        ch = dimension(
            f.create_dataset("channels", data=np.array(self.channels, dtype=h5py.string_dtype())), "channels", "1", "output channel"
        )
        ch.attrs["description"] = np.array([channel_long_name(c) for c in self.channels], dtype=h5py.string_dtype())
        cu = f.create_dataset("channel_units", data=np.array(units, dtype=h5py.string_dtype()))
        attach(label(cu, "1", "unit of each channel"), ch)
        per_channel = {"mean": (units, "mean"), "var": (squared, "variance")}
        for name, (u, what) in per_channel.items():
            ds = attach(f.create_dataset(name, data=getattr(self, name), fletcher32=True), ch, t)
            label(ds, u, what).attrs["coordinates"] = "channel_units"
        if self.cov:
            g = f.create_group("cov")
            for k, v in self.cov.items():
                a, b = k.split("|")
                label(
                    attach(g.create_dataset(k, data=v, fletcher32=True), t),
                    product_unit(channel_unit(a), channel_unit(b)),
                    f"covariance of {a} and {b}",
                )
        if self.cov2:
            g = f.create_group("cov2")
            t1 = dimension(g.create_dataset("t", data=self.cov2_t, fletcher32=True), "t", "s", "first time t1")
            t2 = dimension(g.create_dataset("t2", data=self.cov2_t, fletcher32=True), "t2", "s", "second time t2")
            for k, v in self.cov2.items():
                a, b = k.split("|")
                ds = attach(g.create_dataset(k, data=v, fletcher32=True), t1, t2)
                label(ds, product_unit(channel_unit(a), channel_unit(b)), f"two-time covariance K(t1, t2) of {a} and {b}")
        for k, v in self.attrs.items():
            f.attrs[k] = v
        for name in self._EXTRA:
            ds = f.create_dataset(name, data=getattr(self, name), fletcher32=True)
            kind, what = self._EXTRA_UNITS[name]
            if kind in per_channel:
                label(attach(ds, ch, t), per_channel[kind][0], what).attrs["coordinates"] = "channel_units"
            elif ds.ndim == 1 and ds.shape[0] == self.t.size:
                label(attach(ds, t), kind, what)
            else:
                label(ds, kind, what)

    def _write_more(self, f) -> None:
        """Datasets beyond the shared layout (subclasses)."""

    @classmethod
    def _read_more(cls, f, kw: dict) -> None:
        """Fill ``kw`` with what :meth:`_write_more` wrote (subclasses)."""

    def to_hdf5(self, path: str) -> None:
        """Write the result atomically (temporary name, fsync, rename), every array dataset with
        a fletcher32 checksum and every dataset and the whole content with a SHA-256
        (:func:`mcsim.support.digests.seal`)."""
        with hdf5_output(path, estimated_bytes=self._nbytes()) as f:
            self._write_layout(f)
            self._write_more(f)
            seal(f)

    def _nbytes(self) -> float:
        """About the size of the file :meth:`to_hdf5` writes (for the disk check)."""
        arrays = [self.t, self.mean, self.var, *self.cov.values(), *self.cov2.values()]
        arrays += [getattr(self, name) for name in self._EXTRA]
        arrays += [a for a in (getattr(self, k, None) for k in ("trajectories", "batch_mean", "batch_var")) if a is not None]
        return float(sum(np.asarray(a).nbytes for a in arrays)) + 64.0 * len(self.channels) + 65536.0

    @classmethod
    def from_hdf5(cls, path: str, *, verify: bool = True):
        """Read a file written by :meth:`to_hdf5`, refusing a damaged one (``verify``: check
        every checksum and the content digest first; off only to salvage a damaged file)."""
        try:
            f = h5py.File(path, "r")
        except FileNotFoundError:
            raise MCSimError(f"result file '{path}' does not exist") from None
        except OSError as exc:
            raise MCSimError(f"result file '{path}' is not a readable HDF5 file ({' '.join(str(exc).split())[:120]})") from None
        with f:
            if verify:
                check_sealed(f, path)
            missing = [k for k in ("t", "channels", "mean", "var", *cls._EXTRA) if k not in f]
            if missing:
                raise MCSimError(f"result file '{path}' lacks {', '.join(missing)}; accepted a file written by {cls.__name__}.to_hdf5")
            kw = {
                "t": f["t"][...],
                "mean": f["mean"][...],
                "var": f["var"][...],
                "channels": [c.decode() if isinstance(c, bytes) else str(c) for c in f["channels"][...]],
                "cov": {k: f["cov"][k][...] for k in f["cov"]} if "cov" in f else {},
                "cov2": {k: f["cov2"][k][...] for k in f["cov2"] if k not in ("t", "t2")} if "cov2" in f else {},
                "cov2_t": f["cov2"]["t"][...] if "cov2" in f else None,
                "attrs": dict(f.attrs),
            }
            kw.update({name: f[name][...] for name in cls._EXTRA})
            cls._read_more(f, kw)
        return cls(**kw)


@dataclass(kw_only=True)
class EnsembleResult(Statistics):
    """Statistics of one Monte Carlo ensemble run, with their 95 % intervals, per-realisation
    status and lift-off. Arrays are ``(n_ch, n_t)`` unless stated."""

    SCHEMA = "mcsim.ensemble/1"
    _EXTRA = ("mean_lo", "mean_hi", "var_lo", "var_hi", "liftoff_fraction", "status")
    _EXTRA_UNITS = {
        "mean_lo": ("mean", "lower end of the 95 % interval of the mean (Student t)"),
        "mean_hi": ("mean", "upper end of the 95 % interval of the mean (Student t)"),
        "var_lo": ("var", "lower end of the 95 % interval of the variance (chi-square)"),
        "var_hi": ("var", "upper end of the 95 % interval of the variance (chi-square)"),
        "liftoff_fraction": ("1", "fraction of the successful realisations lifted off at t"),
        "status": ("1", "status of each realisation: 0 ok, 1 non-finite, 2 max steps"),
    }

    t: np.ndarray
    channels: list
    mean: np.ndarray
    var: np.ndarray
    mean_lo: np.ndarray
    mean_hi: np.ndarray
    var_lo: np.ndarray
    var_hi: np.ndarray
    n_realizations: int
    status: np.ndarray
    liftoff_fraction: np.ndarray
    lifted_fraction: float
    cov: dict = field(default_factory=dict)  # "a|b" -> (n_t,)
    cov2_t: np.ndarray | None = None
    cov2: dict = field(default_factory=dict)  # "a|b" -> (n_c, n_c)
    trajectories: np.ndarray | None = None  # (M, n_ch, n_t)
    batch_count: np.ndarray | None = None  # (K,) successful realisations per batch
    batch_mean: np.ndarray | None = None  # (K, n_ch, n_t) mean of each independent batch
    batch_var: np.ndarray | None = None  # (K, n_ch, n_t) variance of each batch
    crossings: CrossingStatistics | None = None  # level crossings and first passage (mcsim.ensemble.barriers)
    stop_fraction: np.ndarray | None = None  # (2, n_t) an oleo strut at its top-out and bottoming stops at t
    stopped_fraction: np.ndarray | None = None  # (2,) ... at some time
    control: dict | None = None  # control variates (mcsim.ensemble.control): CONTROL_ARRAYS, each (n_ch, n_t)
    exceedance: ExceedanceStatistics | None = None  # response criteria (mcsim.ensemble.exceedance)
    attrs: dict = field(default_factory=dict)

    @classmethod
    def from_moments(cls, plan, prep, acc, *, wall_time: float = 0.0, steps: int = 0, control=None):

        grid = prep.inputs.grid
        t = grid.t
        n = acc.count
        n_ch = len(plan.channels)  # the crossing series follow the channels (mcsim.ensemble.barriers)
        mean = acc.mean[:, :n_ch].T.copy()
        var = acc.var[:, :n_ch].T.copy()
        mlo, mhi = mean_interval(mean, var, n)
        vlo, vhi = variance_interval(var, n)
        batch_mean = np.transpose(acc.batch_mean[:, :, :n_ch], (0, 2, 1)).copy() if plan.batches else None
        batch_var = np.transpose(acc.batch_var[:, :, :n_ch], (0, 2, 1)).copy() if plan.batches else None
        controlled = None
        if plan.control_variate == "twin" and n > 3:
            est = control_estimates(acc.control, prep.inputs.control.center, control.var)
            controlled = {
                "mean_plain": mean,
                "var_plain": var,
                "se_mean": est.se_mean,
                "se_var": est.se_var,
                "se_mean_plain": est.se_mean_plain,
                "se_var_plain": est.se_var_plain,
                "vrf_mean": est.vrf_mean,
                "vrf_var": est.vrf_var,
                "twin_correlation": est.correlation,
            }
            mean, var = est.mean, est.var
            mlo, mhi = control_interval(mean, est.se_mean, n)
            vlo, vhi = control_interval(var, est.se_var, n)
            vlo = np.maximum(vlo, 0.0)
            if plan.batches:
                batch_mean, batch_var = est.batch_mean, est.batch_var
        cov = {f"{a}|{b}": acc.cov[k].copy() for k, (a, b) in enumerate(plan.cov_pairs)}
        cov2 = {f"{a}|{b}": acc.cov2[k].copy() for k, (a, b) in enumerate(plan.cov2_pairs)}
        attrs = {
            "schema": cls.SCHEMA,
            "case": prep.model.case.name,
            "case_toml": plan.case_toml,
            "seed": plan.seed,
            "n_requested": plan.n,
            "method": plan.method,
            "contact": plan.contact,
            "propagation": plan.propagation,
            **({"maps": _map_kind(prep.model)} if plan.propagation == "maps" else {}),
            "dt": grid.dt,
            "output_dt": float(t[1] - t[0]) if t.size > 1 else 0.0,
            "plan": plan.to_json(),
            "stream": "realisation k draws from numpy.random.default_rng(SeedSequence([k, seed]))",
            "wall_time": wall_time,
            "steps_total": steps,
            **provenance(),
        }
        if controlled is not None:
            attrs |= {"control_variate": "twin", "control_twin": control.twin, "control_twin_variance": control.method}
        return cls(
            t=t.copy(),
            channels=list(plan.channels),
            mean=mean,
            var=var,
            mean_lo=mlo,
            mean_hi=mhi,
            var_lo=vlo,
            var_hi=vhi,
            n_realizations=n,
            status=acc.status.copy(),
            liftoff_fraction=acc.liftoff / max(n, 1),
            lifted_fraction=acc.lifted / max(n, 1),
            cov=cov,
            cov2_t=t[prep.inputs.coarse].copy() if len(prep.inputs.coarse) else None,
            cov2=cov2,
            trajectories=acc.trajectories[:, :n_ch].copy() if plan.trajectories else None,
            batch_count=acc.batch_count.copy() if plan.batches else None,
            batch_mean=batch_mean,
            batch_var=batch_var,
            crossings=_crossing_statistics(plan, acc, t, grid.dt, attrs) if plan.crossings else None,
            stop_fraction=acc.stops / max(n, 1) if prep.model.oleo is not None else None,
            stopped_fraction=acc.stopped / max(n, 1) if prep.model.oleo is not None else None,
            control=controlled,
            exceedance=ExceedanceStatistics(plan.exceedances, t.copy(), acc.exceed.copy(), acc.exceeded.copy(), n)
            if plan.exceedances
            else None,
            attrs=attrs,
        )

    def variance_reduction(self) -> dict:
        """Per channel, the median over time of the control variates' variance reduction factor
        of the mean and of the variance, where the plain variance exceeds a tenth of its 90th
        percentile over time (``{}`` without control variates)."""
        if self.control is None:
            return {}
        out = {}
        for i, ch in enumerate(self.channels):
            v = self.control["var_plain"][i]
            top = float(np.percentile(v, 90))  # not the peak: a start from rest can spike once
            live = v >= 0.1 * top if top > 0 else np.ones(v.size, dtype=bool)
            out[ch] = tuple(float(np.median(self.control[k][i][live])) for k in ("vrf_mean", "vrf_var"))
        return out

    @property
    def n_failed(self) -> int:
        return int(np.sum(self.status > 0))

    def untrustworthy(self) -> str | None:
        """Why these statistics cannot be reported as a result, or None: every realisation
        failed, or some mean or variance is not finite (the CLI then exits non-zero)."""
        if self.n_realizations == 0:
            worst = max(self.failures().items(), key=lambda kv: kv[1], default=(None, 0))[0]
            why = f": {worst.message}" if worst is not None else ""
            return f"all {self.status.size} realisations failed{why}"
        bad = ~(np.all(np.isfinite(self.mean), axis=1) & np.all(np.isfinite(self.var), axis=1))
        if np.any(bad):
            names = [c for c, b in zip(self.channels, bad) if b]
            return (
                f"the statistics of {len(names)} of {len(self.channels)} channels are not finite "
                f"({', '.join(names[:3])}{', ...' if len(names) > 3 else ''}) over {self.n_realizations} successful realisations"
            )
        return None

    def failures(self) -> dict:
        """Realisations that did not succeed, counted per :class:`~mcsim.support.status.Status`."""
        codes, counts = np.unique(self.status[self.status != Status.OK], return_counts=True)
        return {Status(int(c)): int(k) for c, k in zip(codes, counts)}

    def _write_more(self, f) -> None:

        label(f.create_dataset("n_realizations", data=self.n_realizations), "1", "successful realisations")
        realisation = dimension(
            f.create_dataset("realisation", data=np.arange(self.status.size)), "realisation", "1", "realisation index k"
        )
        attach(f["status"], realisation)
        if self.trajectories is not None:
            ds = f.create_dataset("trajectories", data=self.trajectories, fletcher32=True, chunks=(1,) + self.trajectories.shape[1:])
            trajectory = dimension(
                f.create_dataset("trajectory", data=np.arange(self.trajectories.shape[0])),
                "trajectory",
                "1",
                "realisation index of each trajectory",
            )
            attach(ds, trajectory, f["channels"], f["t"])
            label(ds, [channel_unit(c) for c in self.channels], "time history of the first realisations").attrs["coordinates"] = (
                "channel_units"
            )
        if self.batch_mean is not None:
            batch = dimension(f.create_dataset("batch", data=np.arange(self.batch_mean.shape[0])), "batch", "1", "batch index b")
            label(attach(f.create_dataset("batch_count", data=self.batch_count), batch), "1", "successful realisations per batch")
            units = [channel_unit(c) for c in self.channels]
            for name, u, what in (
                ("batch_mean", units, "mean of each batch (realisations k with (k // 16) mod K = b)"),
                ("batch_var", [product_unit(x, x) for x in units], "variance of each batch"),
            ):
                ds = f.create_dataset(name, data=getattr(self, name), fletcher32=True)
                label(attach(ds, batch, f["channels"], f["t"]), u, what).attrs["coordinates"] = "channel_units"
        if self.crossings is not None:
            self.crossings.write(f.create_group("crossings"))
        if self.exceedance is not None:
            self.exceedance.write(f.create_group("exceedance"))
        if self.control is not None:
            g = f.create_group("control")
            units = [channel_unit(c) for c in self.channels]
            for name, (kind, what) in CONTROL_ARRAYS.items():
                unit: list[str] | str = units if kind == "mean" else [product_unit(x, x) for x in units] if kind == "var" else kind
                ds = g.create_dataset(name, data=self.control[name], fletcher32=True)
                label(attach(ds, f["channels"], f["t"]), unit, what)
        f.attrs["lifted_fraction"] = self.lifted_fraction
        if self.stop_fraction is not None and self.stopped_fraction is not None:  # an oleo strut's stops
            for k, name in enumerate(STOPS):
                what = f"fraction of the successful realisations at the strut's {name} stop at t"
                label(attach(f.create_dataset(f"{name}_fraction", data=self.stop_fraction[k]), f["t"]), "1", what)
                f.attrs[f"{name}_reached_fraction"] = float(self.stopped_fraction[k])

    @classmethod
    def _read_more(cls, f, kw: dict) -> None:
        kw["n_realizations"] = int(f["n_realizations"][()])
        kw["crossings"] = None
        if "crossings" in f:
            kw["crossings"] = CrossingStatistics.read(f["crossings"], kw["t"])
            kw["crossings"].attrs = {k: kw["attrs"].get(k) for k in ("case", "seed")}
        kw["trajectories"] = f["trajectories"][...] if "trajectories" in f else None
        for name in ("batch_count", "batch_mean", "batch_var"):
            kw[name] = f[name][...] if name in f else None
        kw["control"] = {name: f["control"][name][...] for name in CONTROL_ARRAYS} if "control" in f else None
        kw["exceedance"] = ExceedanceStatistics.read(f["exceedance"], kw["t"]) if "exceedance" in f else None
        kw["lifted_fraction"] = float(kw["attrs"].pop("lifted_fraction", 0.0))
        if f"{STOPS[0]}_fraction" in f:
            kw["stop_fraction"] = np.stack([f[f"{name}_fraction"][...] for name in STOPS])
            kw["stopped_fraction"] = np.array([float(kw["attrs"].pop(f"{name}_reached_fraction")) for name in STOPS])

    def plot(self, channels, path: str, *, reference: dict | None = None) -> None:
        """Mean and variance time histories of ``channels`` with their 95 % bands; ``reference``
        maps a channel to ``(t, mean, var)`` of an analytical method, drawn as lines."""
        plt = pyplot()

        fig, axes = plt.subplots(len(channels), 2, figsize=(10, 2.4 * len(channels) + 0.4), squeeze=False)
        fig.suptitle(
            f"{self.attrs.get('case', '')}: Monte Carlo, N = {self.n_realizations}, seed {self.attrs.get('seed', '')}, "
            f"{self.attrs.get('method', '')} dt = {float(self.attrs.get('dt', 0.0)):.4g} s",
            fontsize=10,
        )
        for row, name in enumerate(channels):
            i = self.channel(name)
            unit = channel_unit(name)
            for col, (val, lo, hi, statistic) in enumerate(
                ((self.mean, self.mean_lo, self.mean_hi, "mean"), (self.var, self.var_lo, self.var_hi, "variance"))
            ):
                ax = axes[row, col]
                ax.fill_between(self.t, lo[i], hi[i], color="C0", alpha=0.3, lw=0, label="MC 95%")
                ax.plot(self.t, val[i], "C0-", lw=0.8, label=f"MC, N = {self.n_realizations}")
                if reference and name in reference:
                    rt, rm, rv = reference[name]
                    ax.plot(rt, rm if col == 0 else rv, "k--", lw=1.0, label="analytic")
                ax.set_title(f"{name} {statistic}", fontsize=9)
                ax.set_ylabel(f"{statistic} ({unit if col == 0 else product_unit(unit, unit)})", fontsize=8)
                ax.tick_params(labelsize=8)
            if row == 0:
                axes[0, 0].legend(fontsize=7)
        for ax in axes[-1]:
            ax.set_xlabel("t (s)")
        fig.tight_layout()
        save_png(fig, path, dpi=100)

    def summary(self) -> dict:
        return {
            "case": self.attrs.get("case"),
            "n_realizations": self.n_realizations,
            "n_failed": self.n_failed,
            "failures": {s.name: k for s, k in self.failures().items()},
            "lifted_fraction": self.lifted_fraction,
            "wall_time": self.attrs.get("wall_time"),
            "method": self.attrs.get("method"),
            "dt": self.attrs.get("dt"),
        }


def _crossing_statistics(plan, acc, t, dt: float, attrs: dict) -> CrossingStatistics:
    """The crossing series of the fold (after the channels) as :class:`CrossingStatistics`."""
    n_ch, n_b = len(plan.channels), len(plan.crossings)

    def series(a):  # (n_out, n_ch + 5 n_b) -> (n_b, 5, n_out)
        return np.transpose(a[:, n_ch:].reshape(a.shape[0], n_b, N_SERIES), (1, 2, 0)).copy()

    return CrossingStatistics(
        channels=[c for c, _ in plan.crossings],
        levels=np.array([b for _, b in plan.crossings]),
        t=t.copy(),
        mean=series(acc.mean),
        var=series(acc.var),
        n=int(acc.count),
        stride=int(plan.rate_stride),
        dt=float(dt),
        attrs={"case": attrs["case"], "seed": attrs["seed"]},
    )


def _map_kind(model) -> str:
    """How the composed maps of a run were made (:mod:`mcsim.engine.composed_maps`): exact where the
    system is time-invariant, the tableau's step maps otherwise."""
    return "exact" if model.time_invariant else "tableau"
