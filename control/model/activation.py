"""Bell-shaped (raised-cosine) activation functions, continuous and C1 (TPIK.md).

``increasing(x; x_min, x_max)`` is 0 for x <= x_min, 1 for x >= x_max and
``0.5 (1 - cos(pi (x - x_min) / (x_max - x_min)))`` between; ``decreasing`` is 1 minus it.
Both accept scalars or arrays (element-wise); arrays may carry per-element thresholds.
"""

from __future__ import annotations

import math
from typing import overload

import numpy as np

from youbot_hil.common.errors import ControlError
from youbot_hil.control.model.levels import FloatArray

ArrayLike = float | FloatArray


def _check(x_min: ArrayLike, x_max: ArrayLike) -> None:
    if np.any(np.asarray(x_max) <= np.asarray(x_min)):
        raise ControlError(f"activation band needs x_min < x_max, got {x_min} .. {x_max}")


def _inc(x: ArrayLike, x_min: ArrayLike, x_max: ArrayLike) -> FloatArray:
    _check(x_min, x_max)
    s = np.clip((np.asarray(x, dtype=float) - x_min) / (np.asarray(x_max) - x_min), 0.0, 1.0)
    out: FloatArray = 0.5 * (1.0 - np.cos(np.pi * s))
    return out


def _ret(a: FloatArray) -> ArrayLike:
    return float(a) if a.ndim == 0 else a


@overload
def increasing(x: float, x_min: float, x_max: float) -> float: ...
@overload
def increasing(x: FloatArray, x_min: ArrayLike, x_max: ArrayLike) -> FloatArray: ...
def increasing(x: ArrayLike, x_min: ArrayLike, x_max: ArrayLike) -> ArrayLike:
    """Raised cosine from 0 (x <= x_min) to 1 (x >= x_max)."""
    return _ret(_inc(x, x_min, x_max))


@overload
def decreasing(x: float, x_min: float, x_max: float) -> float: ...
@overload
def decreasing(x: FloatArray, x_min: ArrayLike, x_max: ArrayLike) -> FloatArray: ...
def decreasing(x: ArrayLike, x_min: ArrayLike, x_max: ArrayLike) -> ArrayLike:
    """Raised cosine from 1 (x <= x_min) to 0 (x >= x_max)."""
    return _ret(1.0 - _inc(x, x_min, x_max))


def bell_into(x: FloatArray, start: FloatArray, inv_width: FloatArray, out: FloatArray) -> None:
    """Hot-path raised cosine without argument checks, written into ``out``.

    ``out = 0.5 (1 - cos(pi clip((x - start) * inv_width, 0, 1)))``. For
    ``increasing(x; x_min, x_max)`` pass ``start = x_min, inv_width = 1 / (x_max - x_min)``;
    for ``decreasing(x; x_min, x_max)`` pass ``start = x_max,
    inv_width = -1 / (x_max - x_min)``. Callers validate the band once, at construction.
    """
    np.subtract(x, start, out=out)
    np.multiply(out, inv_width, out=out)
    np.minimum(out, 1.0, out=out)
    np.maximum(out, 0.0, out=out)
    np.multiply(out, np.pi, out=out)
    np.cos(out, out=out)
    np.subtract(1.0, out, out=out)
    np.multiply(out, 0.5, out=out)


def bell(s: float) -> float:
    """Scalar hot-path raised cosine of a normalized coordinate: 0 for s <= 0, 1 for s >= 1."""
    return 0.5 * (1.0 - math.cos(math.pi * min(max(s, 0.0), 1.0)))
