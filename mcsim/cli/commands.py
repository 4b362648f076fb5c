"""Command-line interface: ``mcsim <command>``.

Every error caused by input (a case that does not load, a bad option) is printed as one line,
``mcsim: error: ...``, with exit status 2 and no traceback.
"""

from __future__ import annotations

import json
import sys

import click
import numpy as np

from ..case.builtin import builtin_case_description, builtin_case_names
from ..case.config import case_to_toml, load_case
from ..model.coupled import build_model
from ..support.errors import MCSimError
from ..support.version import __version__

CASE_HELP = "a built-in case name (see 'mcsim cases') or a TOML file naming its base case"

# options that mean something only with another one: given without it, a command refuses them
# (instead of ignoring them) before any work. parameter -> (the parameter it needs, the values
# of that parameter it needs, or None for "given at all")
OPTION_NEEDS = {
    "levels": ("crossings", None),
    "rate_dt": ("crossings", None),
    "cov2_dt": ("cov2", None),
    "csv_layout": ("csv_dir", None),
    "rtol": ("method", ("dopri54",)),
    "atol": ("method", ("dopri54",)),
}


def _option_name(command: click.Command, param: str) -> str:
    for p in command.params:
        if p.name == param and getattr(p, "opts", None):
            return max(p.opts, key=len)
    return "--" + param.replace("_", "-")


class _Command(click.Command):
    """A command that refuses an option given without the option it needs (:data:`OPTION_NEEDS`)."""

    def invoke(self, ctx: click.Context):
        for param, (needed, values) in OPTION_NEEDS.items():
            if param not in ctx.params or needed not in ctx.params:
                continue
            if ctx.get_parameter_source(param) not in (click.core.ParameterSource.COMMANDLINE, click.core.ParameterSource.ENVIRONMENT):
                continue
            have = ctx.params[needed]
            if (have in values) if values else bool(have):
                continue
            given, need = _option_name(self, param), _option_name(self, needed)
            accepted = f"{need} {' or '.join(values)}" if values else need
            raise MCSimError(
                f"{given} means something only with {accepted}; accepted {given} together with {accepted}, or without {given}"
            )
        return super().invoke(ctx)


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="mcsim")
def cli():
    """Runway-induced random vibration of a flexible aircraft: Monte Carlo and closed forms."""


cli.command_class = _Command


@cli.command("cases")
def cases_cmd():
    """List the built-in cases, one per line with a short description."""
    width = max(len(n) for n in builtin_case_names())
    for name in builtin_case_names():
        click.echo(f"{name:<{width}}  {builtin_case_description(name)}")


@cli.command("show")
@click.argument("case", metavar="CASE")
def show_cmd(case):
    """Print the fully resolved CASE as TOML (it loads back to the same case); an oleo strut's
    static closure and small-amplitude stiffness follow as comments."""
    loaded = load_case(case)
    click.echo(case_to_toml(loaded), nl=False)
    if loaded.gear.model == "oleo":
        for line in gear_lines(gear_summary(build_model(loaded))):
            click.echo(f"# {line}")


def gear_summary(model) -> dict:
    """The strut at the initial static state: the paper's constants, or the oleo strut's static
    closure and its linear twin there (JSON-ready)."""
    if model.oleo is None:
        return {"model": "linear", "stiffness": model.strut_stiffness, "damping": model.strut_damping}
    oleo = model.oleo
    return {
        "model": "oleo",
        "strut_load": model.strut_load,  # N: the weight above the strut
        "closure_under_weight": oleo.s_g,  # m
        "static_closure": model.strut_closure,  # m, at the initial state (lift unloads it)
        "small_amplitude_stiffness": model.strut_stiffness,  # N/m, dF/ds there
        "linear_damping": model.strut_damping,  # N s/m
        "preload": oleo.preload(),  # N at full extension
        "stroke": oleo.stroke,
        "stop_stiffness": oleo.k_stop,
    }


def gear_lines(g: dict) -> list[str]:
    if g["model"] == "linear":
        return [f"strut: linear, K_s {g['stiffness']:.6g} N/m, C_s {g['damping']:.6g} N s/m"]
    return [
        f"strut: oleo-pneumatic, static closure {g['static_closure']:.6g} m of {g['stroke']:g} m "
        f"({g['closure_under_weight']:.6g} m under the weight {g['strut_load']:.6g} N)",
        f"  small-amplitude stiffness there {g['small_amplitude_stiffness']:.6g} N/m, linear damping "
        f"{g['linear_damping']:.6g} N s/m, preload {g['preload']:.6g} N, stops {g['stop_stiffness']:.6g} N/m",
    ]


def modes_summary(model) -> dict:
    """Modal data of a model as plain JSON-ready data (rad/s throughout)."""
    wings = {}
    for side, key in (("wingL", "L"), ("wingR", "R")):
        wm = model.wing_modes[side]
        wings[key] = {
            "omega": wm.omega.tolist(),
            "generalised_mass": wm.generalised_mass.tolist(),
            "participation": wm.participation.tolist(),
            "lift_participation": wm.lift_participation.tolist(),
            "root_curvature": wm.root_curvature.tolist(),
            "total_mass": wm.total_mass,
            "fe_elements": wm.n_elements,
            "frequency_error_estimate": wm.error_estimate.tolist(),
        }
    lam = model.frozen_eigenvalues()
    return {
        "case": model.case.name,
        "wing": wings,
        "runway": {
            "omega": model.runway.omega.tolist(),
            "modal_mass": model.runway.modal_mass.tolist(),
            "damping_rate": float(model.runway.foundation_damping / model.case.runway.mass_per_length),
            # the truncated modes' compliance at the contact at t = 0, and the tyre's series pair
            "residual_compliance": model.truncated_compliance(0.0) if model.residual is not None else None,
            "tyre_coefficients": list(model.tyre_coefficients(0.0)),
            # what the quasi-static residual misses (mcsim.model.receptance), per speed
            "residual_error": _residual_error(model),
            "residual_pairs": model.residual_pairs.poles.tolist() if model.residual_pairs is not None else None,  # (omega, zeta)
        },
        "gear": gear_summary(model),
        "eigenvalues": [[float(z.real), float(z.imag)] for z in lam],
        "eigenvalue_convention": "lambda of p' = -A p (paper's alpha = -lambda), frozen at x_ref",
        "x_ref": model.x_ref,
        "coordinates": model.coordinates,
    }


