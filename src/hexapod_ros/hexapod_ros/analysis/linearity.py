"""Section 4: linearity (paper section 3.5, Fig. 9). Each single actuator is scanned over its
stroke (0..11 mm from home) with the other five at home; the exact forward kinematics gives the
six platform displacements and their deviation from linearity.

Deviation from linearity of an output is its largest distance from the straight line through
the scan's end points (the end-point line of instrument linearity). It is given absolutely and
relative to (a) the output's own span and (b) the scan's dominant motion of the same kind
(largest translation span for x, y, z; largest rotation span for roll, pitch, yaw), because a
small coupled output that is purely quadratic is 25 % non-linear relative to itself.
"""
from __future__ import annotations

import math

import numpy as np

from hexapod_ros.analysis.common import ACTUATOR_NAMES, POSE_AXES
from hexapod_ros.analysis.sections import Comparison, FigureSpec, Section, Table, fmt
from hexapod_ros.analysis.settings import LinearitySettings
from hexapod_ros.kinematics import Hexapod

ARCMIN = math.pi / (180 * 60)  # [rad]
PAPER = {"translation_nonlinearity": "~2.5 %", "rotation_xy_nonlinearity": "~1e-4", "rz_for_11mm": "< 1 arcmin"}


def endpoint_deviation(stroke: np.ndarray, output: np.ndarray) -> np.ndarray:
    """(S,) stroke, (S, K) outputs -> (K,) largest |output - end-point line| (same unit as output)."""
    slope = (output[-1] - output[0]) / (stroke[-1] - stroke[0])
    line = output[0] + (stroke - stroke[0])[:, None] * slope
    return np.abs(output - line).max(axis=0)


def run(hexapod: Hexapod, settings: LinearitySettings) -> dict:
    stroke = np.linspace(settings.stroke[0], settings.stroke[1], settings.samples)
    q = np.broadcast_to(hexapod.home_lengths, (6, stroke.size, 6)).copy()
    for a in range(6):
        q[a, :, a] += stroke
    poses = hexapod.forward(q.reshape(-1, 6)).reshape(6, stroke.size, 6) - hexapod.home_pose
    per_actuator = {}
    worst_translation = worst_rotation = 0.0
    worst_translation_self = 0.0
    for a in range(6):
        out = poses[a]
        dev = endpoint_deviation(stroke, out)
        span = np.ptp(out, axis=0)
        dominant_t, dominant_r = span[:3].max(), span[3:].max()
        rel_dominant = np.concatenate([dev[:3] / dominant_t, dev[3:] / dominant_r])
        with np.errstate(divide="ignore", invalid="ignore"):
            rel_self = np.where(span > 0, dev / np.where(span > 0, span, 1.0), 0.0)
        worst_translation = max(worst_translation, float(rel_dominant[:3].max()))
        worst_translation_self = max(worst_translation_self, float(rel_self[:3].max()))
        if a < 3:
            worst_rotation = max(worst_rotation, float(rel_dominant[3:5].max()))
        per_actuator[ACTUATOR_NAMES[a]] = {
            "span": {POSE_AXES[k]: float(span[k]) for k in range(6)},
            "deviation": {POSE_AXES[k]: float(dev[k]) for k in range(6)},
            "relative_to_own_span": {POSE_AXES[k]: float(rel_self[k]) for k in range(6)},
            "relative_to_dominant": {POSE_AXES[k]: float(rel_dominant[k]) for k in range(6)},
            "end_displacement": {POSE_AXES[k]: float(out[-1, k]) for k in range(6)},
        }
    rz_vertical = max(abs(per_actuator[n]["end_displacement"]["yaw"]) for n in ACTUATOR_NAMES[:3])
    return {
        "stroke": [float(stroke[0]), float(stroke[-1])],
        "per_actuator": per_actuator,
        "translation_nonlinearity_relative_to_dominant_max": worst_translation,
        "translation_nonlinearity_relative_to_own_span_max": worst_translation_self,
        "rotation_xy_nonlinearity_vertical_actuators_max": worst_rotation,
        "rz_induced_by_vertical_actuator_rad": rz_vertical,
        "rz_induced_by_vertical_actuator_arcmin": rz_vertical / ARCMIN,
        "paper": PAPER,
        "_stroke": stroke,
        "_poses": poses,
    }


