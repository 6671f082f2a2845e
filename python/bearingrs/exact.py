"""Exact certificates for formations with rational coordinates (no tolerance anywhere).

For integer or rational positions every entry of P_g = I - e e^T / (e^T e) and of L_B is
rational, so rigidity (Theorem 2: rank R_B = dn - d - 1), persistence (Definition 3:
rank L_B = rank R_B) and stability of pdot = -L_B p (eq. (3)) can be decided over Q:

- ranks of R_B (each edge block scaled by a positive number, which keeps the rank) and of
  D L_B (D = lcm of the squared primitive edge directions) by Bareiss elimination;
- the characteristic polynomial det(x I - L_B) (Berkowitz), the multiplicity k of the root 0,
  and semisimplicity of 0 as rank(L_B) = rank(L_B^2);
- a Routh array of q(-s), q = det(x I - L_B) / x^k: a non-degenerate array with no sign change
  certifies that every nonzero eigenvalue has positive real part, its sign changes count the
  eigenvalues with negative real part; a zero in the first column means q(-s) is not strictly
  Hurwitz, and a complete root count (gcd(q(s), q(-s)), Cauchy index and Sturm sequences) says
  whether the culprit is an eigenvalue with negative real part or one on the imaginary axis.

The arithmetic is in the Rust core (`rust/src/exact.rs`, num-bigint / num-rational); its module
docs explain the choice. Limits: dn <= `EXACT_MAX_DIM` (48) and coordinates whose numerator and
denominator (in lowest terms) have at most `EXACT_MAX_COORD_BITS` (128) bits; larger inputs raise
`ResourceLimitError` at once instead of running for hours. Measured (release build): dn = 16 takes
about 25 ms, dn = 32 about 1 s, dn = 48 about 15 s. `stability=False` (exact ranks only, what
`Formation.analyze(exact=True)` needs) skips the characteristic polynomial.

Rationals cross the Rust boundary natively (Python ints and `fractions.Fraction`, converted in
binary), so certificates whose polynomial coefficients have thousands of digits work; only
`to_dict()` writes them as "p/q" strings (produced in Rust, for JSON).

Floats are accepted and converted to their exact binary value (`Fraction(0.1)` is
3602879701896397/36028797018963968): the certificate is then about the formation exactly as
stored in floating point.

>>> from fractions import Fraction
>>> from bearingrs.exact import certify
>>> c = certify([[-1, 1], [1, 1], [1, -1], [-1, -1]], [(0, 3), (0, 1), (1, 2), (2, 3), (1, 3)])  # Fig. 4(a)
>>> c.infinitesimally_rigid, c.persistent, c.verdict
(True, True, 'stable')
>>> c.charpoly[-2]          # -trace L_B = -m (d - 1)
Fraction(-5, 1)
"""

from __future__ import annotations

import math
import numbers
from fractions import Fraction

import numpy as np

from . import _core
from ._core import FormationError
from ._validation import as_edges

EXACT_MAX_DIM: int = _core.EXACT_MAX_DIM
EXACT_MAX_COORD_BITS: int = _core.EXACT_MAX_COORD_BITS

__all__ = [
    "EXACT_MAX_COORD_BITS",
    "EXACT_MAX_DIM",
    "ExactCertificate",
    "certify",
    "certify_formation",
    "rational_positions",
]


def _to_fraction(value, where: str) -> Fraction:
    if isinstance(value, (bool, np.bool_)):
        raise FormationError(f"{where}: booleans are not coordinates")
    if isinstance(value, (numbers.Rational, np.integer)):
        return Fraction(int(value.numerator), int(value.denominator))
    if isinstance(value, (float, np.floating)):
        if not math.isfinite(float(value)):
            raise FormationError(f"{where}: non-finite coordinate {value!r}")
        return Fraction(float(value))
    if isinstance(value, str):
        try:
            return Fraction(value)
        except ValueError:
            raise FormationError(f"{where}: {value!r} is not a rational number") from None
    raise FormationError(f"{where}: {value!r} ({type(value).__name__}) is not an int, Fraction or float")