def _residual_error(model):
    from ..model.receptance import residual_estimate

    est = residual_estimate(model)
    return None if est is None else {k: v for k, v in est.items() if k != "worst"}


@cli.command("modes")
@click.argument("case", metavar="CASE")
@click.option("--json", "as_json", is_flag=True, help="print JSON instead of a table")
def modes_cmd(case, as_json):
    """Wing and runway natural frequencies and the eigenvalues of the frozen system of CASE."""
    model = build_model(load_case(case))
    data = modes_summary(model)
    if as_json:
        click.echo(json.dumps(data, indent=2))
        return
    click.echo(f"case {model.case.name}: {model.case.description}")
    for key in ("L", "R"):
        w = data["wing"][key]
        click.echo(f"wing {key}: {len(w['omega'])} modes, mass {w['total_mass']:.2f} kg, {w['fe_elements']} elements")
        for k, om in enumerate(w["omega"]):
            click.echo(
                f"  mode {k + 1}: omega {om:12.6f} rad/s  f {om / (2 * np.pi):10.5f} Hz  M_g {w['generalised_mass'][k]:10.4f} kg"
            )
    click.echo(f"runway: {len(data['runway']['omega'])} modes, damping rate {data['runway']['damping_rate']:.4f} 1/s")
    for k, om in enumerate(data["runway"]["omega"][:10]):
        click.echo(f"  mode {k + 1}: omega {om:12.6f} rad/s")
    if len(data["runway"]["omega"]) > 10:
        click.echo(f"  ... {len(data['runway']['omega']) - 10} more")
    R = data["runway"]["residual_compliance"]
    if R is not None:
        k, c = data["runway"]["tyre_coefficients"]
        click.echo(
            f"  residual flexibility at t = 0: R = {R:.6g} m/N of the truncated modes ({1e3 * R * model.gear_load:.4f} mm under "
            f"W_g); the tyre in series: K {k:.6g} N/m, C {c:.6g} N s/m"
        )
        if model.residual_pairs is not None:
            for i, (w, z) in enumerate(model.residual_pairs.poles):
                click.echo(f"  residual pair {i + 1}: omega {w:12.6f} rad/s  zeta {z:8.5f}")
        est = data["runway"]["residual_error"]
        if est is not None:
            form = "its quasi-static form" if model.residual_pairs is None else f"it with {model.n_pairs} residual pairs"
            click.echo(
                f"  {form} against the truncated modes' moving receptance (stationary "
                "frequency domain), variance error of tyre.force, runway.contact.disp:"
            )
            for V, tyre, contact in zip(est["speeds"], est["tyre.force"], est["runway.contact.disp"]):
                click.echo(f"    at {V:8.3f} m/s ({3.6 * V:6.1f} km/h): {100 * tyre:+7.2f} %  {100 * contact:+7.2f} %")
    for line in gear_lines(data["gear"]):
        click.echo(line)
    click.echo(f"frozen first-order system at x_ref = {model.x_ref:.3f} m ({2 * model.n} eigenvalues, lambda = -alpha):")
    for re, im in data["eigenvalues"]:
        if im < 0:
            continue  # conjugates
        mag = float(np.hypot(re, im))
        zeta = -re / mag if mag else 0.0
        kind = "real" if im == 0 else f"omega_d {im:11.5f} rad/s"
        click.echo(f"  {re:13.6f} {'+' if im >= 0 else '-'} {abs(im):11.6f}j   |lambda| {mag:11.5f}  zeta {zeta:8.5f}  {kind}")


@cli.command("profiles")
@click.argument("case", metavar="CASE")
@click.option("--count", "-n", type=int, default=10, show_default=True, help="number of traces")
@click.option("--seed", "-s", type=int, default=0, show_default=True, help="master seed, 0 <= seed < 2**63")
@click.option("-o", "--output", required=True, help="HDF5 file to write (replaced atomically if it exists)")
@click.option("--length", type=float, default=None, help="trace length from x = 0 (m); default the runway")
@click.option("--dx", type=float, default=None, help="grid spacing (m); default a quarter of the aliasing limit")
@click.option("--slope", is_flag=True, help="also store the slopes dh/dx")
@click.option("--csv", "csv_dir", default=None, help="also write the traces as CSV into this folder (header: units, seed, case)")
@click.option(
    "--csv-layout",
    type=click.Choice(["per-trace", "wide"]),
    default="per-trace",
    show_default=True,
    help="one file per trace (x,h,h_mean), or one profiles.csv (x,h_mean,h_00000,...)",
)
@click.option("--plot", default=None, help="also write a PNG: traces and Welch PSD against the target")
@click.option("--indices", is_flag=True, help="also the pavement indices of every trace: IRI (ASTM E1926), straightedge gap")
@click.option("--segment", type=float, default=100.0, show_default=True, help="IRI segment length (m), with --indices")
@click.option("--straightedge", type=float, default=3.0, show_default=True, help="straightedge length (m), with --indices")
@click.option("--indices-plot", default=None, help="with --indices: a PNG of their distribution over the traces")
def profiles_cmd(
    case, count, seed, output, length, dx, slope, csv_dir, csv_layout, plot, indices, segment, straightedge, indices_plot
):
    """Sample random runway profiles of CASE's roughness PSD (and modulation)."""
    from ..roughness.profiles import write_profiles
    from ..support.io import Outputs

    with Outputs() as out:  # every output path checked and locked before the case is even read
        out.file(output, "output file")
        if csv_dir is not None:
            out.folder(csv_dir, "CSV folder")
        if plot is not None:
            out.file(plot, "plot file")
        if indices_plot is not None:
            out.file(indices_plot, "indices plot file")
        if not indices and (segment != 100.0 or straightedge != 3.0 or indices_plot is not None):
            raise MCSimError("--segment, --straightedge and --indices-plot set the pavement indices; accepted with --indices")
        sampler = write_profiles(
            _read_case(out, case),
            output,
            count=count,
            seed=seed,
            length=length,
            dx=dx,
            slope=slope,
            csv_dir=csv_dir,
            plot=plot,
            csv_layout=csv_layout,
            indices=indices,
            indices_plot=indices_plot,
            segment=segment,
            straightedge_length=straightedge,
        )
    click.echo(
        f"wrote {count} traces x {sampler.n} points (dx = {sampler.dx:.5g} m) to {output}"
        + (_indices_text(output) if indices else "")
        + (f", CSV in {csv_dir}" if csv_dir else "")
        + (f", figure {plot}" if plot else "")
    )


