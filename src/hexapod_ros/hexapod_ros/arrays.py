"""Input checking for the core's vectorised functions: shapes and finiteness, with clear errors."""
from __future__ import annotations

import numpy as np

from hexapod_ros.errors import InputError


def as_batch(values, width: int, what: str) -> tuple[np.ndarray, bool]:
    """Return (N, width) float array and whether the input was a single (width,) vector.

    Raises InputError naming `what` for a wrong shape, a non-numeric value, NaN or infinity.
    """
    try:
        arr = np.asarray(values, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{what}: not numeric ({exc})") from exc
    single = arr.ndim == 1
    if single:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != width:
        raise InputError(f"{what}: expected shape ({width},) or (N, {width}), got {np.shape(values)}")
    if not np.isfinite(arr).all():
        bad = np.argwhere(~np.isfinite(arr))[0]
        where = f"row {bad[0]}, " if not single else ""
        raise InputError(f"{what}: non-finite value {arr[bad[0], bad[1]]!r} at {where}index {bad[1]}")
    return arr, single


def unbatch(arr: np.ndarray, single: bool) -> np.ndarray:
    """Undo `as_batch`'s leading axis for a single input."""
    return arr[0] if single else arr
