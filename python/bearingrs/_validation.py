"""Conversion of user input to the exact arrays the Rust core takes, with clear errors.

Every public entry point that takes positions, a configuration or an edge list goes through
`as_positions` / `as_edges` (the Rust core then checks values: finiteness, ranges, duplicates).
The rules enforced here, on top of "a rectangular array of numbers":

- booleans are not numbers: a bool array, or a Python / numpy bool inside a list or an object
  array (JSON ``[[true, 2]]``), is refused (numpy would silently read True as 1);
- ``None`` is not a number (numpy would read it as NaN in an object array);
- a masked array (`numpy.ma`) is refused: the mask has no meaning for a formation;
- integers beyond the float range (coordinates) or the int64 range (edge indices) raise
  `FormationError`, not `OverflowError`;
- an empty edge list is ``[]`` or an array of shape (0, 2): shapes (3, 0), (0, 3) or ``[[]]``
  are refused (they are not a list of pairs).

>>> from bearingrs._validation import as_edges
>>> as_edges([]).shape
(0, 2)
>>> try:
...     as_edges([[True, 2]])
... except Exception as e:
...     print(type(e).__name__, e)
FormationError edges[0][0] is a boolean (True): edges must be integers (0-based agent indices)
"""

from __future__ import annotations

import numbers

import numpy as np

from ._core import FormationError, ParameterError

_INT64_MIN, _INT64_MAX = -(2**63), 2**63 - 1


def _reject_masked(arr, what: str) -> None:
    if isinstance(arr, np.ma.MaskedArray):
        raise FormationError(
            f"{what} is a masked array: bearingrs does not interpret masks; pass "
            f"np.ma.filled(...) or drop the masked rows explicitly"
        )


def _bad_leaf(v, what: str, where: str, kind: str) -> str | None:
    """Why the scalar `v` at `where` is not acceptable (None when it is)."""
    if isinstance(v, (bool, np.bool_)):
        return f"{what}{where} is a boolean ({v!r}): {what} must be {kind}"
    if v is None:
        return f"{what}{where} is None (not a number): {what} must be {kind}"
    return None


def _scan(obj, what: str, kind: str, int_range: tuple[float, float] | None, int_label: str) -> None:
    """Checks the leaves of a nested list / tuple (or object array) of depth <= 2: no bools, no
    None, Python ints within `int_range`. Other leaves are left to numpy's conversion."""
    if isinstance(obj, np.ndarray):
        if obj.dtype != object:
            return
        it = np.ndindex(obj.shape) if obj.ndim else [()]
        for idx in it:
            v = obj[idx]
            _check_leaf(v, what, "".join(f"[{i}]" for i in idx), kind, int_range, int_label)
        return
    if not isinstance(obj, (list, tuple)):
        return
    for i, row in enumerate(obj):
        if isinstance(row, (list, tuple)):
            for j, v in enumerate(row):
                if type(v) is float:
                    continue
                _check_leaf(v, what, f"[{i}][{j}]", kind, int_range, int_label)
        elif isinstance(row, np.ndarray):
            if row.dtype.kind == "b":
                raise FormationError(f"{what}[{i}] is a boolean array: {what} must be {kind}")
            if row.dtype == object:
                for j, v in enumerate(row.ravel()):
                    _check_leaf(v, what, f"[{i}][{j}]", kind, int_range, int_label)
        elif type(row) is not float:
            _check_leaf(row, what, f"[{i}]", kind, int_range, int_label)


def _check_leaf(v, what, where, kind, int_range, int_label) -> None:
    reason = _bad_leaf(v, what, where, kind)
    if reason is not None:
        raise FormationError(reason)
    if int_range is not None and isinstance(v, int) and not (int_range[0] <= v <= int_range[1]):
        # str() of an int over 4300 digits raises ValueError: show big ones by their size
        bits = v.bit_length()
        shown = str(v) if bits <= 100 else f"an integer of about {int(bits * 0.30103) + 1} digits"
        raise FormationError(f"{what}{where} = {shown} is out of range: {int_label}")


def as_positions(positions, what: str = "positions") -> np.ndarray:
    """(n, d) C-contiguous float64 copy-if-needed of array-like `positions`."""
    _reject_masked(positions, what)
    if isinstance(positions, np.ndarray) and positions.dtype.kind == "b":
        raise FormationError(f"{what} must be numbers, got a boolean array")
    _scan(
        positions, what, "real numbers", (-1.7976931348623157e308, 1.7976931348623157e308), "beyond the float64 range"
    )
    try:
        arr = np.asarray(positions)
    except (ValueError, TypeError) as exc:  # ragged nested lists
        raise FormationError(f"{what} must be a rectangular (n, d) array of numbers: {exc}") from None
    except OverflowError:
        raise FormationError(f"{what} has a number beyond the float64 range") from None
    _reject_masked(arr, what)
    if arr.dtype == object:
        try:
            arr = arr.astype(float)
        except OverflowError:
            raise FormationError(f"{what} has a number beyond the float64 range") from None
        except (TypeError, ValueError):
            raise FormationError(f"{what} must be a rectangular (n, d) array of numbers") from None
    if arr.dtype.kind == "b":
        raise FormationError(f"{what} must be numbers, got booleans")
    if arr.dtype.kind == "c":
        raise FormationError(f"{what} must be real, got complex dtype {arr.dtype}")
    if arr.dtype.kind not in "iuf":
        raise FormationError(f"{what} must be numeric, got dtype {arr.dtype}")
    if arr.ndim != 2:
        raise FormationError(f"{what} must be a 2-D (n, d) array, got shape {arr.shape}")
    return np.ascontiguousarray(arr, dtype=np.float64)


