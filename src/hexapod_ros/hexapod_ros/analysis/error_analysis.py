"""Section 5: error analysis (paper section 3.6, Fig. 10). Monte Carlo of the exact forward
kinematics with every actuator error uniform in +-a (a = 5 µm), against first-order propagation
through the Jacobian; and the same for the 2 µm step quantisation at random poses of the box.

First order: dx = J^-1 dq, so Cov(x) = J^-1 Cov(q) J^-T with Cov(q) = (a^2/3) I for independent
uniform errors in +-a, and (s^2/12) I for rounding to steps of s (uniform in +-s/2). Over a set of
poses the pooled covariance is the mean of the per-pose covariances (the errors are zero-mean).
The Monte Carlo sigma carries a sampling error; its standard error is estimated from the sample
kurtosis k: SE(sigma) = sigma sqrt((k - 1) / (4 N)).
"""
from __future__ import annotations

import numpy as np

from hexapod_ros.analysis.common import POSE_AXES, pose_box, random_poses
from hexapod_ros.analysis.sections import Comparison, FigureSpec, Section, Table, fmt
from hexapod_ros.analysis.settings import ErrorSettings, InverseSettings
from hexapod_ros.kinematics import Hexapod

SPOT_PAIRS = ((0, 1), (3, 4), (2, 5), (0, 5))


def first_order_sigma(hexapod: Hexapod, poses: np.ndarray, actuator_variance: float) -> tuple[np.ndarray, np.ndarray]:
    """(N,6) poses, variance of each (independent) actuator error [m^2] -> (6,) sigma [m, rad]
    and (6,6) covariance of the pose error, pooled over the poses."""
    inv = np.linalg.inv(hexapod.jacobian(poses))
    cov = actuator_variance * np.einsum("nij,nkj->ik", inv, inv) / poses.shape[0]
    return np.sqrt(np.diag(cov)), cov


def sample_statistics(errors: np.ndarray) -> dict:
    """(N,6) pose errors -> sigma, its standard error, mean, peak, correlation."""
    n = errors.shape[0]
    centred = errors - errors.mean(axis=0)
    m2 = (centred**2).mean(axis=0)
    m4 = (centred**4).mean(axis=0)
    sigma = np.sqrt(m2 * n / (n - 1))
    kurtosis = m4 / m2**2
    return {
        "sigma": sigma,
        "sigma_standard_error": sigma * np.sqrt((kurtosis - 1) / (4 * n)),
        "mean": errors.mean(axis=0),
        "peak": np.abs(errors).max(axis=0),
        "correlation": np.corrcoef(errors.T),
    }


def _compare(stats: dict, predicted: np.ndarray) -> dict:
    z = (stats["sigma"] - predicted) / stats["sigma_standard_error"]
    return {
        "sigma_monte_carlo": {POSE_AXES[k]: float(stats["sigma"][k]) for k in range(6)},
        "sigma_standard_error": {POSE_AXES[k]: float(stats["sigma_standard_error"][k]) for k in range(6)},
        "sigma_first_order": {POSE_AXES[k]: float(predicted[k]) for k in range(6)},
        "ratio_monte_carlo_to_first_order": {POSE_AXES[k]: float(stats["sigma"][k] / predicted[k]) for k in range(6)},
        "z_score": {POSE_AXES[k]: float(z[k]) for k in range(6)},
        "peak": {POSE_AXES[k]: float(stats["peak"][k]) for k in range(6)},
        "mean": {POSE_AXES[k]: float(stats["mean"][k]) for k in range(6)},
        "correlation": stats["correlation"].tolist(),
    }


def actuator_error_study(hexapod: Hexapod, half_width: float, samples: int, rng: np.random.Generator) -> tuple[dict, np.ndarray]:
    """Monte Carlo at home: q = q0 + U(-a, a)^6 -> exact forward -> pose errors (N,6) [m, rad]."""
    q = hexapod.home_lengths + rng.uniform(-half_width, half_width, size=(samples, 6))
    sol = hexapod.forward_solve(q)
    errors = sol.poses - hexapod.home_pose
    predicted, _ = first_order_sigma(hexapod, hexapod.home_pose[None, :], half_width**2 / 3)
    out = _compare(sample_statistics(errors), predicted)
    out["samples"] = samples
    out["solved_fraction"] = float(sol.ok.mean())
    # the worst case of the linear model, every actuator at +-a with the adverse sign
    inv = np.linalg.inv(hexapod.jacobian(hexapod.home_pose))
    out["worst_case_first_order"] = {POSE_AXES[k]: float(half_width * np.abs(inv[k]).sum()) for k in range(6)}
    return out, errors


def quantisation_study(hexapod: Hexapod, inverse_settings: InverseSettings, samples: int,
                       rng: np.random.Generator) -> tuple[dict, np.ndarray]:
    """Random target poses of the paper's box, lengths rounded to whole steps, forward -> errors."""
    target = random_poses(hexapod, pose_box(inverse_settings), samples, rng)
    rounded = hexapod.from_steps(hexapod.to_steps(hexapod.inverse(target)))
    sol = hexapod.forward_solve(rounded, guess=target)
    errors = sol.poses - target
    predicted, _ = first_order_sigma(hexapod, target, hexapod.step**2 / 12)
    out = _compare(sample_statistics(errors), predicted)
    out["samples"] = samples
    out["step_m"] = hexapod.step
    out["solved_fraction"] = float(sol.ok.mean())
    return out, errors


