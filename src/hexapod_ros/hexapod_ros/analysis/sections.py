"""What a study hands to the report: numbers, paper comparisons, tables and figure recipes.

Kept free of matplotlib: a FigureSpec's `draw(fig)` receives a matplotlib Figure made by the
report, so the studies stay importable (and testable) without a plotting backend.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any


@dataclass
class Comparison:
    """One line of "the paper says X, this project gets Y"."""

    quantity: str
    paper: str
    project: str
    note: str = ""


@dataclass
class Table:
    title: str
    header: list[str]
    rows: list[list[str]]


@dataclass
class FigureSpec:
    """A PNG of the report: file stem, caption, size [inch], and the function that draws it."""

    name: str
    caption: str
    draw: Callable[[Any], None]
    size: tuple[float, float] = (9.0, 5.5)


@dataclass
class Section:
    key: str
    title: str
    paper_reference: str
    text: str
    numbers: dict
    comparisons: list[Comparison] = field(default_factory=list)
    tables: list[Table] = field(default_factory=list)
    figures: list[FigureSpec] = field(default_factory=list)


def public(numbers: dict) -> dict:
    """Drop the private entries (keys starting with '_': arrays kept for the figures)."""
    out = {}
    for key, value in numbers.items():
        if key.startswith("_"):
            continue
        out[key] = public(value) if isinstance(value, dict) else value
    return out


def fmt(value: float, digits: int = 4) -> str:
    """Compact number for tables: exact zero as '0', else `digits` significant digits."""
    if value == 0:
        return "0"
    return f"{value:.{digits}g}"
