"""Exceptions of the core; each message names the problem so that a log line is enough."""
from __future__ import annotations

from collections.abc import Sequence


class HexapodError(ValueError):
    """Base class of the core's errors (a ValueError: they are all about bad values)."""


class InputError(HexapodError):
    """An argument has the wrong shape, is not finite, or is out of its domain."""


class ForwardKinematicsError(HexapodError):
    """Forward kinematics failed for some configurations: not converged, singular or unreachable.

    `indices` are the failing rows of the batch, `reasons` one text per failing row.
    """

    def __init__(self, indices: Sequence[int], reasons: Sequence[str]):
        self.indices = list(indices)
        self.reasons = list(reasons)
        shown = "; ".join(f"[{i}] {r}" for i, r in zip(self.indices[:5], self.reasons[:5]))
        more = f" (and {len(self.indices) - 5} more)" if len(self.indices) > 5 else ""
        super().__init__(f"forward kinematics failed for {len(self.indices)} configuration(s): {shown}{more}")
