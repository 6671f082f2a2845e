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

Floating point (`exact=False`): eigenvalues from faer's dense non-symmetric eigensolver (dn <=
`EIGEN_MAX_DIM` = 2000), or for acyclic digraphs from the d x d diagonal blocks. With tolerance
tau = tol * ||L_B||_inf (tol defaults to `DEFAULT_EIG_RTOL` = 1e-7):

- "unstable": some eigenvalue has Re < -tau; the report carries it and its eigenvector;
- "stable": the eigenvalues with |lambda| <= tau (the zero cluster) are exactly dim Null(L_B) many
  (SVD rank, unambiguous) and every other eigenvalue has Re > tau;
- "undecided" (`stable is None`): anything else, e.g. an eigenvalue within tau of the imaginary
  axis or a zero cluster larger than the null space.

Exact (`exact=True`, rational coordinates): the verdict is certified with no tolerance by
`bearingrs.exact` (characteristic polynomial, Routh array, Sturm sequences); the floating-point
eigenvalues are still reported for reference.

>>> import bearingrs as br
>>> from bearingrs.stability import stability
>>> r = stability(br.examples.paper("fig1a"))
>>> r.stable, r.verdict, r.zero_algebraic_multiplicity, r.zero_semisimple
(True, 'stable', 3, True)
>>> stability(br.examples.paper("fig1a"), exact=True).certified
True
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import _core
from ._core import FormationError
from .exact import ExactCertificate, certify_formation

EIGEN_MAX_DIM: int = _core.EIGEN_MAX_DIM
DEFAULT_EIG_RTOL: float = _core.DEFAULT_EIG_RTOL

__all__ = ["DEFAULT_EIG_RTOL", "EIGEN_MAX_DIM", "StabilityReport", "stability"]


@dataclass(frozen=True)
class StabilityReport:
    """Stability of pdot = -L_B p (see the module docs for the definitions and the policy).

    - `eigenvalues`: all dn eigenvalues of L_B (floating point), sorted by real part;
    - `min_real_part`, `min_nonzero_real_part` (outside the zero cluster);
    - `stable`: True / False / None (undecided); `verdict`: "stable", "unstable", "undecided" or,
      certified only, "imaginary_axis" (nonzero eigenvalues with Re = 0: not stable);
    - `certified`: True when the verdict comes from exact arithmetic (then `tolerance` is None);
    - `tolerance` = `rtol` * `scale` (scale = ||L_B||_inf), the cut used by the float verdict;
    - `zero_algebraic_multiplicity`, `zero_geometric_multiplicity` (= dim Null(L_B)),
      `zero_semisimple` (None when undecided);
    - `unstable_eigenvalue` / `unstable_eigenvector`: the offending mode (float verdict
      "unstable", or certified unstable when the float path also sees it);
    - `acyclic`, `method` ("block-triangular" or "dense-eigen"), `reason`, `notes`;
    - `certificate`: the `ExactCertificate` when `exact=True`.
    """

    eigenvalues: np.ndarray
    min_real_part: float
    min_nonzero_real_part: float | None
    stable: bool | None
    verdict: str
    certified: bool
    tolerance: float | None
    rtol: float
    scale: float
    zero_algebraic_multiplicity: int
    zero_geometric_multiplicity: int
    zero_semisimple: bool | None
    near_imaginary_axis: np.ndarray
    acyclic: bool
    method: str
    reason: str
    unstable_eigenvalue: complex | None
    unstable_eigenvector: np.ndarray | None
    float_verdict: str
    float_tolerance: float
    certificate: ExactCertificate | None = None
    notes: tuple[str, ...] = field(default_factory=tuple)

    def summary(self) -> str:
        """Human-readable report (what `bearingrs analyze` prints)."""
        label = {True: "stable", False: "NOT stable", None: "undecided"}[self.stable]
        how = "certified exactly" if self.certified else f"floating point, tolerance {self.tolerance:.3e}"
        lines = [
            f"stability of pdot = -L_B p: {label} ({self.verdict}; {how})",
            f"  min real part of the eigenvalues of L_B: {self.min_real_part:.6e}"
            + ("" if self.min_nonzero_real_part is None
               else f"; outside the zero cluster: {self.min_nonzero_real_part:.6e}"),
            f"  zero eigenvalue: algebraic multiplicity {self.zero_algebraic_multiplicity}, geometric "
            f"{self.zero_geometric_multiplicity}, semisimple: {self.zero_semisimple}",
            f"  method: {self.method}{' (acyclic digraph)' if self.acyclic else ''}; {self.reason}",
        ]
        if self.unstable_eigenvalue is not None:
            z = self.unstable_eigenvalue
            lines.append(f"  offending eigenvalue {z.real:.6e}{z.imag:+.6e}i (eigenvector in the report)")
        if self.certificate is not None:
            lines += ["  " + line for line in self.certificate.summary().splitlines()]
        lines += [f"  note: {n}" for n in self.notes]
        return "\n".join(lines)

    def to_dict(self) -> dict:
        """JSON-friendly dict (complex numbers as [re, im] pairs)."""
        pairs = lambda a: [[float(z.real), float(z.imag)] for z in a]  # noqa: E731
        z = self.unstable_eigenvalue
        return {
            "stable": self.stable,
            "verdict": self.verdict,
            "certified": self.certified,
            "tolerance": self.tolerance,
            "rtol": self.rtol,
            "scale": self.scale,
            "min_real_part": self.min_real_part,
            "min_nonzero_real_part": self.min_nonzero_real_part,
            "zero_algebraic_multiplicity": self.zero_algebraic_multiplicity,
            "zero_geometric_multiplicity": self.zero_geometric_multiplicity,
            "zero_semisimple": self.zero_semisimple,
            "acyclic": self.acyclic,
            "method": self.method,
            "reason": self.reason,
            "eigenvalues": pairs(self.eigenvalues),
            "unstable_eigenvalue": None if z is None else [z.real, z.imag],
            "unstable_eigenvector": None if self.unstable_eigenvector is None else pairs(self.unstable_eigenvector),
            "float_verdict": self.float_verdict,
            "float_tolerance": self.float_tolerance,
            "certificate": None if self.certificate is None else self.certificate.to_dict(),
            "notes": list(self.notes),
        }


