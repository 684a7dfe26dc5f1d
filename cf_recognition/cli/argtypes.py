"""argparse types that refuse impossible values at parse time (one usage line, exit 2),
before any work: ``--seed -1``, ``--reg-covar inf``, ``--max-duration-s nan``."""
from __future__ import annotations

import argparse
import math


def nonnegative_int(text: str) -> int:
    """A whole number >= 0 (numpy's seeds are unsigned)."""
    try:
        value = int(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f'expected a whole number >= 0, got {text!r}') from err
    if value < 0:
        raise argparse.ArgumentTypeError(f'expected a whole number >= 0, got {value}')
    return value


def _finite(text: str) -> float:
    try:
        value = float(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f'expected a number, got {text!r}') from err
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f'expected a finite number, got {text!r}')
    return value


def positive_float(text: str) -> float:
    """A finite number > 0."""
    value = _finite(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f'expected a number > 0, got {text!r}')
    return value


def nonnegative_float(text: str) -> float:
    """A finite number >= 0."""
    value = _finite(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f'expected a number >= 0, got {text!r}')
    return value