def run(hexapod: Hexapod, settings: ErrorSettings, inverse_settings: InverseSettings, rng: np.random.Generator) -> dict:
    actuator, errors = actuator_error_study(hexapod, settings.actuator_error, settings.samples, rng)
    quant, q_errors = quantisation_study(hexapod, inverse_settings, settings.quantisation_samples, rng)
    pick = rng.choice(errors.shape[0], size=min(settings.spot_points, errors.shape[0]), replace=False)
    return {
        "actuator_error_half_width_m": settings.actuator_error,
        "actuator_error": actuator,
        "quantisation": quant,
        "_spots": errors[pick],
        "_quant_spots": q_errors[pick[pick < q_errors.shape[0]]],
    }


def _draw_spots(fig, spots: np.ndarray, title: str) -> None:
    axes = fig.subplots(1, len(SPOT_PAIRS))
    for ax, (i, j) in zip(axes, SPOT_PAIRS):
        ax.plot(spots[:, i] * 1e6, spots[:, j] * 1e6, ".", ms=1.0, alpha=0.5)
        ax.set_xlabel(f"{POSE_AXES[i]} [{'µm' if i < 3 else 'µrad'}]", fontsize=8)
        ax.set_ylabel(f"{POSE_AXES[j]} [{'µm' if j < 3 else 'µrad'}]", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()


def _rows(study: dict) -> list[list[str]]:
    return [[a, fmt(study["sigma_monte_carlo"][a] * 1e6, 4), fmt(study["sigma_standard_error"][a] * 1e6, 2),
             fmt(study["sigma_first_order"][a] * 1e6, 4), f"{study['ratio_monte_carlo_to_first_order'][a]:.4f}",
             f"{study['z_score'][a]:+.2f}", fmt(study["peak"][a] * 1e6, 4)] for a in POSE_AXES]


def section(result: dict) -> Section:
    act, quant = result["actuator_error"], result["quantisation"]
    header = ["DOF", "σ Monte Carlo [µm, µrad]", "± standard error", "σ first order", "ratio", "z", "peak |error|"]
    worst_z = max(abs(v) for v in list(act["z_score"].values()) + list(quant["z_score"].values()))
    comparisons = [
        Comparison("actuator error model", "uniform in [−5, 5] µm, Monte Carlo",
                   f"uniform in ±{result['actuator_error_half_width_m'] * 1e6:g} µm, {act['samples']} samples, exact forward"),
        Comparison("distribution (Fig. 10)", "symmetric in translations and rotations",
                   "means " + ", ".join(f"{a} {act['mean'][a] * 1e6:+.2g}" for a in POSE_AXES) + " (µm, µrad)"),
        Comparison("σ per DOF", "not tabulated (spot diagrams only)",
                   ", ".join(f"{a} {act['sigma_monte_carlo'][a] * 1e6:.3g}" for a in POSE_AXES) + " (µm, µrad)"),
        Comparison("Monte Carlo vs first-order Jacobian propagation", "—",
                   f"largest |z-score| = {worst_z:.2f} (σ difference in standard errors) over both studies"),
        Comparison("2 µm step quantisation (prototype resolution, section 2)", "—",
                   ", ".join(f"{a} {quant['sigma_monte_carlo'][a] * 1e6:.3g}" for a in POSE_AXES) + " (µm, µrad)"),
    ]
    return Section(
        key="error",
        title="5. Error analysis: Monte Carlo against first-order propagation",
        paper_reference="paper section 3.6, Fig. 10",
        text=("Actuator errors are drawn independently, uniform in ±a, at home, and passed through the exact forward "
              "kinematics. The quantisation study draws random target poses of the paper's box, rounds their lengths "
              "to whole steps and solves them forward. Both are compared with first-order propagation through the "
              "Jacobian; z is (σ_MC − σ_first order) / standard error."),
        numbers=result,
        comparisons=comparisons,
        tables=[Table(f"Actuator errors uniform in ±{result['actuator_error_half_width_m'] * 1e6:g} µm at home, "
                      f"{act['samples']} samples", header, _rows(act)),
                Table(f"Step quantisation ({quant['step_m'] * 1e6:g} µm steps) at {quant['samples']} random poses of the box",
                      header, _rows(quant))],
        figures=[FigureSpec("error_spots", "Spot diagrams between DOF pairs, actuator errors ±5 µm (paper Fig. 10).",
                            lambda fig: _draw_spots(fig, result["_spots"], "actuator errors uniform in ±a, at home"), (13, 3.6)),
                 FigureSpec("quantisation_spots", "Spot diagrams of the 2 µm step quantisation over the box.",
                            lambda fig: _draw_spots(fig, result["_quant_spots"], "step quantisation over the box"), (13, 3.6))],
    )
