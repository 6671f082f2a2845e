"""Exact certificates for formations with rational coordinates (no tolerance anywhere).

For integer or rational positions every entry of P_g = I - e e^T / (e^T e) and of L_B is
rational, so rigidity (Theorem 2: rank R_B = dn - d - 1), persistence (Definition 3:
rank L_B = rank R_B) and stability of pdot = -L_B p (eq. (3)) can be decided over Q:

- ranks of R_B (each edge block scaled by a positive number, which keeps the rank) and of
  D L_B (D = lcm of the squared primitive edge directions) by Bareiss elimination;
- the characteristic polynomial det(x I - L_B) by a multi-modular computation that is still a
  proof: with Delta = diag(delta_r) (delta_r = lcm of |w_k|^2 over the out-edges of row r's
  agent), Delta L_B is an integer matrix and F(x) = det(x Delta - Delta L_B) = det(Delta)
  det(x I - L_B) an integer polynomial. Hadamard's inequality bounds every coefficient of F by
  those of prod_r (delta_r x + |row r|_2); F is computed modulo enough 62-bit primes for
  their product to exceed twice that proven bound (Hessenberg reduction mod p, O((dn)^3) word
  operations per prime) and reconstructed by Chinese remaindering, so it is exact, not
  probabilistic (and checked against its two leading coefficients, known in closed form);
- the multiplicity k of the root 0, and semisimplicity of 0 (algebraic = geometric
  multiplicity, i.e. rank(L_B) = rank(L_B^2));
- a Routh array of q(-s), q = F / x^k made primitive (the same roots as det(x I - L_B) / x^k): a non-degenerate array with no sign change
  certifies that every nonzero eigenvalue has positive real part, its sign changes count the
  eigenvalues with negative real part; a zero in the first column means q(-s) is not strictly
  Hurwitz, and a complete root count (gcd(q(s), q(-s)), Cauchy index and Sturm sequences) says
  whether the culprit is an eigenvalue with negative real part or one on the imaginary axis.

The arithmetic is in the Rust core (`rust/src/exact.rs`, `rust/src/exact_modular.rs`,
num-bigint / num-rational); their module docs explain the choice. Limits: dn <= `EXACT_MAX_DIM`
(48), coordinates whose numerator and denominator (in lowest terms) have at most
`EXACT_MAX_COORD_BITS` (128) bits, and an up-front cost estimate (`estimate_cost`, from the bit
sizes) of at most `max_seconds` (default `EXACT_MAX_SECONDS`, 600 s): larger inputs raise
`ResourceLimitError` at once, with the estimate and what to do (e.g. round the coordinates to
rationals with fewer bits), instead of running for hours. Measured (dev build, 2 shared
cores, benches/results/exact/README.md): 10 agents at float positions (dn = 20) about 1 s,
12 agents (dn = 24, one eigenvalue with Re < 0) about 31 s, most of it the Sturm count of the
real negative eigenvalues; stable formations skip that step. A progress bar (tqdm) appears when a certificate takes longer than a
second (`progress=False` disables it, a callable receives `(done, total)`); Ctrl-C interrupts
between steps. `stability=False` (exact ranks only, what `Formation.analyze(exact=True)` needs)
skips the characteristic polynomial.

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

import contextlib
import math
import numbers
import time
from collections.abc import Callable, Iterator
from fractions import Fraction

import numpy as np

from . import _core
from ._core import FormationError, ParameterError
from ._validation import as_edges

EXACT_MAX_DIM: int = _core.EXACT_MAX_DIM
EXACT_MAX_COORD_BITS: int = _core.EXACT_MAX_COORD_BITS
EXACT_MAX_SECONDS: float = _core.EXACT_MAX_SECONDS

__all__ = [
    "EXACT_MAX_COORD_BITS",
    "EXACT_MAX_DIM",
    "EXACT_MAX_SECONDS",
    "ExactCertificate",
    "certify",
    "certify_formation",
    "estimate_cost",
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


ProgressArg = bool | None | Callable[[int, int], object]


@contextlib.contextmanager
def progress_callback(progress: ProgressArg, desc: str = "exact certificate") -> Iterator[Callable | None]:
    """The `(done, total)` callback for the Rust core: `None` (default) a tqdm bar that appears
    only once the certificate has run for a second, `True` a bar at once, `False` nothing, a
    callable is used as is.

    >>> with progress_callback(False) as cb:
    ...     cb is None
    True
    """
    if progress is False:
        yield None
        return
    if callable(progress) and not isinstance(progress, bool):
        yield progress
        return
    if progress is not None and progress is not True:
        raise ParameterError(f"progress must be True, False, None or a callable; got {progress!r}")
    start = time.monotonic()
    bar = None

    def update(done: int, total: int) -> None:
        nonlocal bar
        if bar is None:
            if progress is None and time.monotonic() - start < 1.0:
                return
            from tqdm.auto import tqdm

            bar = tqdm(total=total, desc=desc, unit="step", leave=False)
        bar.total = total
        bar.n = done
        bar.refresh()

    try:
        yield update
    finally:
        if bar is not None:
            bar.close()


def _max_seconds(max_seconds) -> float | None:
    if max_seconds is None:
        return None
    if isinstance(max_seconds, bool) or not isinstance(max_seconds, numbers.Real):
        raise ParameterError(f"max_seconds must be a positive number; got {max_seconds!r}")
    return float(max_seconds)


def _edges(edges, undirected: bool):
    e = as_edges(edges)
    if undirected:
        e = np.stack([e, e[:, ::-1]], axis=1).reshape(-1, 2)  # (i, j), (j, i), ...
    return e


def estimate_cost(positions, edges, *, undirected: bool = False) -> dict:
    """Up-front cost estimate of `certify(positions, edges)` from bit sizes alone (no
    elimination): a dict with `dim` (dn), `coefficient_bits` (the proven Hadamard bound on the
    integer characteristic polynomial's coefficients), `primes` (62-bit primes needed to
    reconstruct it) and `seconds` (estimated wall time; certificates above `max_seconds` are
    refused with this estimate).

    >>> e = estimate_cost([[0, 0], [3, 1], [1, 4]], [(0, 1), (1, 2), (2, 0)])
    >>> e["dim"], e["primes"], e["seconds"] < 1
    (6, 1, True)
    """
    rows = rational_positions(positions)
    return _core.exact_cost_estimate(_flat(rows), len(rows[0]), _edges(edges, undirected))


def certify(
    positions,
    edges,
    *,
    undirected: bool = False,
    stability: bool = True,
    max_seconds: float | None = None,
    progress: ProgressArg = None,
) -> ExactCertificate:
    """Exact certificate of the formation with rational `positions` (n, d) and directed `edges`
    (m, 2); `undirected=True` takes every listed pair in both directions. `stability=False`
    certifies the ranks and the rigidity / persistence verdicts only (no characteristic
    polynomial). A certificate whose estimated cost (`estimate_cost`) exceeds `max_seconds`
    (default `EXACT_MAX_SECONDS`; `math.inf` for no limit) raises `ResourceLimitError` before
    any work; `progress` as in `progress_callback` (a bar after one second by default).

    >>> from fractions import Fraction as F
    >>> c = certify([[0, 0], [F(1, 3), 2], [-1, F(5, 7)]], [(0, 1), (1, 2), (2, 0)])
    >>> c.verdict, c.roots_left, c.zero_algebraic_multiplicity
    ('stable', 0, 3)
    >>> r = certify([[0, 0], [F(1, 3), 2], [-1, F(5, 7)]], [(0, 1), (1, 2), (2, 0)], stability=False)
    >>> r.infinitesimally_rigid, r.verdict, r.charpoly
    (True, None, None)
    """
    rows = rational_positions(positions)
    e = _edges(edges, undirected)
    budget = _max_seconds(max_seconds)
    with progress_callback(progress) as cb:
        return _core.exact_certificate(_flat(rows), len(rows[0]), e, bool(stability), budget, cb)


def certify_formation(
    formation,
    positions=None,
    *,
    stability: bool = True,
    max_seconds: float | None = None,
    progress: ProgressArg = None,
) -> ExactCertificate:
    """Exact certificate of a `Formation`. The coordinates used are, in order of preference:
    `positions` (exact values the caller supplies; they must round to the formation's float
    positions), the formation's `rational_positions` if it keeps them, or the exact binary values
    of its float positions. `stability=False`: ranks and verdicts only; `max_seconds`,
    `progress`: see `certify`.

    >>> import bearingrs as br
    >>> certify_formation(br.examples.paper("fig5a")).persistent
    False
    """
    core = getattr(formation, "_core", formation)
    if not isinstance(core, _core.CoreFormation):
        raise FormationError(f"expected a bearingrs.Formation, got {type(formation).__name__}")
    exact = positions if positions is not None else getattr(formation, "rational_positions", None)
    flat = None if exact is None else _flat(rational_positions(exact))
    budget = _max_seconds(max_seconds)
    with progress_callback(progress) as cb:
        return _core.certify_formation(core, flat, bool(stability), budget, cb)