@cli.command("profile-import")
@click.argument("profile", metavar="FILE.csv")
@click.option("-o", "--output", required=True, help="HDF5 file to write (replaced atomically if it exists)")
@click.option("--x-unit", default=None, help="unit of the distance column (default: the header's, else m)")
@click.option("--h-unit", default=None, help="unit of the elevation column (default: the header's, else m)")
@click.option("--segment", type=float, default=100.0, show_default=True, help="IRI segment length (m)")
@click.option("--straightedge", type=float, default=3.0, show_default=True, help="straightedge length (m)")
@click.option("--plot", default=None, help="also write a PNG: the profile and its PSD against the fitted models")
def profile_import_cmd(profile, output, x_unit, h_unit, segment, straightedge, plot):
    """A measured profile: its pavement indices and its PSD fitted by the Gaussian and ISO 8608 models."""
    from ..roughness.measured import import_profile

    res = import_profile(profile, output, x_unit=x_unit, h_unit=h_unit, plot=plot, segment=segment, straightedge_length=straightedge)
    g, iso = res["fits"]["gaussian"], res["fits"]["iso8608"]
    click.echo(
        f"{profile}: IRI {res['iri']:.3g} m/km, {straightedge:g} m straightedge gap {1e3 * res['straightedge']:.3g} mm; "
        f"Gaussian A_r {g['A_r']:.4g} [{g['A_r_ci'][0]:.4g}, {g['A_r_ci'][1]:.4g}] m^3/rad, k_r {g['k_r']:.4g} "
        f"[{g['k_r_ci'][0]:.4g}, {g['k_r_ci'][1]:.4g}] m^2; ISO 8608 class {iso['road_class']}: G_d(0.1) {iso['G0']:.4g} "
        f"[{iso['G0_ci'][0]:.4g}, {iso['G0_ci'][1]:.4g}] m^3, w {iso['waviness']:.4g} [{iso['waviness_ci'][0]:.4g}, "
        f"{iso['waviness_ci'][1]:.4g}] -> {output}"
    )


def _indices_text(path: str) -> str:
    """The median and range of the traces' IRI and straightedge gap, for the output line."""
    import h5py

    with h5py.File(path, "r") as f:
        v, d, L = f["iri"][...], f["straightedge"][...], float(f.attrs["straightedge_length"])
    return (
        f"; IRI median {np.median(v):.3g} m/km ({v.min():.3g} to {v.max():.3g}), "
        f"{L:g} m straightedge gap median {1e3 * np.median(d):.3g} mm ({1e3 * d.max():.3g} at most)"
    )


def _read_case(out, spec: str):
    """Load CASE, declaring what it reads (the case file, a tabulated PSD's file) as inputs of
    the command, which no output may be or hold (:meth:`mcsim.support.io.Outputs.input`)."""
    import os

    if spec not in builtin_case_names() and os.path.exists(spec):
        out.input(spec, "case file")
    case = load_case(spec)
    psd_file = getattr(case.profile.psd, "file", None)
    if psd_file:
        out.input(psd_file, "PSD table")
    return case


def _check_workers(workers):
    """``--workers``: None (all cores) or an integer in [1, MAX_WORKERS], refused before any work."""
    from ..engine.executors import MAX_WORKERS
    from ..support.errors import check_int

    return None if workers is None else check_int("workers", workers, 1, hi=MAX_WORKERS)


def _named_references(references, labels) -> list:
    """``(label, file)`` of each ``--reference [LABEL=]FILE``; ``--label`` names a single one."""
    import os

    if labels and (len(labels) > 1 or len(references) != 1):
        raise MCSimError(
            f"--label given {len(labels)} times for {len(references)} --reference files; "
            "accepted one --label with one --reference, or --reference LABEL=FILE for each"
        )
    named = []
    for ref in references:
        label, sep, path = ref.partition("=")
        if not sep or not label or os.path.exists(ref):  # a file name that holds '=' is a file name
            label, path = os.path.splitext(os.path.basename(ref))[0], ref
        named.append((labels[0] if labels else label, path))
    return named


def _crossing_options(what: str, windows: str):
    """``--crossings``, ``--levels`` and ``--rate-dt``, as ``mcsim run`` and ``mcsim validate`` take them."""

    def decorate(f):
        f = click.option("--rate-dt", type=float, default=None, help=f"crossing-rate windows (s); {windows}")(f)
        f = click.option(
            "--levels",
            default="1s,2s,3s",
            show_default=True,
            help="crossing levels: numbers in the channel's unit, or multiples of its largest standard deviation (2s, by pem)",
        )(f)
        return click.option("--crossings", multiple=True, help=what)(f)

    return decorate


def _exceedance_option(f):
    """``--exceedance``, as ``mcsim run`` and ``mcsim validate`` take it."""
    return click.option(
        "--exceedance",
        "exceedances",
        multiple=True,
        help="response criteria CHANNEL:LEVEL[UNIT] or |CHANNEL|:LEVEL[UNIT] (z1.acc:0.4g), comma-separated: "
        "the probability of exceeding the level per time and over the run",
    )(f)


def _exceedance_lines(result) -> list[str]:
    """One line per criterion: the fraction beyond the level over the run and at most at one time."""
    from ..ensemble.exceedance import describe, wilson_interval

    ex = result.exceedance
    if ex is None:
        return []
    out = []
    for k, crit in enumerate(ex.criteria):
        lo, hi = wilson_interval(ex.ever[k], ex.n)
        j = int(np.argmax(ex.per_time[k]))
        out.append(
            f"exceedance {describe(crit)}: over the run {100 * ex.ever_fraction[k]:.2f}% [{100 * lo:.2f}, {100 * hi:.2f}] "
            f"of the realisations; at one time at most {100 * ex.fraction[k, j]:.2f}% (t = {ex.t[j]:.3g} s)"
        )
    return out


def _control_option(what: str):
    """``--control-variate``, as ``mcsim run`` and ``mcsim validate`` take it."""
    return click.option(
        "--control-variate",
        type=str,
        default="auto",
        show_default=True,
        help=f"auto: follow the linear twin beside each realisation {what} and use it as a control variate; off: plain estimates",
    )


