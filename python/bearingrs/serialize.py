"""Formations as plain dicts and JSON files: the format `bearingrs analyze FILE` reads.

    {"version": 1, "positions": [[x, y], ...], "edges": [[i, j], ...], "directed": true}

- `version` (optional on input, written as `FORMAT_VERSION`): the format version; another
  value raises `FormationError`;
- `positions` (n rows of d numbers) and `edges` (pairs of 0-based agent indices): required;
- `directed` (optional, default true): false lists each undirected pair once.

Keys are strict (the annotations of `bearingrs explore`'s case files, `ANNOTATION_KEYS`, are
accepted and ignored): an unknown key raises `FormationError` naming it, with a "did you mean" hint
for a misspelt one (``"Directed"``), and edges that look 1-based (indices 1..n) get a hint.
Positions built from `fractions.Fraction` are written as floats (JSON has no rationals).

>>> import bearingrs as br
>>> d = br.examples.paper("fig4a").to_dict()
>>> sorted(d), d["version"], d["directed"]
(['directed', 'edges', 'positions', 'version'], 1, True)
>>> br.Formation.from_dict(d).edges.tolist() == d["edges"]
True
"""

from __future__ import annotations

import difflib
import json
import math
import numbers
from pathlib import Path

import numpy as np

from . import _core
from ._core import FormationError

__all__ = [
    "ANNOTATION_KEYS",
    "FORMAT_VERSION",
    "KEYS",
    "formation_from_dict",
    "formation_to_dict",
    "load_json",
    "read_json",
    "save_json",
]

#: Version of the formation file format written by `formation_to_dict`.
FORMAT_VERSION: int = 1
#: The keys a formation dict may have.
KEYS: tuple[str, ...] = ("version", "positions", "edges", "directed")
#: Keys accepted and ignored: the annotations of the case files `bearingrs explore` writes, and
#: free-text metadata of hand-written case files (name, description, comment, found_by, expected).
ANNOTATION_KEYS: tuple[str, ...] = (
    "n", "d", "seed", "sample", "min_real_part", "float_verdict", "eigenvalues", "exact",
    "name", "description", "comment", "found_by", "expected",
)  # fmt: skip