def _draw(fig, result: dict, actuator: int) -> None:
    stroke, out = result["_stroke"], result["_poses"][actuator]
    ax1, ax2 = fig.subplots(1, 2)
    slope = (out[-1] - out[0]) / (stroke[-1] - stroke[0])
    dev = out - (out[0] + (stroke - stroke[0])[:, None] * slope)
    for k in range(6):
        ax1.plot(stroke * 1e3, out[:, k] * 1e3, label=f"{POSE_AXES[k]} [{'mm' if k < 3 else 'mrad'}]",
                 ls="-" if k < 3 else "--")
        ax2.plot(stroke * 1e3, dev[:, k] * 1e6, label=f"{POSE_AXES[k]} [{'µm' if k < 3 else 'µrad'}]",
                 ls="-" if k < 3 else "--")
    ax1.set_title(f"platform motion, {ACTUATOR_NAMES[actuator]} alone", fontsize=9)
    ax2.set_title("deviation from the end-point line", fontsize=9)
    for ax in (ax1, ax2):
        ax.set_xlabel(f"{ACTUATOR_NAMES[actuator]} displacement [mm]", fontsize=8)
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=7)
    fig.tight_layout()


def section(result: dict) -> Section:
    rows = []
    for name in ACTUATOR_NAMES:
        pa = result["per_actuator"][name]
        rows.append([name] + [f"{fmt(pa['span'][k] * 1e3, 3)} / {fmt(pa['deviation'][k] * 1e6, 3)} / "
                              f"{pa['relative_to_dominant'][k] * 100:.2g} %" for k in POSE_AXES])
    comparisons = [
        Comparison("largest translation non-linearity", PAPER["translation_nonlinearity"],
                   f"{result['translation_nonlinearity_relative_to_dominant_max'] * 100:.2g} % of the dominant translation; "
                   f"{result['translation_nonlinearity_relative_to_own_span_max'] * 100:.2g} % of the coupled output's own span",
                   "the paper does not define its reference; both are given"),
        Comparison("rotation non-linearity about x, y (vertical actuators)", PAPER["rotation_xy_nonlinearity"],
                   f"{result['rotation_xy_nonlinearity_vertical_actuators_max']:.2g} (relative to the dominant rotation)"),
        Comparison("Rz induced by an 11 mm vertical stroke", PAPER["rz_for_11mm"],
                   f"{result['rz_induced_by_vertical_actuator_arcmin']:.3g} arcmin",
                   "depends on the unpublished arm geometry (config/hexapod.yaml)"),
    ]
    return Section(
        key="linearity",
        title="4. Linearity of single-actuator motion",
        paper_reference="paper section 3.5, Fig. 9",
        text=("Each actuator alone is driven over "
              f"{result['stroke'][0] * 1e3:.0f}…{result['stroke'][1] * 1e3:.0f} mm from home; the exact forward kinematics "
              "gives the six platform displacements. Deviation from linearity is measured from the end-point line."),
        numbers=result,
        comparisons=comparisons,
        tables=[Table("Per scan: span [mm or mrad] / largest deviation from the end-point line [µm or µrad] / "
                      "deviation relative to the dominant motion of its kind",
                      ["actuator"] + list(POSE_AXES), rows)],
        figures=[
            FigureSpec("linearity_v1", "A vertical actuator alone (paper Fig. 9).", lambda fig: _draw(fig, result, 0), (11, 4.2)),
            FigureSpec("linearity_h1", "A horizontal actuator alone.", lambda fig: _draw(fig, result, 3), (11, 4.2)),
        ],
    )
