"""Ruze's antenna tolerance theory applied to panel rigid-motion errors (paper section 5.1).

Aperture efficiency factor of a surface of RMS error sigma at wavelength lambda (Ruze 1966):
eta = exp(-(4 pi sigma / lambda)^2). The paper's Table 1 gives, for each type of panel rigid
motion, the best-fitted Ruze coefficient c: the surface RMS that a panel error of RMS size e
produces is c * e. Rotational errors (tilt/tip, twist) are taken as the displacement they cause
at the panel rim (the coefficient is dimensionless only that way); that reading is this
project's, the paper does not spell it out.
"""
from __future__ import annotations

import math

import numpy as np

#: Paper Table 1: best-fitted Ruze coefficient per panel positioning error.
RUZE_COEFFICIENTS: dict[str, float] = {
    "piston": 0.9890,
    "tilt/tip": 0.4894,
    "radial": 0.0156,
    "azimuth": 0.0143,
    "twist": 0.0007,
}


def efficiency(surface_rms, wavelength: float) -> np.ndarray:
    """Ruze efficiency factor for surface RMS [m] at `wavelength` [m] (dimensionless, 0..1]."""
    return np.exp(-((4 * math.pi * np.asarray(surface_rms, dtype=float) / wavelength) ** 2))


def surface_rms(panel_error, coefficient: float) -> np.ndarray:
    """Surface RMS [m] caused by panel errors of RMS size `panel_error` [m] of one type."""
    return coefficient * np.asarray(panel_error, dtype=float)


def combined_surface_rms(panel_errors: dict[str, float], coefficients: dict[str, float] = RUZE_COEFFICIENTS,
                         tilt_axes: int = 2) -> float:
    """Surface RMS [m] of independent errors of several types (RSS); tilt/tip counts `tilt_axes`
    times, once for tilt and once for tip."""
    total = 0.0
    for name, size in panel_errors.items():
        weight = tilt_axes if name == "tilt/tip" else 1
        total += weight * (coefficients[name] * size) ** 2
    return math.sqrt(total)


def tolerance_for_efficiency(eta: float, wavelength: float, coefficient: float) -> float:
    """Largest panel error [m] of one type keeping the efficiency factor at or above `eta`."""
    if not 0 < eta < 1:
        raise ValueError(f"eta must be in (0, 1), got {eta}")
    return wavelength * math.sqrt(-math.log(eta)) / (4 * math.pi * coefficient)
