"""Reading a `Trajectory.save` file back, with every array checked: a file that is not a
bearingrs trajectory (not a zip, a corrupt member, a missing array, an array of the wrong shape
or type) raises `FormationError` naming the file and the array, never `BadZipFile`, `KeyError`,
`TypeError` or `zlib.error`.

Shapes (k records, n agents in R^d, m edges): `t`, `steps`, `control_norm`, `bearing_error`
(k,) with k >= 1; `positions` (k, n, d) when present; `final_positions`, `target_positions`
(n, d); `edges` (m, 2) integers; `leaders` (l,) integers; `collision` (4,); the scalars `dt`,
`rtol`, `error_bound`, `max_stable_dt`, `atol`, `error_estimate` (reals), `rejected_steps`
(an integer), `undirected` (a bool), `method`, `stop_reason`, `law` (strings).

>>> import os, tempfile, numpy as np
>>> from bearingrs._trajectory_file import read_trajectory_arrays
>>> with tempfile.TemporaryDirectory() as d:
...     p = os.path.join(d, "x.npz")
...     np.savez(p, t=np.zeros(2))
...     try:
...         read_trajectory_arrays(p)
...     except Exception as e:
...         print(type(e).__name__)
FormationError
"""

from __future__ import annotations

import zipfile
import zlib

import numpy as np

from ._core import FormationError

__all__ = ["read_trajectory_arrays"]

REQUIRED = ("t", "steps", "control_norm", "bearing_error", "final_positions", "target_positions", "edges")
_SCALARS_REAL = ("dt", "rtol", "error_bound", "max_stable_dt", "atol", "error_estimate")
_STRINGS = ("method", "stop_reason", "law")


def read_trajectory_arrays(path) -> dict:
    """The arrays of a trajectory file as a dict of checked values (keys as in the file;
    scalars as Python float / int / bool / str). `FormationError` for a bad file."""

    def bad(message: str) -> FormationError:
        return FormationError(f"{path} is not a readable bearingrs trajectory: {message}")

    try:
        with open(path, "rb") as fh:
            is_zip = zipfile.is_zipfile(fh)
    except OSError as exc:
        raise FormationError(f"cannot read trajectory file {path}: {exc.strerror or exc}") from None
    if not is_zip:
        raise bad("not an .npz (zip) file")
    try:
        z = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
        raise bad(str(exc)) from None
    out: dict = {}
    with z:
        missing = [k for k in REQUIRED if k not in z.files]
        if missing:
            raise FormationError(f"{path} is not a bearingrs trajectory: missing {', '.join(missing)}")
        for key in z.files:
            try:
                out[key] = z[key]
            except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, zlib.error) as exc:
                raise bad(f"array {key!r} cannot be read ({type(exc).__name__}: {exc})") from None
    return _checked(out, bad)


def _numeric(a: np.ndarray, key: str, bad, *, integer: bool = False) -> np.ndarray:
    kinds = "iu" if integer else "iuf"
    if a.dtype.kind not in kinds:
        raise bad(f"array {key!r} has dtype {a.dtype}, expected {'integers' if integer else 'real numbers'}")
    return a


def _checked(arrays: dict, bad) -> dict:
    out: dict = {}
    k = None
    for key in ("t", "steps", "control_norm", "bearing_error"):
        a = _numeric(arrays[key], key, bad, integer=key == "steps")
        if a.ndim != 1 or a.shape[0] == 0:
            raise bad(f"array {key!r} has shape {a.shape}, expected (k,) with k >= 1 records")
        if k is None:
            k = a.shape[0]
        elif a.shape[0] != k:
            raise bad(f"array {key!r} has {a.shape[0]} records, 't' has {k}")
        out[key] = a
    final = _numeric(arrays["final_positions"], "final_positions", bad)
    if final.ndim != 2 or final.shape[1] < 1:
        raise bad(f"array 'final_positions' has shape {final.shape}, expected (n, d)")
    n, d = final.shape
    out["final_positions"] = final
    target = _numeric(arrays["target_positions"], "target_positions", bad)
    if target.shape != (n, d):
        raise bad(f"array 'target_positions' has shape {target.shape}, expected {(n, d)} like 'final_positions'")
    out["target_positions"] = target
    edges = arrays["edges"]
    if edges.size == 0 and edges.ndim == 2 and edges.shape[1] == 2:
        edges = edges.astype(np.int64)
    edges = _numeric(edges, "edges", bad, integer=True)
    if edges.ndim != 2 or edges.shape[1] != 2:
        raise bad(f"array 'edges' has shape {edges.shape}, expected (m, 2)")
    if edges.size and (edges.min() < 0 or edges.max() >= n):
        raise bad(f"array 'edges' refers to agents outside 0..{n - 1}")
    out["edges"] = edges
    if "positions" in arrays:
        pos = _numeric(arrays["positions"], "positions", bad)
        if pos.shape != (k, n, d):
            raise bad(f"array 'positions' has shape {pos.shape}, expected {(k, n, d)} (records, agents, dimension)")
        out["positions"] = pos
    if "leaders" in arrays:
        leaders = arrays["leaders"]
        if leaders.size == 0:
            leaders = leaders.astype(np.int64).reshape(-1)
        leaders = _numeric(leaders, "leaders", bad, integer=True)
        if leaders.ndim != 1 or (leaders.size and (leaders.min() < 0 or leaders.max() >= n)):
            raise bad(f"array 'leaders' must be agent indices in 0..{n - 1}, got shape {leaders.shape}")
        out["leaders"] = leaders
    if "collision" in arrays:
        c = _numeric(arrays["collision"], "collision", bad)
        if c.shape != (4,):
            raise bad(f"array 'collision' has shape {c.shape}, expected (4,)")
        out["collision"] = c
    for key in _SCALARS_REAL:
        if key in arrays:
            a = _numeric(arrays[key], key, bad)
            if a.shape != ():
                raise bad(f"{key!r} has shape {a.shape}, expected a scalar")
            out[key] = float(a)
    if "rejected_steps" in arrays:
        a = _numeric(arrays["rejected_steps"], "rejected_steps", bad, integer=True)
        if a.shape != ():
            raise bad(f"'rejected_steps' has shape {a.shape}, expected a scalar")
        out["rejected_steps"] = int(a)
    if "undirected" in arrays:
        a = arrays["undirected"]
        if a.shape != () or a.dtype.kind not in "biu":
            raise bad(f"'undirected' must be a boolean scalar, got dtype {a.dtype}, shape {a.shape}")
        out["undirected"] = bool(a)
    for key in _STRINGS:
        if key in arrays:
            a = arrays[key]
            if a.shape != () or a.dtype.kind != "U":
                raise bad(f"{key!r} must be a string scalar, got dtype {a.dtype}, shape {a.shape}")
            out[key] = str(a)
    for key in ("dt", "rtol", "error_bound", "max_stable_dt", "method", "stop_reason"):
        if key not in out:
            raise bad(f"missing {key}")
    return out