def rational_positions(positions) -> list[list[Fraction]]:
    """(n, d) nested list of `Fraction`s from ints, Fractions, numeric strings ("1/3") or floats
    (taken at their exact binary value).

    >>> rational_positions([[1, "1/3"], [0.5, 2]])
    [[Fraction(1, 1), Fraction(1, 3)], [Fraction(1, 2), Fraction(2, 1)]]
    """
    if isinstance(positions, np.ndarray):
        rows = positions.tolist() if positions.dtype != object else [list(r) for r in positions]
    else:
        try:
            rows = [list(r) for r in positions]
        except TypeError:
            raise FormationError("positions must be a rectangular (n, d) array of numbers") from None
    if not rows or len({len(r) for r in rows}) != 1:
        raise FormationError("positions must be a non-empty rectangular (n, d) array of numbers")
    return [[_to_fraction(v, f"agent {i}, coordinate {a}") for a, v in enumerate(r)] for i, r in enumerate(rows)]


#: Exact certificate (a frozen class defined in the Rust core). Attributes: `dim`,
#: `rigidity_rank`, `laplacian_rank`, `rigid_rank`, `infinitesimally_rigid`, `persistent`,
#: `scale` (int D, D L_B integer), `zero_geometric_multiplicity`, `includes_stability`; and,
#: when made with `stability=True` (else None): `laplacian_squared_rank`, `charpoly`
#: (det(x I - L_B), lowest degree first, Fractions), `zero_algebraic_multiplicity`,
#: `zero_semisimple`, `routh_first_column` (Routh array of q(-s), q = charpoly / x^k),
#: `routh_degenerate_at` (row of its first zero: q(-s) not strictly Hurwitz), `routh_sign_changes`,
#: `roots_left` / `roots_zero` / `roots_imaginary` / `roots_right` (eigenvalues of L_B with
#: multiplicity: Re < 0, zero, Re = 0 nonzero, Re > 0), `real_negative_eigenvalues`, `verdict`
#: ("stable": zero semisimple and every other eigenvalue with Re > 0; "unstable": an eigenvalue
#: with Re < 0 or a defective zero; "imaginary_axis": no Re < 0 but nonzero eigenvalues with
#: Re = 0, trajectories oscillate: not stable) and `stable`. `reason`, `summary()`, `to_dict()`
#: (JSON-friendly: rationals as "p/q" strings).
ExactCertificate = _core.ExactCertificate


def _flat(rows: list[list[Fraction]]) -> list[Fraction]:
    return [x for r in rows for x in r]


def certify(positions, edges, *, undirected: bool = False, stability: bool = True) -> ExactCertificate:
    """Exact certificate of the formation with rational `positions` (n, d) and directed `edges`
    (m, 2); `undirected=True` takes every listed pair in both directions. `stability=False`
    certifies the ranks and the rigidity / persistence verdicts only (no characteristic
    polynomial: O((dn)^3) instead of O((dn)^4) big-integer work).

    >>> from fractions import Fraction as F
    >>> c = certify([[0, 0], [F(1, 3), 2], [-1, F(5, 7)]], [(0, 1), (1, 2), (2, 0)])
    >>> c.verdict, c.roots_left, c.zero_algebraic_multiplicity
    ('stable', 0, 3)
    >>> r = certify([[0, 0], [F(1, 3), 2], [-1, F(5, 7)]], [(0, 1), (1, 2), (2, 0)], stability=False)
    >>> r.infinitesimally_rigid, r.verdict, r.charpoly
    (True, None, None)
    """
    rows = rational_positions(positions)
    e = as_edges(edges)
    if undirected:
        e = np.stack([e, e[:, ::-1]], axis=1).reshape(-1, 2)  # (i, j), (j, i), ...
    return _core.exact_certificate(_flat(rows), len(rows[0]), e, bool(stability))


def certify_formation(formation, positions=None, *, stability: bool = True) -> ExactCertificate:
    """Exact certificate of a `Formation`. The coordinates used are, in order of preference:
    `positions` (exact values the caller supplies; they must round to the formation's float
    positions), the formation's `rational_positions` if it keeps them, or the exact binary values
    of its float positions. `stability=False`: ranks and verdicts only (see `certify`).

    >>> import bearingrs as br
    >>> certify_formation(br.examples.paper("fig5a")).persistent
    False
    """
    core = getattr(formation, "_core", formation)
    if not isinstance(core, _core.CoreFormation):
        raise FormationError(f"expected a bearingrs.Formation, got {type(formation).__name__}")
    exact = positions if positions is not None else getattr(formation, "rational_positions", None)
    flat = None if exact is None else _flat(rational_positions(exact))
    return _core.certify_formation(core, flat, bool(stability))