def _barriers(case, crossings, levels) -> list:
    """``(channel, level)`` pairs of ``--crossings`` at ``--levels``; levels in standard
    deviations from the pseudo-excitation method (only computed when asked)."""
    if not crossings:
        return []
    from ..ensemble.barriers import check_barriers, parse_levels, resolve_barriers
    from ..model.channels import channel_names, select_channels

    model = build_model(case)
    chosen = select_channels(model, crossings)
    check_barriers([(c, 1.0) for c in chosen], channel_names(model))  # before any analytical work
    sd: dict = {}
    if any(in_sd for _, in_sd in parse_levels(levels)):
        from mcsim.analytic.pem import pem_statistics

        pem = pem_statistics(case, channels=chosen)
        sd = {c: float(np.sqrt(np.max(pem.var[pem.channel(c)]))) for c in chosen}
    return resolve_barriers(chosen, levels, lambda c: sd[c])


def _split(values):
    out = []
    for v in values:
        out += [x for x in v.split(",") if x]
    return out


@cli.command("run")
@click.argument("case", metavar="CASE")
@click.option("--n", "n", type=int, required=True, help="number of realisations (>= 2)")
@click.option("--seed", "-s", type=int, default=0, show_default=True, help="master seed, 0 <= seed < 2**63")
@click.option("-o", "--output", required=True, help="HDF5 result file")
@click.option(
    "--block",
    type=int,
    default=64,
    show_default=True,
    help="realisations per block (rounded up to a multiple of 16); results do not depend on it",
)
@click.option("--workers", type=int, default=None, help="threads (default: all cores)")
@click.option("--dask", default=None, help="scheduler address, or local:K for a local cluster of K workers")
@click.option("--contact", type=str, default="linear", show_default=True, help="linear or unilateral")
@click.option(
    "--method",
    type=str,
    default="rk4",
    show_default=True,
    help="rk4, rk3, heun2, rk6 (fixed step = the case's dt) or dopri54 (adaptive)",
)
@click.option(
    "--propagation",
    type=str,
    default="auto",
    show_default=True,
    help="auto, maps (one composed map per output interval: linear contact, fixed step) or stages (the stage kernel)",
)
@click.option("--channels", multiple=True, help="channels or patterns, comma-separated (default: see docs)")
@click.option("--output-dt", type=float, default=None, help="output interval (s), a multiple of dt; default 0.01")
@click.option("--cov", "cov", multiple=True, help="equal-time covariance pairs a:b, comma-separated")
@click.option("--cov2", "cov2", multiple=True, help="two-time covariance pairs a:b, comma-separated")
@click.option("--cov2-dt", type=float, default=0.1, show_default=True, help="coarse grid of the two-time covariance (s)")
@click.option("--trajectories", type=int, default=0, show_default=True, help="keep the first M full trajectories")
@click.option("--rtol", type=float, default=1e-7, show_default=True, help="dopri54 relative tolerance")
@click.option("--atol", type=float, default=1e-10, show_default=True, help="dopri54 absolute tolerance")
@click.option("--resume", is_flag=True, help="continue a killed run from OUTPUT.ckpt")
@click.option(
    "--checkpoint-every", type=float, default=30.0, show_default=True, help="seconds between checkpoints (0: after every block)"
)
@_crossing_options(
    "count level crossings and first passage of these .disp/.vel channels at every step (comma-separated)",
    "whole output intervals; default one",
)
@_control_option("of a nonlinear run")
@_exceedance_option
@click.option("--plot", default=None, help="also write a PNG: mean and variance with 95% bands of a few channels")
@click.option("--quiet", "-q", is_flag=True, help="no progress bar")
def run_cmd(
    case,
    n,
    seed,
    output,
    block,
    workers,
    dask,
    contact,
    method,
    propagation,
    channels,
    output_dt,
    cov,
    cov2,
    cov2_dt,
    trajectories,
    rtol,
    atol,
    resume,
    checkpoint_every,
    crossings,
    levels,
    rate_dt,
    control_variate,
    exceedances,
    plot,
    quiet,
):
    """Monte Carlo ensemble of CASE: statistics of every channel, in HDF5."""
    import os
    import time

    from ..engine import make_plan, run_budget, run_ensemble
    from ..engine.executors import check_dask_address
    from ..support.budget import check_disk
    from ..support.errors import RunFailure, check_float
    from ..support.io import Outputs

    checkpoint_every = check_float("checkpoint-every", checkpoint_every, lo=0.0, hi=1e6, unit="s")
    _check_workers(workers)
    if dask is not None:
        check_dask_address(dask)
    with Outputs() as out:
        out.file(output, "output file")
        if plot is not None:
            out.file(plot, "plot file")
        ckpt = out.file(output + ".ckpt", "checkpoint")
        if os.path.exists(ckpt) and not resume:
            raise MCSimError(f"an unfinished run left '{ckpt}': add --resume to continue it, or delete it")
        if resume and not os.path.exists(ckpt):
            raise MCSimError(f"--resume: no checkpoint '{ckpt}' to continue from; accepted without --resume to start afresh")
        prep_start = time.perf_counter()
        with _warnings_as_lines():
            the_case = _read_case(out, case)
            plan = make_plan(
                the_case,
                n=n,
                seed=seed,
                block=block,
                method=method,
                contact=contact,
                channels=_split(channels) or None,
                output_dt=output_dt,
                cov_pairs=_split(cov),
                cov2_pairs=_split(cov2),
                cov2_dt=cov2_dt,
                trajectories=trajectories,
                rtol=rtol,
                atol=atol,
                crossings=_barriers(the_case, _split(crossings), levels),
                rate_dt=rate_dt,
                propagation=propagation,
                control_variate=control_variate,
                exceedances=_split(exceedances),
            )
            reference = _control_reference(plan)
        check_disk("output file", output, run_budget(plan, workers).output)
        preparation = time.perf_counter() - prep_start  # the model, guards and, for maps, the maps
        result = run_ensemble(
            plan,
            workers=workers,
            dask=dask,
            checkpoint=ckpt,
            resume=resume,
            checkpoint_every=checkpoint_every,
            progress=False if quiet else None,
            notify=_note,
            control_reference=reference,
        )
        problem = result.untrustworthy()
        if problem:
            if os.path.exists(ckpt):
                os.remove(ckpt)  # the run is finished, not unfinished: nothing to resume
            raise RunFailure(f"{problem}; no result was written")
        _write_run(result, output, plot, ckpt, plan.n)
        out.after_commit(lambda: os.path.exists(ckpt) and os.remove(ckpt))
    for status, count in result.failures().items():
        click.echo(f"mcsim: warning: {count} of {plan.n} realisations failed: {status.message}", err=True)
    wall = result.attrs["wall_time"]
    click.echo(
        f"{plan.n} realisations of {result.attrs['case']} ({result.n_failed} failed) in "
        f"{wall:.2f} s after {preparation:.2f} s of preparation ({plan.propagation}), {plan.n / max(wall, 1e-9):.1f} per second; "
        f"{len(plan.channels)} channels x "
        f"{result.t.size} times; lift-off in {100 * result.lifted_fraction:.2f}%{_stops_text(result)}{control_text(result)} "
        f"-> {output}"
    )
    for line in _exceedance_lines(result):
        click.echo(line)


