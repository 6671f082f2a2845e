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
`FormationError` at once instead of running for hours. Measured (release build): dn = 16 takes
about 25 ms, dn = 32 about 1 s, dn = 48 about 15 s.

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
from dataclasses import dataclass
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


@dataclass(frozen=True)
class ExactCertificate:
    """Exact (over Q) rank, characteristic-polynomial and root-location certificate of a rational
    formation. `verdict` is "stable" (zero eigenvalue semisimple, every other eigenvalue with
    Re > 0), "unstable" (an eigenvalue with Re < 0, or a defective zero eigenvalue) or
    "imaginary_axis" (no eigenvalue with Re < 0, but nonzero ones with Re = 0: the trajectories
    oscillate and do not converge; not stable).

    `charpoly` is det(x I - L_B), lowest degree first. `routh_first_column` is the Routh array
    of q(-s), q = charpoly / x^k, k = `zero_algebraic_multiplicity`; `routh_degenerate_at` is the
    row of its first zero (then q(-s) is not strictly Hurwitz). `roots_*` count the eigenvalues
    of L_B with multiplicity: left (Re < 0), zero, imaginary (Re = 0, nonzero), right (Re > 0).
    """

    dim: int
    rigidity_rank: int
    laplacian_rank: int
    laplacian_squared_rank: int
    rigid_rank: int
    infinitesimally_rigid: bool
    persistent: bool
    charpoly: tuple[Fraction, ...]
    scale: int
    zero_algebraic_multiplicity: int
    zero_geometric_multiplicity: int
    zero_semisimple: bool
    routh_first_column: tuple[Fraction, ...]
    routh_degenerate_at: int | None
    routh_sign_changes: int | None
    roots_left: int
    roots_zero: int
    roots_imaginary: int
    roots_right: int
    real_negative_eigenvalues: int
    verdict: str
    reason: str

    @property
    def stable(self) -> bool:
        return self.verdict == "stable"

    @classmethod
    def _from_core(cls, raw: dict) -> "ExactCertificate":
        frac = lambda pairs: tuple(Fraction(int(a), int(b)) for a, b in pairs)  # noqa: E731
        roots = raw["roots"]
        return cls(
            dim=raw["dim"],
            rigidity_rank=raw["rigidity_rank"],
            laplacian_rank=raw["laplacian_rank"],
            laplacian_squared_rank=raw["laplacian_squared_rank"],
            rigid_rank=raw["rigid_rank"],
            infinitesimally_rigid=raw["infinitesimally_rigid"],
            persistent=raw["persistent"],
            charpoly=frac(raw["charpoly"]),
            scale=int(raw["scale"]),
            zero_algebraic_multiplicity=raw["zero_algebraic_multiplicity"],
            zero_geometric_multiplicity=raw["zero_geometric_multiplicity"],
            zero_semisimple=raw["zero_semisimple"],
            routh_first_column=frac(raw["routh_first_column"]),
            routh_degenerate_at=raw["routh_degenerate_at"],
            routh_sign_changes=raw["routh_sign_changes"],
            roots_left=roots["left"],
            roots_zero=roots["zero"],
            roots_imaginary=roots["imaginary"],
            roots_right=roots["right"],
            real_negative_eigenvalues=raw["real_negative_eigenvalues"],
            verdict=raw["verdict"],
            reason=raw["reason"],
        )

    def summary(self) -> str:
        routh = (
            f"Routh array of q(-s): {self.routh_sign_changes} sign change(s)"
            if self.routh_degenerate_at is None
            else f"Routh array of q(-s): zero in the first column at row {self.routh_degenerate_at} "
            "(not strictly Hurwitz)"
        )
        return "\n".join([
            f"exact (over Q): rank R_B = {self.rigidity_rank} (rigid iff {self.rigid_rank}), rank L_B = "
            f"{self.laplacian_rank}, rank L_B^2 = {self.laplacian_squared_rank}",
            f"  infinitesimally rigid: {self.infinitesimally_rigid}, persistent: {self.persistent}",
            f"  eigenvalues of L_B: {self.roots_left} with Re < 0, {self.roots_zero} zero "
            f"(geometric multiplicity {self.zero_geometric_multiplicity}), {self.roots_imaginary} nonzero with "
            f"Re = 0, {self.roots_right} with Re > 0; {routh}",
            f"  certified verdict: {self.verdict} ({self.reason})",
        ])

    def to_dict(self) -> dict:
        out = {k: getattr(self, k) for k in self.__dataclass_fields__}
        out["charpoly"] = [str(c) for c in self.charpoly]
        out["routh_first_column"] = [str(c) for c in self.routh_first_column]
        out["scale"] = str(self.scale)
        return out


def certify(positions, edges, *, undirected: bool = False) -> ExactCertificate:
    """Exact certificate of the formation with rational `positions` (n, d) and directed `edges`
    (m, 2); `undirected=True` takes every listed pair in both directions.

    >>> from fractions import Fraction as F
    >>> c = certify([[0, 0], [F(1, 3), 2], [-1, F(5, 7)]], [(0, 1), (1, 2), (2, 0)])
    >>> c.verdict, c.roots_left, c.zero_algebraic_multiplicity
    ('stable', 0, 3)
    """
    rows = rational_positions(positions)
    e = as_edges(edges)
    if undirected:
        e = np.stack([e, e[:, ::-1]], axis=1).reshape(-1, 2)  # (i, j), (j, i), ...
    n, d = len(rows), len(rows[0])
    if n * d > EXACT_MAX_DIM:
        raise FormationError(
            f"exact certificates are limited to dn <= {EXACT_MAX_DIM}; this formation has dn = {n * d}"
        )
    flat = [x for r in rows for x in r]
    raw = _core.exact_certificate(
        [str(x.numerator) for x in flat], [str(x.denominator) for x in flat], d, [int(v) for v in e.ravel()]
    )
    return ExactCertificate._from_core(raw)


def certify_formation(formation, positions=None) -> ExactCertificate:
    """Exact certificate of a `Formation`. The coordinates used are, in order of preference:
    `positions` (exact values the caller supplies; they must round to the formation's float
    positions), the formation's `rational_positions` if it keeps them, or the exact binary values
    of its float positions.

    >>> import bearingrs as br
    >>> certify_formation(br.examples.paper("fig5a")).persistent
    False
    """
    exact = positions if positions is not None else getattr(formation, "rational_positions", None)
    if exact is None:
        exact = formation.positions
    rows = rational_positions(exact)
    as_float = np.array([[float(x) for x in r] for r in rows])
    if as_float.shape != formation.positions.shape or not np.array_equal(as_float, formation.positions):
        raise FormationError(
            "the exact positions do not match the formation's positions (after rounding to float)"
        )
    edges = formation.edges
    return certify(rows, edges)
