"""Spectrum and stability of the directed bearing Laplacian L_B (the control law pdot = -L_B p,
eq. (3) of the paper).

The paper (Sec. IV-C) conjectures from simulations that every directed L_B has its spectrum in
the closed right half-plane. For acyclic digraphs this holds (after a topological order L_B is
block triangular with positive semidefinite diagonal blocks), but with cycles it fails: the
explorer (`bearingrs.explore`) finds infinitesimally rigid, persistent formations satisfying
Proposition 1 with a real negative eigenvalue, for which p(t) diverges.

*Stable* here means marginally stable: the zero eigenvalue is semisimple (algebraic multiplicity
= dim Null(L_B); a Jordan block would make p(t) grow polynomially) and every other eigenvalue has
positive real part; then p(t) converges to a point of Null(L_B).

Undirected formations (every edge listed in both directions): L_B is symmetric positive
semidefinite, so its spectrum is real and >= 0 and the zero eigenvalue is semisimple: the verdict
is "stable" by construction (method "symmetric-eigen", eigenvalues from the symmetric solver).

Floating point (`exact=False`, directed): eigenvalues from faer's dense non-symmetric eigensolver
(dn <= `EIGEN_MAX_DIM` = 2000), or for acyclic digraphs from the d x d diagonal blocks. With tolerance
tau = tol * ||L_B||_inf (tol defaults to `DEFAULT_EIG_RTOL` = 1e-7):

- "unstable": some eigenvalue has Re < -tau; the report carries it and its eigenvector;
- "stable": the eigenvalues with |lambda| <= tau (the zero cluster) are exactly dim Null(L_B) many
  (SVD rank, unambiguous) and every other eigenvalue has Re > tau;
- "undecided" (`stable is None`): anything else, e.g. an eigenvalue within tau of the imaginary
  axis or a zero cluster larger than the null space.

Exact (`exact=True`, rational coordinates): the verdict is certified with no tolerance by
`bearingrs.exact` (multi-modular characteristic polynomial reconstructed under a proven
coefficient bound, Routh array, Sturm sequences); the floating-point eigenvalues are still
reported for reference.

>>> import bearingrs as br
>>> from bearingrs.stability import stability
>>> r = stability(br.examples.paper("fig1a"))
>>> r.stable, r.verdict, r.zero_algebraic_multiplicity, r.zero_semisimple
(True, 'stable', 3, True)
>>> stability(br.examples.paper("fig1a"), exact=True).certified
True
"""

from __future__ import annotations

from . import _core
from ._core import FormationError
from .exact import ExactCertificate, ProgressArg, _max_seconds, progress_callback, rational_positions

EIGEN_MAX_DIM: int = _core.EIGEN_MAX_DIM
DEFAULT_EIG_RTOL: float = _core.DEFAULT_EIG_RTOL

__all__ = ["DEFAULT_EIG_RTOL", "EIGEN_MAX_DIM", "ExactCertificate", "StabilityReport", "stability"]

#: Stability of pdot = -L_B p (a frozen class defined in the Rust core; see the module docs for
#: the definitions and the policy):
#:
#: - `eigenvalues`: all dn eigenvalues of L_B (floating point), sorted by real part;
#: - `min_real_part`, `min_nonzero_real_part` (outside the zero cluster);
#: - `stable`: True / False / None (undecided); `verdict`: "stable", "unstable", "undecided" or,
#:   certified only, "imaginary_axis" (nonzero eigenvalues with Re = 0: not stable);
#: - `certified`: True when the verdict comes from exact arithmetic (then `tolerance` is None);
#: - `tolerance` = `rtol` * `scale` (scale = ||L_B||_inf), the cut used by the float verdict;
#: - `zero_algebraic_multiplicity`, `zero_geometric_multiplicity` (= dim Null(L_B)),
#:   `zero_semisimple` (None when undecided);
#: - `unstable_eigenvalue` / `unstable_eigenvector`: the offending mode (float verdict
#:   "unstable");
#: - `acyclic`, `symmetric` (undirected), `method` ("symmetric-eigen", "block-triangular" or
#:   "dense-eigen"), `reason`, `notes`, `float_verdict`, `float_tolerance`;
#: - `certificate`: the `ExactCertificate` when `exact=True`;
#: - `summary()`, `to_dict()` (JSON-friendly).
StabilityReport = _core.StabilityReport


def _core_formation(formation):
    core = getattr(formation, "_core", formation)
    if not isinstance(core, _core.CoreFormation):
        raise FormationError(f"expected a bearingrs.Formation, got {type(formation).__name__}")
    return core


def stability(
    formation,
    exact: bool = False,
    tol: float | None = None,
    *,
    positions=None,
    max_seconds: float | None = None,
    progress: ProgressArg = None,
) -> StabilityReport:
    """Stability report of pdot = -L_B p for `formation` (a `bearingrs.Formation`).

    `tol` is the relative eigenvalue tolerance (absolute cut = tol * ||L_B||_inf, default 1e-7;
    outside (0, 1) raises `ParameterError`). `exact=True` certifies the verdict over Q
    (coordinates: `positions` if given, exact values the caller vouches for; else the formation's
    `rational_positions` if it keeps them; else the exact binary values of its floats). Exact
    certificates are limited to dn <= 48 and to an estimated cost of `max_seconds` (default
    `bearingrs.exact.EXACT_MAX_SECONDS`; above it `ResourceLimitError` says what to do), and show
    a progress bar once they run for more than a second (`progress=False`: none; a callable
    receives `(done, total)`); Ctrl-C interrupts them. Undirected formations are stable by construction
    (L_B symmetric positive semidefinite), never "undecided".

    >>> import bearingrs as br
    >>> from bearingrs.stability import stability
    >>> r = stability(br.examples.paper("fig4a"))     # acyclic: block-triangular shortcut
    >>> r.method, r.stable, round(r.min_nonzero_real_part, 6)
    ('block-triangular', True, 0.292893)
    >>> g = br.Formation.undirected([[0, 0], [2, 1], [1, 3]], [(0, 1), (1, 2), (2, 0)])
    >>> stability(g).method, stability(g).verdict
    ('symmetric-eigen', 'stable')
    """
    core = _core_formation(formation)
    flat = None
    if exact:
        given = positions if positions is not None else getattr(formation, "rational_positions", None)
        if given is not None:
            flat = [x for row in rational_positions(given) for x in row]
    budget = _max_seconds(max_seconds)
    with progress_callback(progress if exact else False) as cb:
        return _core.stability_report(core, None if tol is None else float(tol), None, bool(exact), flat, budget, cb)