def _control_reference(plan):
    """The control twin's exact variance where the plan follows one (pem on the twin)."""
    if plan.control_variate != "twin":
        return None
    from ..analytic import control_reference

    return control_reference(plan)


def control_text(result) -> str:
    """The control variates' variance reduction of the variance, least and most, for the output line."""
    vrf = result.variance_reduction()
    if not vrf:
        return ""
    lo = min(vrf, key=lambda c: vrf[c][1])
    hi = max(vrf, key=lambda c: vrf[c][1])
    return f"; control twin: variance reduction {vrf[lo][1]:.3g}x ({lo}) to {vrf[hi][1]:.3g}x ({hi})"


def _stops_text(result) -> str:
    """The oleo strut's stops reached, as the output line reports lift-off."""
    if result.stopped_fraction is None:
        return ""
    top, bottom = result.stopped_fraction
    return f", top-out in {100 * top:.2f}%, bottoming in {100 * bottom:.2f}%"


_PLOTTED = ("z1.disp", "z2.acc", "wingL.1.disp", "tyre.force", "runway.1.disp")


def _write_run(result, output: str, plot: str | None, ckpt: str, n: int) -> None:
    """The result file and its figure; a failed write says what the checkpoint keeps."""
    from ..support.errors import OutputError

    try:
        result.to_hdf5(output)
        if plot:
            result.plot([c for c in _PLOTTED if c in result.channels] or result.channels[:4], plot)
    except OutputError as exc:  # nothing computed is lost: the last checkpoint says how far it got
        raise OutputError(f"{exc}{_checkpoint_hint(ckpt, n, argv=None)}") from None


@cli.command("analytic")
@click.argument("case", metavar="CASE")
@click.option(
    "--method",
    type=str,
    default="exact",
    show_default=True,
    help="exact or published (frozen coupling, constant speed, Gaussian PSD), pem (any case; an oleo "
    "case's linear twin), or eqlin (Gaussian closure of the oleo strut and the unilateral tyre)",
)
@click.option(
    "--contact", type=str, default="linear", show_default=True, help="linear or unilateral (the tyre cannot pull; eqlin only)"
)
@click.option("-o", "--output", required=True, help="HDF5 file (the simulator's layout)")
@click.option("--channels", multiple=True, help="channels or patterns, comma-separated (default: as mcsim run)")
@click.option("--output-dt", type=float, default=None, help="output interval (s); default 0.01")
@click.option("--cov", "cov", multiple=True, help="equal-time covariance pairs a:b, comma-separated")
@click.option("--cov2", "cov2", multiple=True, help="two-time covariance pairs a:b, comma-separated")
@click.option("--cov2-dt", type=float, default=0.1, show_default=True, help="coarse grid of the two-time covariance (s)")
def analytic_cmd(case, method, contact, output, channels, output_dt, cov, cov2, cov2_dt):
    """Analytical mean and variance of CASE: closed forms or the pseudo-excitation method."""
    import time

    from mcsim.analytic import analytic_statistics

    from ..model.channels import select_channels
    from ..support.errors import RunFailure
    from ..support.io import Outputs

    with Outputs() as out:
        out.file(output, "output file")
        c = _read_case(out, case)
        chosen = select_channels(build_model(c), _split(channels)) if channels else None
        t0 = time.perf_counter()
        with _warnings_as_lines():
            res = analytic_statistics(
                c,
                method,
                channels=chosen,
                output_dt=output_dt,
                cov_pairs=_split(cov),
                cov2_pairs=_split(cov2),
                cov2_dt=cov2_dt,
                contact=contact,
                notify=_note,
            )
        if not (np.all(np.isfinite(res.mean)) and np.all(np.isfinite(res.var))):
            raise RunFailure(f"{method} statistics of {c.name} are not finite; no result was written")
        res.to_hdf5(output)
    closure = f", {res.attrs['iterations']} closure iterations" if method == "eqlin" else ""
    twin = " (its linear twin)" if "linear_twin" in res.attrs else ""
    click.echo(
        f"{method} statistics of {c.name}{twin}: {len(res.channels)} channels x {res.t.size} times in "
        f"{time.perf_counter() - t0:.2f} s{closure} -> {output}"
    )