def did_you_mean(key: str, choices) -> str:
    """' (did you mean 'x'?)' for the closest of `choices` (case-insensitive first), else ''.

    >>> did_you_mean("Directed", ["positions", "edges", "directed"])
    " (did you mean 'directed'?)"
    """
    choices = list(choices)
    lower = {c.lower(): c for c in choices}
    if str(key).lower() in lower:
        return f" (did you mean {lower[str(key).lower()]!r}?)"
    close = difflib.get_close_matches(str(key), choices, n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


def check_keys(data: dict, allowed, where: str = "formation") -> None:
    """Raise `FormationError` for the first key of `data` not in `allowed` (with a hint)."""
    for key in data:
        if key not in allowed:
            raise FormationError(
                f"{where}: unknown key {key!r}{did_you_mean(key, allowed)}; allowed keys: {', '.join(allowed)}"
            )


def one_based_hint(n: int, edges) -> str:
    """A hint when `edges` leave 0..n-1 but fit 1..n (the paper's numbering), else ''.

    >>> one_based_hint(4, [[1, 2], [2, 4]])
    ' (the edges look 1-based: agents are numbered 0..3; subtract 1 from every index)'
    """
    try:
        e = np.asarray(edges)
    except (TypeError, ValueError):  # ragged input: the core reports it
        return ""
    if e.size == 0 or e.dtype.kind not in "iuf" or not np.all(np.isfinite(e)):
        return ""
    if e.max() == n and e.min() >= 1:
        return f" (the edges look 1-based: agents are numbered 0..{n - 1}; subtract 1 from every index)"
    return ""


def formation_to_dict(f) -> dict:
    """The formation as a JSON-friendly dict (`version`, `positions`, `edges`, `directed`);
    undirected formations list each pair once, in the order given."""
    edges = f.edges[::2] if f.is_undirected else f.edges
    return {
        "version": FORMAT_VERSION,
        "positions": f.positions.tolist(),
        "edges": edges.tolist(),
        "directed": not f.is_undirected,
    }


def formation_from_dict(data, where: str = "formation"):
    """A `Formation` from a dict of the format above (strict keys; see the module docs)."""
    from .formation import Formation

    if not isinstance(data, dict):
        raise FormationError(f"{where}: expected a JSON object with keys 'positions' and 'edges'")
    check_keys({k: v for k, v in data.items() if k not in ANNOTATION_KEYS}, KEYS, where)
    missing = [k for k in ("positions", "edges") if k not in data]
    if missing:
        raise FormationError(f"{where}: missing key(s) {', '.join(map(repr, missing))}")
    version = data.get("version", FORMAT_VERSION)
    if isinstance(version, bool) or not isinstance(version, numbers.Integral) or version != FORMAT_VERSION:
        raise FormationError(f"{where}: unsupported format version {version!r} (this bearingrs reads {FORMAT_VERSION})")
    directed = data.get("directed", True)
    if not isinstance(directed, bool):
        raise FormationError(f"{where}: 'directed' must be true or false, got {directed!r}")
    positions, edges = data["positions"], data["edges"]
    try:
        return Formation(positions, edges) if directed else Formation.undirected(positions, edges)
    except FormationError as exc:
        n = len(positions) if isinstance(positions, (list, tuple)) else -1
        raise FormationError(f"{exc}{one_based_hint(n, edges)}") from None


def save_json(f, path) -> Path:
    """Writes `formation_to_dict(f)` to `path` (atomically, `bearingrs._files.atomic_write`)."""
    from ._files import atomic_write_text

    return atomic_write_text(path, json.dumps(formation_to_dict(f), indent=1) + "\n")


class _JsonNumberError(ValueError):
    """A JSON number bearingrs cannot represent (raised from the parser's hooks)."""


def _json_int(text: str) -> int:
    if len(text.lstrip("-")) > 4000:  # Python refuses int() of more than 4300 digits
        raise _JsonNumberError(f"an integer of {len(text.lstrip('-'))} digits (more than 4000 cannot be read)")
    return int(text)


def _json_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        shown = text if len(text) <= 40 else f"{text[:20]}... ({len(text)} characters)"
        raise _JsonNumberError(f"the number {shown} is beyond the float64 range")
    return value


#: Largest JSON text read (a formation of 10^7 agents in R^3 is about 1 GB of JSON; beyond this
#: build the Formation from arrays). Lowered to half the available memory on a smaller machine.
MAX_JSON_BYTES = 2 << 30
_READ_CHUNK = 1 << 24


def _json_size_cap() -> int:
    """`MAX_JSON_BYTES`, or half the available memory when that is less (at least 64 MiB):
    parsing holds the text and its Python objects, several times the text's size. The available
    memory is the library's one measure, `_core.available_memory_bytes` (MemAvailable; where it
    is unknown the cap is `MAX_JSON_BYTES`)."""
    available = _core.available_memory_bytes()
    if available is None:
        return MAX_JSON_BYTES
    return max(64 << 20, min(MAX_JSON_BYTES, available // 2))


def _read_capped(path, cap: int) -> bytes:
    """The bytes of `path`, refused with `FormationError` past `cap` bytes (so `/dev/zero` or a
    huge file is a one-line error, not an exhausted memory)."""
    chunks, size = [], 0
    with open(path, "rb") as f:
        while chunk := f.read(_READ_CHUNK):
            size += len(chunk)
            if size > cap:
                raise FormationError(
                    f"{path}: more than {cap / 2**20:.0f} MiB of JSON, too large to parse here "
                    "(build a Formation of this size from arrays instead)"
                )
            chunks.append(chunk)
    return b"".join(chunks)


def read_json(path):
    """The parsed JSON of the file `path`; `FormationError` with a one-line message for a file
    that cannot be read, is not UTF-8, is not JSON, nests too deeply, or holds a number that
    cannot be represented (an integer of more than 4000 digits, a float beyond float64's range).

    >>> import tempfile, os
    >>> from bearingrs.serialize import read_json
    >>> with tempfile.TemporaryDirectory() as d:
    ...     p = os.path.join(d, "x.json")
    ...     _ = open(p, "w").write("[" * 100000 + "]" * 100000)
    ...     try:
    ...         read_json(p)
    ...     except Exception as e:
    ...         print(type(e).__name__, str(e).split(": ", 1)[1])
    FormationError nested too deeply (more than the parser's recursion limit)
    """
    try:
        raw = _read_capped(path, _json_size_cap())
    except OSError as exc:
        raise FormationError(f"cannot read {path}: {exc.strerror or exc}") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise FormationError(
            f"{path}: not a UTF-8 text file (byte {exc.start}: {raw[exc.start : exc.start + 1]!r})"
        ) from None
    try:
        return json.loads(text, parse_int=_json_int, parse_float=_json_float)
    except json.JSONDecodeError as exc:
        raise FormationError(f"{path} is not valid JSON: {exc}") from None
    except _JsonNumberError as exc:
        raise FormationError(f"{path}: {exc}") from None
    except RecursionError:
        raise FormationError(f"{path}: nested too deeply (more than the parser's recursion limit)") from None
    except ValueError as exc:  # any other number the parser cannot convert
        raise FormationError(f"{path}: {exc}") from None


def load_json(path):
    """Reads a formation JSON file (strict keys; `FormationError` for a bad file, see `read_json`)."""
    return formation_from_dict(read_json(path), where=str(path))
