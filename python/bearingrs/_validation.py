"""Conversion of user input to the exact arrays the Rust core takes, with clear errors."""

from __future__ import annotations

import numbers

import numpy as np

from ._core import FormationError, ParameterError


def as_positions(positions, what: str = "positions") -> np.ndarray:
    """(n, d) C-contiguous float64 copy-if-needed of array-like `positions`."""
    try:
        arr = np.asarray(positions)
    except ValueError as exc:  # ragged nested lists
        raise FormationError(f"{what} must be a rectangular (n, d) array of numbers: {exc}") from None
    if arr.dtype == object:
        try:
            arr = arr.astype(float)
        except (TypeError, ValueError):
            raise FormationError(f"{what} must be a rectangular (n, d) array of numbers") from None
    if arr.dtype.kind == "c":
        raise FormationError(f"{what} must be real, got complex dtype {arr.dtype}")
    if arr.dtype.kind not in "biuf":
        raise FormationError(f"{what} must be numeric, got dtype {arr.dtype}")
    if arr.ndim != 2:
        raise FormationError(f"{what} must be a 2-D (n, d) array, got shape {arr.shape}")
    return np.ascontiguousarray(arr, dtype=np.float64)


def as_edges(edges) -> np.ndarray:
    """(m, 2) C-contiguous int64 array of 0-based agent indices."""
    try:
        arr = np.asarray(edges)
    except ValueError as exc:
        raise FormationError(f"edges must be a rectangular (m, 2) array of integers: {exc}") from None
    if arr.size == 0:
        return np.zeros((0, 2), dtype=np.int64)
    if arr.dtype == object:
        if not all(isinstance(v, numbers.Integral) for v in arr.ravel()):
            raise FormationError("edges must contain integers (0-based agent indices)")
        arr = arr.astype(np.int64)
    if arr.dtype.kind not in "iu":
        raise FormationError(f"edges must be integers (0-based agent indices), got dtype {arr.dtype}")
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise FormationError(f"edges must have shape (m, 2), got shape {arr.shape}")
    if arr.dtype.kind == "u" and arr.size and arr.max() > np.iinfo(np.int64).max:
        raise FormationError(f"edge index {arr.max()} is out of range")
    return np.ascontiguousarray(arr, dtype=np.int64)


def as_rtol(rtol) -> float | None:
    if rtol is None:
        return None
    value = float(rtol)
    if not (0.0 < value < 1.0):
        raise ParameterError(f"rtol must be in (0, 1), got {rtol!r}")
    return value