@cli.command("validate")
@click.argument("case", metavar="CASE", default="taxi-60")
@click.option("--n", "n", type=int, default=2000, show_default=True, help="Monte Carlo realisations")
@click.option("--seed", "-s", type=int, default=0, show_default=True)
@click.option("-o", "--output", default=None, help="output folder (default: validation-CASE/)")
@click.option("--channels", multiple=True, help="channels, comma-separated (default: the validation set)")
@click.option("--workers", type=int, default=None, help="threads (default: all cores)")
@click.option(
    "--reference",
    "references",
    multiple=True,
    help="[LABEL=]FILE: an external closed form to validate too, HDF5 (simulator layout) or CSV "
    "(t, <channel>.mean, <channel>.var); the label defaults to the file name",
)
@click.option("--label", "labels", multiple=True, help="the label of a single --reference (several: --reference LABEL=FILE)")
@_crossing_options(
    "also compare level crossings (Rice) and first passage (Poisson, Vanmarcke) of these .disp/.vel channels",
    "default about a twentieth of the run",
)
@click.option(
    "--compare-from",
    type=float,
    default=0.0,
    show_default=True,
    help="compare means and variances from this time on (s): a stationary closed form after the transient",
)
@click.option(
    "--contact",
    type=str,
    default="linear",
    show_default=True,
    help="linear or unilateral: the Monte Carlo's tyre contact (eqlin follows it; the linear forms stay bilateral)",
)
@_control_option("of a nonlinear case")
@_exceedance_option
def validate_cmd(
    case,
    n,
    seed,
    output,
    channels,
    workers,
    references,
    labels,
    crossings,
    levels,
    rate_dt,
    compare_from,
    contact,
    control_variate,
    exceedances,
):
    """Is the closed form true? Monte Carlo against every analytical method that applies."""
    import os

    from mcsim.validation.validate import integrator_summary, validate

    from ..roughness.sampler import check_seed
    from ..support.errors import check_int
    from ..support.io import Outputs

    check_int("n", n, 2, hi=10**7)
    check_seed(seed)
    _check_workers(workers)
    named = _named_references(references, labels)
    with Outputs() as declared:
        if output is not None:
            declared.folder(output, "output folder")  # before the case is read
        for label, path in named:
            declared.input(path, f"reference '{label}'")
        c = _read_case(declared, case)
        out = output or f"validation-{c.name}"
        declared.folder(out, "output folder")
        with _warnings_as_lines():
            summary = validate(
                c,
                n=n,
                seed=seed,
                out_dir=out,
                channels=_split(channels) or None,
                workers=workers,
                references=named,
                crossings=_split(crossings),
                levels=levels,
                rate_dt=rate_dt,
                compare_from=compare_from,
                contact=contact,
                control_variate=control_variate,
                exceedances=_split(exceedances),
                notify=_note,
            )
    for r in summary.get("exceedance", []):
        lo, hi = r["over_run_mc_ci"]
        click.echo(
            f"exceedance {r['criterion']}: {r['method']} "
            + (
                f"{'agrees' if r['agrees'] else 'DISAGREES'} per time (max |z| {r['max_abs_z']:.3g} over {r['tested_times']} times)"
                if r["tested_times"]
                else "predicts 0 or 1 at every time (nothing to test per time)"
            )
            + f"; over the run MC {100 * r['over_run_mc']:.2f}% [{100 * lo:.2f}, {100 * hi:.2f}], "
            f"at least {100 * r['over_run_at_least']:.2f}% by {r['method']}"
            + (f", Poisson-Rice {100 * r['over_run_poisson']:.2f}%" if r["over_run_poisson"] is not None else "")
        )
    cv = summary.get("control_variate")
    if cv:
        vrf = {c: v["var"] for c, v in cv["variance_reduction"].items()}
        lo, hi = min(vrf, key=vrf.get), max(vrf, key=vrf.get)
        click.echo(f"control twin: variance reduction of the variances {vrf[lo]:.3g}x ({lo}) to {vrf[hi]:.3g}x ({hi})")
    for m in summary["methods"]:
        rs = [r for r in summary["results"] if r["method"] == m]
        click.echo(
            f"{m:>9}: {sum(r['agrees'] for r in rs)} of {len(rs)} comparisons agree (max |z| {max(r['max_abs_z'] for r in rs):.3g})"
            + _how_far_text(rs)
        )
    if summary["integrator"]:
        worst, below = integrator_summary(summary["integrator"])
        click.echo(
            f"integrator: {worst['method']} bias up to {worst['var_bias_of_peak']:.2g} of a channel's peak "
            f"variance ({worst['channel']}), subtracted; {below} of {len(summary['integrator'])} "
            "channels below one standard error"
        )
    rows = summary["crossings"]
    if rows:
        for m in dict.fromkeys(r["method"] for r in rows):
            rs = [r for r in rows if r["method"] == m]
            click.echo(
                f"crossings: {m}: Rice agrees on {sum(r['agrees'] for r in rs)} of {len(rs)} barriers "
                f"(max |z| {max(max(r['max_abs_z'], abs(r['z_expected'])) for r in rs):.3g})"
            )
        for r in summary["first_passage"]:
            if r["method"] == "pem" and r["barrier"] == "x >= b":
                misses = ", ".join(f"{k} {r[k]:.3g} ({r[k + '_miss']:+.3g})" for k in ("poisson", "vanmarcke") if k in r)
                band = f"[{r['p_lo']:.3g}, {r['p_hi']:.3g}]"
                click.echo(f"first passage {r['channel']} >= {r['level']:.4g}: MC {r['p_mc']:.3g} {band}; {misses}")
    click.echo(f"wrote {os.path.join(out, 'summary.json')}, report.md and figures in {summary['wall_time']:.1f} s")


def _how_far_text(rows) -> str:
    """The largest time-averaged variance error of a method, with its interval: how wrong, not
    only whether.

    The channel is the worst of ``m``, so its own 95 % interval (the report's, from the K
    batches) would exclude zero by chance far more often than one time in twenty even where the
    closed form is exact (pem on a linear landing at N = 256: +7.4 % [+3.6, +11.2] on one
    channel of 27, then -0.7 % [-1.7, +0.3] at N = 8000). The line gives the interval that holds
    for all ``m`` at once (Bonferroni: Student's t at 0.025 / m with K - 1 degrees of freedom)."""
    from ..support.distributions import student_isf

    rs = [r for r in rows if r["statistic"] == "var" and r.get("rel_error") is not None]
    if not rs:
        return ""
    r = max(rs, key=lambda r: abs(r["rel_error"]))
    ci, K, m = r.get("rel_error_ci"), r.get("batches"), len(rs)
    band = ""
    if ci:
        lo, hi, over = ci[0], ci[1], ""
        if K and K >= 2 and m > 1:
            half = 0.5 * (hi - lo) * float(student_isf(0.025 / m, K - 1)) / float(student_isf(0.025, K - 1))
            lo, hi, over = r["rel_error"] - half, r["rel_error"] + half, f" over the {m} channels"
        band = f"; [{100 * lo:+.2f}, {100 * hi:+.2f}] at 95 %{over}"
    return f"; variance off by {100 * r['rel_error']:+.2f} % on average ({r['channel']}{band})"