def as_edges(edges) -> np.ndarray:
    """(m, 2) C-contiguous int64 array of 0-based agent indices. `[]` and arrays of shape
    (0, 2) mean "no edges"; any other empty shape is refused."""
    _reject_masked(edges, "edges")
    if isinstance(edges, np.ndarray) and edges.dtype.kind == "b":
        raise FormationError("edges must be integers (0-based agent indices), got a boolean array")
    _scan(edges, "edges", "integers (0-based agent indices)", (_INT64_MIN, _INT64_MAX), "agent indices are 0..n-1")
    try:
        arr = np.asarray(edges)
    except (ValueError, TypeError) as exc:
        raise FormationError(f"edges must be a rectangular (m, 2) array of integers: {exc}") from None
    except OverflowError:
        raise FormationError("edges hold an index out of range (agent indices are 0..n-1)") from None
    _reject_masked(arr, "edges")
    if arr.size == 0:
        if arr.shape == (0,) or (arr.ndim == 2 and arr.shape[1] == 2):
            return np.zeros((0, 2), dtype=np.int64)
        raise FormationError(
            f"edges must have shape (m, 2), got the empty shape {arr.shape} (for no edges pass [] or shape (0, 2))"
        )
    if arr.dtype == object:
        leaves = arr.ravel()
        if not all(isinstance(v, numbers.Integral) and not isinstance(v, (bool, np.bool_)) for v in leaves):
            raise FormationError("edges must contain integers (0-based agent indices)")
        try:
            arr = arr.astype(np.int64)
        except OverflowError:
            raise FormationError("edges hold an index out of range (agent indices are 0..n-1)") from None
    if arr.dtype.kind == "b":
        raise FormationError("edges must be integers (0-based agent indices), got booleans")
    if arr.dtype.kind not in "iu":
        raise FormationError(f"edges must be integers (0-based agent indices), got dtype {arr.dtype}")
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise FormationError(f"edges must have shape (m, 2), got shape {arr.shape}")
    if arr.dtype.kind == "u" and arr.size and arr.max() > np.iinfo(np.int64).max:
        raise FormationError(f"edge index {arr.max()} is out of range (agent indices are 0..n-1)")
    return np.ascontiguousarray(arr, dtype=np.int64)


def as_rtol(rtol) -> float | None:
    if rtol is None:
        return None
    if isinstance(rtol, bool) or not isinstance(rtol, numbers.Real):
        raise ParameterError(f"rtol must be a number in (0, 1), got {rtol!r}")
    value = float(rtol)
    if not (0.0 < value < 1.0):
        raise ParameterError(f"rtol must be in (0, 1), got {rtol!r}")
    return value


def as_option_name(value, what: str) -> str:
    """A string option (the core checks the value); `ParameterError` for a non-string."""
    if not isinstance(value, str):
        raise ParameterError(f"{what} must be a string, got {value!r}")
    return value


def as_optional_real(value, what: str) -> float | None:
    """None, or a real number (not a bool) as float; `ParameterError` otherwise (the core checks
    the range)."""
    if value is None:
        return None
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise ParameterError(f"{what} must be a number, got {value!r}")
    try:
        return float(value)
    except (OverflowError, ValueError, TypeError):
        raise ParameterError(f"{what} must be a float64 number, got {value!r}") from None


def as_count(value, what: str, minimum: int = 0, maximum: int = _INT64_MAX) -> int:
    """A Python / numpy integer in minimum..maximum (not a bool) as int; `ParameterError`
    otherwise (an int too large for the core is its error, not `OverflowError`).

    >>> from bearingrs._validation import as_count
    >>> as_count(3, "n")
    3
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
        raise ParameterError(f"{what} must be an integer, got {value!r}")
    value = int(value)
    if value < minimum:
        raise ParameterError(f"{what} must be >= {minimum}, got {value}")
    if value > maximum:
        shown = str(value) if value.bit_length() <= 100 else f"an integer of {value.bit_length()} bits"
        raise ParameterError(f"{what} = {shown} is beyond the largest supported value {maximum}")
    return value
