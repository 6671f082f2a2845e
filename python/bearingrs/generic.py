"""Generic (combinatorial) bearing rigidity: is a graph bearing rigid for almost all positions?

A formation G(p) in R^d is infinitesimally bearing rigid when rank R_B(p) = dn - d - 1
(Zhao & Zelazo, CDC 2015, Definition 2 and Theorem 2(c); R_B = diag(P_gk/|e_k|) H̄, Lemma 1(a)).
The rank of R_B(p) takes its maximum, the *generic rank*, for almost all p, so rigidity is a
property of the graph for generic positions. Bearing rigidity is parallel rigidity, and by
Whiteley's theorem the generic rank is the rank of the (d, d+1) count matroid of the multigraph
that takes every edge d - 1 times: the largest edge set D with |D'| <= d|V(D')| - (d + 1) for all
nonempty D' ⊆ D. In R^2 this is Laman's count |D'| <= 2|V(D')| - 3.

Two independent computations, both in the Rust core:

* :func:`generic_rigidity` / :func:`is_generically_rigid`: a Lee–Streinu pebble game (exact);
* :func:`random_rank_mod_p`: the exact rank, modulo a random 48-bit prime, of an integer bearing
  rigidity matrix at a random integer realization (Monte Carlo with a one-sided, reported error
  bound).

Edge direction does not matter (the rows of R_B for (i, j) and (j, i) differ by a sign); repeated
and opposite edges collapse to one pair.

>>> from bearingrs.generic import is_generically_rigid
>>> square = [(0, 1), (1, 2), (2, 3), (3, 0)]
>>> is_generically_rigid(4, square, d=2), is_generically_rigid(4, square, d=3)
(False, True)
"""

from __future__ import annotations

from . import _core
from ._validation import as_edges

__all__ = [
    "DEFAULT_BOUND",
    "GenericRigidity",
    "ModularRank",
    "generic_rigidity",
    "is_generically_rigid",
    "random_rank_mod_p",
    "rigid_components",
]

#: Default coordinate bound N of :func:`random_rank_mod_p`: coordinates are uniform in 1..N.
DEFAULT_BOUND = 2**40


#: Pebble-game result (a frozen class defined in the Rust core); see `generic_rigidity`.
GenericRigidity = _core.GenericRigidity
#: Modular-rank result (a frozen class defined in the Rust core); see `random_rank_mod_p`.
ModularRank = _core.ModularRank


def generic_rigidity(n: int, edges, d: int = 2) -> GenericRigidity:
    """Pebble-game analysis of generic bearing rigidity in R^d.

    Runs the (k, l) = (d, d + 1) pebble game of Lee & Streinu on the multigraph with every
    unordered pair of ``edges`` taken d - 1 times (d - 1 = rank of the projector P_g).

    Parameters
    ----------
    n : number of agents (>= 2).
    edges : array-like of shape (m, 2), integer agent indices in 0..n-1, no self-loops.
    d : dimension (2 <= d <= 256).

    A bad n or d raises `ParameterError` (negative, not an int, or so large that the per-agent
    arrays cannot exist, e.g. 2**62); an n whose arrays would not fit in the memory available
    raises `ResourceLimitError` before anything is allocated; bad edges raise `FormationError`.

    Returns
    -------
    a `GenericRigidity` (frozen; ``g.rank`` and, for compatibility, ``g["rank"]``) with

    * ``rigid``: generically infinitesimally bearing rigid (``rank == expected_rank``);
    * ``rank``: generic rank of R_B (the number of independent edge copies);
    * ``expected_rank``: dn - d - 1 (paper, Theorem 2(c));
    * ``independent_copies``: int64 array, for each input edge how many of its d - 1 copies
      are independent of the edges before it (input order);
    * ``redundant_edges``: int64 array of the input edges with no independent copy (later
      duplicates or reversals of a pair included). Which edges are redundant depends on the order;
      removing all of them never changes the rank;
    * ``components``: the rigid components, the maximal vertex sets whose induced subgraph is
      generically bearing rigid, as sorted lists; an agent without edges is a singleton. Two
      components share at most one agent.

    >>> g = generic_rigidity(5, [(0, 1), (1, 2), (2, 0), (2, 3), (3, 4), (4, 2)])
    >>> g.rigid, g.rank, g.expected_rank
    (False, 6, 7)
    >>> g.components
    [[0, 1, 2], [2, 3, 4]]
    >>> k4 = [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)]
    >>> generic_rigidity(4, k4).redundant_edges.tolist()
    [5]
    """
    return _core.generic_rigidity(n, as_edges(edges), d)


def is_generically_rigid(n: int, edges, d: int = 2) -> bool:
    """Whether almost every realization of the graph in R^d is infinitesimally bearing rigid.

    The pebble game of :func:`generic_rigidity`; see it for the count and the input rules.

    >>> is_generically_rigid(3, [(0, 1), (1, 2), (2, 0)])
    True
    >>> is_generically_rigid(3, [(0, 1), (1, 2)], d=3)
    False
    """
    return _core.is_generically_rigid(n, as_edges(edges), d)


def rigid_components(n: int, edges, d: int = 2) -> list[list[int]]:
    """The maximal generically bearing rigid vertex sets (see :func:`generic_rigidity`).

    >>> rigid_components(4, [(0, 1), (1, 2), (2, 0), (2, 3)])
    [[0, 1, 2], [2, 3]]
    """
    return generic_rigidity(n, edges, d).components


def random_rank_mod_p(n: int, edges, d: int = 2, seed: int = 0, bound: int = DEFAULT_BOUND) -> ModularRank:
    """Rank of an integer bearing rigidity matrix at a random integer realization, exactly mod p.

    Coordinates are drawn uniformly from 1..``bound`` with a SplitMix64 generator seeded by
    ``seed``; the prime p is drawn uniformly from the primes in [2^47, 2^48) by an independent
    stream of the same seed (48 bits let the dense stage use 52-bit vector multiply-adds). The matrix W has, for each pair (i, j) with e = p_j - p_i and each
    a = 1..d-1, the row w_a = e_0 δ_a - e_a δ_0 (orthogonal to e) on agent j and -w_a on agent i,
    so its row space lies in that of R_B(p) (equal when no e_0 vanishes) and

        rank_p W <= rank W <= rank R_B(p) <= generic rank.

    Hence a result of dn - d - 1 *proves* generic rigidity; the only possible error is a rank that
    is too low, with probability at most ``failure_probability_bound`` =
    r/N + r log2(2N) / (47 · #primes in [2^47, 2^48)), r = min((d-1)·#pairs, dn-d-1), N = bound:
    Schwartz–Zippel for a nonzero r×r minor (degree <= r), plus the chance that p divides its
    nonzero value (Hadamard bound (2(N-1))^r).

    Returns a `ModularRank` (frozen; attribute or item access) with ``rank``,
    ``expected_rank``, ``rigid``, ``prime``, ``bound``, ``seed``, ``failure_probability_bound``
    and the integer ``positions`` (n, d) used. `seed` must be in 0..2**64 and `bound` in
    2..2**60 (else `ParameterError`).

    >>> r = random_rank_mod_p(4, [(0, 1), (1, 2), (2, 3), (3, 0)], d=3, seed=1)
    >>> r.rank, r.expected_rank, r.failure_probability_bound < 1e-11
    (8, 8, True)
    """
    return _core.random_rank_mod_p(n, as_edges(edges), d, seed, bound)