@cli.command("converge")
@click.argument("case", metavar="CASE")
@click.option("-o", "--output", default=None, help="output folder (default: converge-CASE/)")
@click.option("--max-n", type=int, default=2000, show_default=True, help="largest ensemble of the N study")
@click.option("--replications", type=int, default=4, show_default=True, help="independent ensembles per N")
@click.option("--workers", type=int, default=None, help="threads (default: all cores)")
def converge_cmd(case, output, max_n, replications, workers):
    """Error against N (with the N^-1/2 line), against dt (the order) and against n_p; on an
    oleo case also the confidence width against N with and without control variates."""
    from mcsim.validation.converge import converge

    from ..support.errors import check_int
    from ..support.io import Outputs

    check_int("max-n", max_n, 250, hi=10**7)
    check_int("replications", replications, 1, hi=1000)
    _check_workers(workers)
    with Outputs() as declared:
        if output is not None:
            declared.folder(output, "output folder")
        c = _read_case(declared, case)
        counts = []
        k = max_n
        while k >= 125 and len(counts) < 6:
            counts.insert(0, k)
            k //= 2
        out = output or f"converge-{c.name}"
        declared.folder(out, "output folder")
        with _warnings_as_lines():
            res = converge(c, out, counts=tuple(counts), replications=replications, workers=workers)
    click.echo(f"N study: slope {res['n_study']['slope']:.3f} (expected -0.5) against {res['n_study']['reference']}")
    click.echo(f"dt study: observed order {res['dt_study']['slope']:.2f} ({res['dt_study']['method']})")
    P = res["np_study"]
    groups = [
        ("without residual flexibility", lambda r: not r["residual"]),
        ("with residual flexibility", lambda r: r["residual"] and not r["pairs"]),
    ]
    groups += [(f"with {r['pairs']} residual pairs", lambda r, k=r["pairs"]: r["pairs"] == k) for r in P["rows"] if r["pairs"]]
    for label, keep in groups:
        rows = [r for r in P["rows"][:-1] if keep(r)]
        click.echo(
            f"n_p study {label} (against n_p = {P['reference']['n_p']} with residual flexibility): "
            + ", ".join(
                f"n_p {r['n_p']}: contact {100 * r['contact_mean_rel']:+.1f}% (var {100 * r['contact_var_rel']:+.1f}%) "
                f"tyre var {100 * r['tyre_var_rel']:+.2f}%"
                for r in rows
            )
        )
    C = res["control_study"]
    if C is not None:
        click.echo(
            f"control study: variance half-width {100 * C['relative_half_width']['plain'][-1]:.2f}% plain, "
            f"{100 * C['relative_half_width']['control'][-1]:.2f}% with the linear twin at N = {C['counts'][-1]} "
            f"(slopes {C['slope']['plain']:.3f}, {C['slope']['control']:.3f})"
        )
    click.echo(f"wrote {out}/converge.json and {3 if C is None else 4} figures")


@cli.command("paper")
@click.option("-o", "--output", default="paper", show_default=True, help="output folder")
@click.option("--n", "n", type=int, default=500, show_default=True, help="realisations per case")
@click.option("--seed", "-s", type=int, default=0, show_default=True)
@click.option(
    "--analytic", type=str, default="all", show_default=True, help="pseudo-excitation lines for: all cases (about 70 s), taxi, none"
)
@click.option("--workers", type=int, default=None, help="threads (default: all cores)")
def paper_cmd(output, n, seed, analytic, workers):
    """The paper's Figures 2-7 with Monte Carlo bands, and its section 3 checked."""
    from mcsim.validation.paper import paper

    from ..support.errors import check_int
    from ..support.io import Outputs

    if analytic not in ("taxi", "all", "none"):
        raise MCSimError(f"analytic = {analytic!r}: accepted taxi, all or none")
    from ..roughness.sampler import check_seed

    check_int("n", n, 2, hi=10**7)
    check_seed(seed)
    _check_workers(workers)
    with Outputs() as declared:
        declared.folder(output, "output folder")
        with _warnings_as_lines():
            res = paper(output, n=n, seed=seed, analytic=analytic, workers=workers)
    held = sum(c["holds"] for c in res["statements"])
    click.echo(f"{held} of {len(res['statements'])} checked statements hold; figures 2-7 and paper.md in {output}/")


@cli.command("bench")
@click.option("--json", "as_json", is_flag=True, help="print JSON instead of a table")
@click.option("--n", "n", type=int, default=2000, show_default=True, help="engine realisations")
@click.option("--workers", type=int, default=None, help="engine threads (default: all cores)")
@click.option(
    "--baseline-duration",
    type=float,
    default=1.0,
    show_default=True,
    help="simulated seconds for the slow baselines (rates are scaled to full runs)",
)
@click.option("--no-scaling", is_flag=True, help="skip the n_p = 3 ... 1000 study")
@click.option("--memory", is_flag=True, help="also measure peak memory at N = 1e3 and 1e5")
@click.option("--pem", is_flag=True, help="also time method=pem on every built-in case (about 2 min)")
@click.option("--no-paths", is_flag=True, help="skip maps against stages on every built-in case (about 2 min)")
@click.option("--no-residual", is_flag=True, help="skip the cost of residual flexibility (about 1 min)")
def bench_cmd(as_json, n, workers, baseline_duration, no_scaling, memory, pem, no_paths, no_residual):
    """Engine speed on taxi-60 against solve_ivp, a NumPy RK4 and a NumPy exact-LTI propagation,
    the composed maps against the stage kernel on every built-in case, and the cost against n_p."""
    from ..support.errors import check_float, check_int
    from .bench import format_table, main_json, run_bench

    check_int("n", n, 16, hi=10**7)
    check_float("baseline-duration", baseline_duration, lo=0.01, hi=3600.0, unit="s")
    _check_workers(workers)
    with _warnings_as_lines():  # the built-in cases' own warnings (their output grids), each once
        res = run_bench(
            n=n,
            baseline_duration=baseline_duration,
            workers=workers,
            scaling=not no_scaling,
            memory=memory,
            pem=pem,
            paths=not no_paths,
            residual=not no_residual,
        )
    click.echo(main_json(res) if as_json else format_table(res))


@cli.command("verify")
@click.argument("files", metavar="FILE...", nargs=-1, required=True)
def verify_cmd(files):
    """Check result, analytic, profile and checkpoint files: every dataset's fletcher32 checksum
    and SHA-256 and the content digest. Prints 'ok' or what is damaged; exit 1 if any is."""
    from ..support.digests import verify_file
    from ..support.errors import RunFailure

    damaged = 0
    for path in files:
        problems = verify_file(path)
        damaged += bool(problems)
        click.echo(f"{path}: " + ("ok" if not problems else "damaged: " + "; ".join(problems)))
    if damaged:
        raise RunFailure(f"{damaged} of {len(files)} files are damaged")


def _note(text: str) -> None:
    """A long computation's progress, as it happens: one ``mcsim: note:`` line on standard error."""
    click.echo(f"mcsim: note: {text}", err=True)


