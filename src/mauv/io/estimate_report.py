"""``mauv estimate``: on-line parameter estimation run folder (thesis §5.6).

:func:`run_estimate` runs the excitation manoeuvre with the plant, the sensor suite and the
hybrid-EKF parameter estimator (:mod:`mauv.estimation.online`) and writes a run folder::

    <out>/<stamp>-estimate-<design>/
        summary.json         settings, per-parameter truth / initial / final estimate / σ / error,
                             identifiability, NEES statistics, timings
        log.parquet          every signal of the single run (mauv.sim.log layout)
        parameters.parquet   time, <name>, <name>.std, <name>.lower_3sigma, <name>.upper_3sigma,
                             <name>.truth per estimated parameter (SI units, see summary units)
        nees.parquet         (with --monte-carlo) time, batch-average NEES (full and parameters
                             only), the two-sided 95 % χ² bounds of the batch average
        figures/parameters.png   estimate with the ±3σ band and the truth, one panel per parameter
        figures/nees.png         NEES of the single run and of the batch average with the bounds

Identifiability (from the single run's final covariance): per parameter the ratio of posterior to
prior standard deviation; a parameter is *identified* when the ratio is below
:data:`IDENTIFIED_RATIO`. The information gained, J = P_Φ⁻¹ − P_Φ,0⁻¹ in prior-σ-scaled units,
gives the directions the data did not inform: eigenvalues below :data:`INFORMATION_FLOOR` (the
prior's own information is 1 per direction) count as unidentified, and each is reported by the
parameters that dominate its eigenvector.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pyarrow as pa  # noqa: E402
import pyarrow.parquet as pq  # noqa: E402
from scipy.stats import chi2  # noqa: E402

from mauv import __version__  # noqa: E402
from mauv.estimation.parameters import PARAMETERS, check_parameter_names  # noqa: E402
from mauv.io.run_folder import new_run_folder  # noqa: E402
from mauv.sim.log import write_parquet, write_summary_json  # noqa: E402
from mauv.sim.runner import SimulationDiverged  # noqa: E402

DEFAULT_PARAMETERS = ("d_quad_u", "kt_quad_fwd")
IDENTIFIED_RATIO = 0.2
INFORMATION_FLOOR = 1.0
NEES_TRANSIENT_S = 5.0
"""Seconds at the start left out of the NEES fraction (the initial convergence)."""


def nees_bounds(dof: int, members: int, confidence: float = 0.95) -> tuple[float, float]:
    """Two-sided χ² interval of the batch-average NEES: χ²_{B·dof}(α/2, 1 − α/2) / B (Bar-Shalom §5.4.2)."""
    alpha = 1.0 - confidence
    lo, hi = chi2.ppf([alpha / 2.0, 1.0 - alpha / 2.0], members * dof)
    return float(lo / members), float(hi / members)


def identifiability(names, p_final, prior_std) -> dict:
    """Posterior/prior σ per parameter and the unidentified directions of the information gained."""
    names = list(names)
    prior_std = np.asarray(prior_std, float)
    post_std = np.sqrt(np.diag(p_final))
    ratio = post_std / prior_std
    scaled = p_final / np.outer(prior_std, prior_std)
    gained = np.linalg.inv(scaled) - np.eye(len(names))
    gained = 0.5 * (gained + gained.T)
    eigval, eigvec = np.linalg.eigh(gained)
    weak = []
    for value, vec in zip(eigval, eigvec.T):
        if value < INFORMATION_FLOOR:
            order = np.argsort(-np.abs(vec))
            weak.append({
                "information": float(value),
                "direction": {names[i]: float(vec[i]) for i in order if abs(vec[i]) > 0.2},
            })
    positive = eigval[eigval > 0]
    return {
        "per_parameter": {
            n: {"posterior_over_prior_std": float(r), "identified": bool(r < IDENTIFIED_RATIO)}
            for n, r in zip(names, ratio)
        },
        "identified": [n for n, r in zip(names, ratio) if r < IDENTIFIED_RATIO],
        "not_identified": [n for n, r in zip(names, ratio) if r >= IDENTIFIED_RATIO],
        "information_eigenvalues": eigval.tolist(),
        "information_rank": int(np.sum(eigval >= INFORMATION_FLOOR)),
        "information_condition": float(positive.max() / positive.min()) if positive.size else None,
        "weak_directions": weak,
        "rule": f"identified when posterior σ < {IDENTIFIED_RATIO} × prior σ; information eigenvalues "
                f"(prior-σ units, the prior itself contributes 1) below {INFORMATION_FLOOR} are unidentified directions",
    }


def nees_statistics(time_s, nees_avg, dof: int, members: int, transient_s: float = NEES_TRANSIENT_S) -> dict:
    lo, hi = nees_bounds(dof, members)
    keep = np.asarray(time_s) >= transient_s
    values = np.asarray(nees_avg)[keep]
    inside = (values >= lo) & (values <= hi)
    return {
        "dof": dof, "members": members, "lower_95": lo, "upper_95": hi,
        "fraction_inside": float(inside.mean()) if values.size else None,
        "fraction_below": float((values < lo).mean()) if values.size else None,
        "fraction_above": float((values > hi).mean()) if values.size else None,
        "mean": float(values.mean()) if values.size else None,
        "after_s": transient_s,
    }


def _parameter_table(result, setup) -> dict[str, np.ndarray]:
    est = result.signals["estimator.params"]
    std = result.signals["estimator.params_std"]
    cols = {"time": result.time}
    for j, name in enumerate(setup.filt.names):
        cols[name] = est[:, j]
        cols[f"{name}.std"] = std[:, j]
        cols[f"{name}.lower_3sigma"] = est[:, j] - 3 * std[:, j]
        cols[f"{name}.upper_3sigma"] = est[:, j] + 3 * std[:, j]
        cols[f"{name}.truth"] = np.full_like(est[:, j], setup.phi_true[j])
    return cols


def _write_table(cols: dict, path: Path, meta: dict) -> None:
    table = pa.table({k: pa.array(np.asarray(v, float)) for k, v in cols.items()})
    table = table.replace_schema_metadata({b"mauv": json.dumps(meta)})
    pq.write_table(table, path)


def _figures(folder: Path, result, setup, batch_stats, batch_series) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    names = setup.filt.names
    t = result.time
    est = result.signals["estimator.params"]
    std = result.signals["estimator.params_std"]
    fig, axes = plt.subplots(len(names), 1, figsize=(8, 2.4 * len(names) + 0.6), sharex=True, squeeze=False)
    for j, (name, ax) in enumerate(zip(names, axes[:, 0])):
        ax.fill_between(t, est[:, j] - 3 * std[:, j], est[:, j] + 3 * std[:, j], alpha=0.25, label="±3σ")
        ax.plot(t, est[:, j], label="estimate")
        ax.axhline(setup.phi_true[j], color="k", ls="--", lw=1, label="truth")
        ax.set_ylabel(f"{name}\n[{PARAMETERS[name][2]}]")
        span = 2.0 * max(abs(setup.phi_true[j]), 3 * std[0, j])
        ax.set_ylim(setup.phi_true[j] - span, setup.phi_true[j] + span)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="upper right", fontsize=8)
    axes[-1, 0].set_xlabel("time [s]")
    fig.suptitle("On-line parameter estimation (hybrid EKF)")
    fig.tight_layout()
    paths = [folder / "parameters.png"]
    fig.savefig(paths[0], dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(8, 3.6))
    dof = len(setup.filt.truth_indices)
    ax.semilogy(t, np.maximum(result.signals["monitor.nees"], 1e-3), lw=0.8, label=f"single run (dof {dof})")
    if batch_series is not None:
        bt, avg = batch_series
        ax.semilogy(bt, avg, label=f"batch average ({batch_stats['members']} runs)")
        ax.axhline(batch_stats["lower_95"], color="k", ls="--", lw=1, label="95 % χ² bounds")
        ax.axhline(batch_stats["upper_95"], color="k", ls="--", lw=1)
    else:
        lo, hi = chi2.ppf([0.025, 0.975], dof)
        ax.axhline(lo, color="k", ls="--", lw=1, label="95 % χ² bounds (one run)")
        ax.axhline(hi, color="k", ls="--", lw=1)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("NEES")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    paths.append(folder / "nees.png")
    fig.savefig(paths[1], dpi=110)
    plt.close(fig)
    return paths


def run_estimate(
    design: str = "r1",
    suite: str = "consumer",
    parameters=DEFAULT_PARAMETERS,
    duration_s: float = 60.0,
    seed: int = 0,
    monte_carlo: int = 0,
    out: Path = Path("runs"),
    *,
    initial_error: float = 0.5,
    truth_noise: str = "matched",
    rate_hz: float = 250.0,
    log_rate_hz: float = 10.0,
    progress=print,
) -> Path:
    """Run the estimation job and write its run folder (module docstring); returns the folder.

    ``design``: shipped name or TOML path; ``suite``: sensor suite name or TOML path;
    ``parameters``: names of :data:`mauv.estimation.parameters.PARAMETERS`; ``duration_s``
    of excitation; ``seed`` for the sensor noise (and the batch); ``monte_carlo`` = number of
    batch members for the NEES consistency check (0: none; ≥ 50 recommended); ``initial_error``:
    Φ̂₀ = Φ(1 + initial_error) in the single run; ``truth_noise``: ``"matched"`` (the truth carries
    the filter's process noise) or ``"none"`` (:func:`mauv.estimation.online.build_setup`). A filter fault (covariance check) is recorded
    in summary.json with its time and state and re-raised as
    :class:`~mauv.sim.runner.SimulationDiverged` after the folder is written.
    """
    from mauv.core.config import enable_compilation_cache
    from mauv.estimation.online import NIS_LABELS, build_setup, run_batch, run_single
    from mauv.sensors.suite import load_suite
    from mauv.vehicle.design import build_params, load_design

    enable_compilation_cache()
    names = check_parameter_names(parameters)
    if not duration_s > 0:
        raise ValueError(f"duration_s must be positive, got {duration_s!r}")
    if not -1.0 < initial_error <= 5.0:
        raise ValueError(f"initial_error must be in (-1, 5] (the start is Φ·(1 + initial_error); -1 or below flips or zeroes it), got {initial_error!r}")
    if monte_carlo < 0 or monte_carlo == 1:
        raise ValueError(f"monte_carlo must be 0 (none) or at least 2 runs, got {monte_carlo!r}")
    vp = build_params(load_design(design))
    sensor_suite = load_suite(suite)
    if truth_noise not in ("matched", "none"):
        raise ValueError(f"truth_noise must be 'matched' or 'none', got {truth_noise!r}")
    setup = build_setup(vp, sensor_suite, names, duration_s=duration_s, rate_hz=rate_hz, initial_error=initial_error,
                        disturbance=truth_noise)
    folder = new_run_folder(Path(out), f"estimate-{Path(str(design)).stem}")

    progress(f"single run: {duration_s:g} s, parameters {', '.join(names)} (compiling, then running)")
    t0 = time.perf_counter()
    failure = None
    try:
        result = run_single(setup, duration_s, seed=seed, log_rate_hz=log_rate_hz)
    except SimulationDiverged as exc:
        failure = exc
        result = exc.result
    wall_single = time.perf_counter() - t0

    summary: dict = {
        "mauv_version": __version__, "command": "estimate", "design": str(design), "suite": str(suite),
        "suite_source": sensor_suite.source, "parameters": list(names), "duration_s": duration_s, "seed": seed,
        "estimator_rate_hz": rate_hz, "initial_error": initial_error, "truth_noise": truth_noise, "excitation": "mauv.estimation.excitation",
        "status": "diverged" if failure else "ok", "failure": str(failure) if failure else None,
        "wall_time_single_s": wall_single,
    }
    write_parquet(result, folder / "log.parquet", metadata={"command": "estimate", "design": str(design)})
    _write_table(_parameter_table(result, setup), folder / "parameters.parquet", {"units": {n: PARAMETERS[n][2] for n in names}})
    if len(result.time):
        est = result.signals["estimator.params"][-1]
        std = result.signals["estimator.params_std"][-1]
        p_all = result.signals["estimator.covariance"][-1]
        k = len(names)
        p_phi = p_all[-k:, -k:]
        initial = np.asarray(setup.params["estimator"].x0)[-k:]
        table = {}
        for j, name in enumerate(names):
            truth = float(setup.phi_true[j])
            err = float(est[j] - truth)
            table[name] = {
                "unit": PARAMETERS[name][2], "truth": truth, "initial": float(initial[j]),
                "final": float(est[j]), "final_std": float(std[j]), "prior_std": float(setup.phi_std[j]),
                "error": err, "relative_error": err / truth if truth != 0 else None,
                "within_3sigma": bool(abs(err) <= 3 * std[j]),
            }
        summary["estimates"] = table
        summary["identifiability"] = identifiability(names, p_phi, setup.phi_std)
        nees = result.signals["monitor.nees"]
        keep = result.time >= NEES_TRANSIENT_S
        dof = len(setup.filt.truth_indices)
        lo, hi = chi2.ppf([0.025, 0.975], dof)
        summary["nees_single_run"] = {
            "dof": dof, "mean": float(nees[keep].mean()) if keep.any() else None,
            "fraction_inside_95": float(((nees[keep] >= lo) & (nees[keep] <= hi)).mean()) if keep.any() else None,
            "components": "position (3), attitude error (3), body velocity (6), rotor speeds (n), parameters (k)",
        }
        summary["nis_mean"] = dict(zip(NIS_LABELS, result.signals["estimator.nis_mean"][-1].tolist()))

    batch_series = None
    batch_stats = None
    if monte_carlo and failure is None:
        progress(f"Monte-Carlo batch: {monte_carlo} runs × {duration_s:g} s (vmapped)")
        t0 = time.perf_counter()
        batch = run_batch(setup, duration_s, monte_carlo, seed=seed + 1, log_rate_hz=log_rate_hz)
        wall_batch = time.perf_counter() - t0
        ok = ~batch.status.failed
        members = int(ok.sum())
        k = len(names)
        full = batch.signals["monitor.nees"][ok].mean(0)
        par = batch.signals["monitor.nees_params"][ok].mean(0)
        dof_full = len(setup.filt.truth_indices)
        batch_stats = nees_statistics(batch.time, full, dof_full, members)
        summary["monte_carlo"] = {
            "runs": monte_carlo, "healthy_runs": members, "wall_time_s": wall_batch,
            "failures": [batch.member(i).failure_message() for i in np.flatnonzero(~ok)[:5]],
            "nees": batch_stats,
            "nees_parameters_only": nees_statistics(batch.time, par, k, members),
            "final_relative_error": {
                name: {
                    "mean": float(np.mean(batch.signals["estimator.params"][ok, -1, j] / setup.phi_true[j] - 1.0)),
                    "rms": float(np.sqrt(np.mean((batch.signals["estimator.params"][ok, -1, j] / setup.phi_true[j] - 1.0) ** 2))),
                }
                for j, name in enumerate(names) if setup.phi_true[j] != 0
            },
        }
        lo, hi = batch_stats["lower_95"], batch_stats["upper_95"]
        _write_table(
            {"time": batch.time, "nees_average": full, "nees_parameters_average": par,
             "lower_95": np.full_like(full, lo), "upper_95": np.full_like(full, hi)},
            folder / "nees.parquet", {"members": members, "dof": dof_full},
        )
        batch_series = (batch.time, full)
    figures = _figures(folder / "figures", result, setup, batch_stats, batch_series) if len(result.time) > 1 else []
    summary["figures"] = [str(p.relative_to(folder)) for p in figures]
    write_summary_json(folder / "summary.json", summary)
    if failure is not None:
        raise failure
    return folder