def _core_formation(formation):
    core = getattr(formation, "_core", formation)
    if not isinstance(core, _core.CoreFormation):
        raise FormationError(f"expected a bearingrs.Formation, got {type(formation).__name__}")
    return core


def _as_tol(tol) -> float | None:
    if tol is None:
        return None
    value = float(tol)
    if not (0.0 < value < 1.0):
        raise FormationError(f"tol must be in (0, 1) (relative to ||L_B||_inf), got {tol!r}")
    return value


def stability(formation, exact: bool = False, tol: float | None = None, *, positions=None) -> StabilityReport:
    """Stability report of pdot = -L_B p for `formation` (a `bearingrs.Formation`).

    `tol` is the relative eigenvalue tolerance (absolute cut = tol * ||L_B||_inf, default 1e-7).
    `exact=True` certifies the verdict over Q (coordinates: `positions` if given, exact values
    the caller vouches for; else the formation's `rational_positions` if it keeps them; else the
    exact binary values of its floats). Exact certificates are limited to dn <= 48.

    >>> import bearingrs as br
    >>> from bearingrs.stability import stability
    >>> r = stability(br.examples.paper("fig4a"))     # acyclic: block-triangular shortcut
    >>> r.method, r.stable, round(r.min_nonzero_real_part, 6)
    ('block-triangular', True, 0.292893)
    """
    core = _core_formation(formation)
    raw = _core.stability_report(core, _as_tol(tol))
    notes: list[str] = []
    float_verdict = raw["verdict"]
    stable = {"stable": True, "unstable": False, "undecided": None}[float_verdict]
    verdict, certified, tolerance, reason = float_verdict, False, raw["tolerance"], raw["reason"]
    algebraic, semisimple = raw["zero_cluster"], raw["zero_semisimple"]
    geometric = raw["zero_geometric_multiplicity"]
    certificate = None
    if exact:
        certificate = certify_formation(formation, positions)
        verdict, certified, tolerance, reason = certificate.verdict, True, None, certificate.reason
        stable = certificate.stable
        algebraic = certificate.zero_algebraic_multiplicity
        geometric = certificate.zero_geometric_multiplicity
        semisimple = certificate.zero_semisimple
        disagree = (float_verdict == "stable" and not stable) or (float_verdict == "unstable" and stable)
        if disagree:
            notes.append(
                f"the floating-point verdict ({float_verdict}, tolerance {raw['tolerance']:.3e}) disagrees "
                "with the exact one: the formation is numerically delicate"
            )
        elif float_verdict == "undecided":
            notes.append("the floating-point verdict was undecided; the exact certificate settles it")
    z = raw["unstable_eigenvalue"]
    return StabilityReport(
        eigenvalues=raw["eigenvalues"],
        min_real_part=raw["min_real_part"],
        min_nonzero_real_part=raw["min_nonzero_real_part"],
        stable=stable,
        verdict=verdict,
        certified=certified,
        tolerance=tolerance,
        rtol=raw["rtol"],
        scale=raw["scale"],
        zero_algebraic_multiplicity=algebraic,
        zero_geometric_multiplicity=geometric,
        zero_semisimple=semisimple,
        near_imaginary_axis=raw["near_imaginary_axis"],
        acyclic=raw["acyclic"],
        method=raw["method"],
        reason=reason,
        unstable_eigenvalue=None if z is None else complex(z),
        unstable_eigenvector=raw["unstable_eigenvector"],
        float_verdict=float_verdict,
        float_tolerance=raw["tolerance"],
        certificate=certificate,
        notes=tuple(notes),
    )