class _warnings_as_lines:
    """Print the tool's warnings as ``mcsim: warning: ...`` lines, each once."""

    def __enter__(self):
        import warnings

        self._ctx = warnings.catch_warnings(record=True)
        self._caught = self._ctx.__enter__()
        from ..support.errors import MCSimWarning

        warnings.simplefilter("always", MCSimWarning)
        return self

    def __exit__(self, *exc):
        from ..support.errors import MCSimWarning

        self._ctx.__exit__(*exc)
        seen = set()
        for w in self._caught:
            text = str(w.message)
            if issubclass(w.category, MCSimWarning) and text not in seen:
                seen.add(text)
                click.echo(f"mcsim: warning: {' '.join(text.split())}", err=True)
        return False


_SIGNALLED: list = []  # the signal that stopped the command, for its exit status


def _on_signal(signum, frame):
    """SIGINT and SIGTERM: during a run, a stop request the driver honours at the next block
    (checkpoint, one line); otherwise, or on a second signal, stop at once."""
    import signal

    from ..support import interrupts
    from ..support.errors import Terminated

    name = "SIGTERM" if signum == signal.SIGTERM else "SIGINT"
    _SIGNALLED.append(name)
    if interrupts.active() and interrupts.request(name):
        return
    raise Terminated() if name == "SIGTERM" else KeyboardInterrupt()


def _install_signal_handlers() -> None:
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return
    # SIGTERM (a batch scheduler, kill) stops a run as Ctrl-C does: checkpoint, one line, exit 143
    signal.signal(signal.SIGTERM, _on_signal)
    signal.signal(signal.SIGINT, _on_signal)
    # past a file-size limit, a write fails with EFBIG (one line) instead of killing the process
    if hasattr(signal, "SIGXFSZ"):
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)


def _checkpoint_hint(ckpt: str, n: int, argv=None) -> str:
    """What survives a failed write of a run's result: its last checkpoint, if any."""
    import os

    if not os.path.exists(ckpt):
        return ""
    import h5py

    from ..ensemble.stats import CHUNK

    try:
        with h5py.File(ckpt, "r") as f:
            done = min(n, CHUNK * int(f.attrs["committed_chunks"]))
    except (OSError, KeyError, ValueError):
        return ""
    return f"; the checkpoint '{ckpt}' keeps {done} of {n} realisations: make room and continue with: {_resume_hint(argv)}"


def _resume_hint(argv) -> str:
    import shlex

    args = list(sys.argv[1:] if argv is None else argv)
    if "--resume" not in args:
        args.append("--resume")
    return "mcsim " + " ".join(shlex.quote(a) for a in args)


def main(argv=None):
    """Entry point: run the CLI; every failure is one ``mcsim: error:`` line and a non-zero exit.

    Exit status: 0 success; 1 the work failed (a write, a damaged file, a run whose result cannot
    be trusted); 2 bad input (refused before any work); 70 an internal error (a bug: please
    report it; ``MCSIM_DEBUG=1`` shows the traceback); 130 / 143 interrupted by SIGINT / SIGTERM.
    """
    import os

    from ..support.errors import RunInterrupted, Terminated

    # the application, not the library, picks the backend: files only, never a window
    os.environ.setdefault("MPLBACKEND", "Agg")
    _install_signal_handlers()
    from ..support.blas import pin_process

    pin_process()  # the same numbers whatever the cores and OMP/OPENBLAS_NUM_THREADS
    try:
        cli.main(args=argv, prog_name="mcsim", standalone_mode=False)
    except MCSimError as exc:
        click.echo(f"mcsim: error: {' '.join(str(exc).split())}", err=True)
        sys.exit(exc.exit_code)
    except click.exceptions.Exit as exc:
        sys.exit(exc.exit_code)
    except click.ClickException as exc:
        msg = " ".join(exc.format_message().split())
        click.echo(f"mcsim: error: {msg}", err=True)
        sys.exit(2)
    except RunInterrupted as exc:
        hint = f"; continue with: {_resume_hint(argv)}" if exc.checkpoint else ""
        click.echo(f"mcsim: {exc}{hint}", err=True)
        sys.exit(143 if exc.signal_name == "SIGTERM" else 130)
    except (click.exceptions.Abort, KeyboardInterrupt) as exc:
        term = isinstance(exc, Terminated) or _SIGNALLED[-1:] == ["SIGTERM"]
        click.echo(f"mcsim: interrupted ({'SIGTERM' if term else 'SIGINT'}); nothing was written", err=True)
        sys.exit(143 if term else 130)
    except MemoryError:
        click.echo("mcsim: error: out of memory; nothing was written (a smaller n, block or fewer channels needs less)", err=True)
        sys.exit(1)
    except OSError as exc:
        from ..support.io import _os_reason

        where = f" ('{exc.filename}')" if getattr(exc, "filename", None) else ""
        click.echo(f"mcsim: error: {_os_reason(exc)}{where}; nothing was written", err=True)
        sys.exit(1)
    except Exception as exc:
        if os.environ.get("MCSIM_DEBUG"):
            raise
        text = " ".join(str(exc).split())[:300]
        click.echo(
            f"mcsim: error: internal error ({type(exc).__name__}: {text}); nothing was written; "
            "please report it with the command (MCSIM_DEBUG=1 shows the traceback)",
            err=True,
        )
        sys.exit(70)
    sys.exit(0)


def run() -> None:
    """The ``mcsim`` command (console script and ``python -m mcsim``): :func:`main`, then leave
    without the interpreter's teardown where nothing is left to finish.

    Once Numba's kernels are loaded, the teardown (the modules' and LLVM's finalizers) takes
    0.2-0.4 s on 2 cores, after every output is written and closed: 3-5 % of the README's main
    job. So when no other thread and no child process is alive, the output streams are flushed
    and the process ends with :func:`main`'s status at once; otherwise it exits normally and
    waits for them. A library caller of :func:`main` keeps the ordinary ``SystemExit``."""
    try:
        main()
    except SystemExit as exc:
        code = exc.code
    else:  # pragma: no cover - main always exits
        code = 0
    _leave(code)


def _leave(code) -> None:
    import logging
    import multiprocessing
    import os
    import threading

    if code is None:
        code = 0
    if not isinstance(code, int) or threading.active_count() > 1 or multiprocessing.active_children():
        sys.exit(code)
    logging.shutdown()
    try:
        sys.stdout.flush()
        sys.stderr.flush()
    except (OSError, ValueError):  # a closed or broken stream: the ordinary exit reports it
        sys.exit(code)
    os._exit(code)


if __name__ == "__main__":  # pragma: no cover
    run()
