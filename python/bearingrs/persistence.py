"""Generic bearing persistence of a directed sensing graph: persistent for almost all positions?

A directed formation is bearing persistent when Null(L_B) = Null(R_B) (Zhao & Zelazo, CDC 2015,
Definition 3; [L_B]_ij = -P_{g_ij} for (i, j) in E, [L_B]_ii = sum over out-neighbours of P_{g_ij},
P_g = I - g g^T). The blocks P_g are rational in the positions, so the ranks of L_B and R_B are
maximal for almost all positions; Null(R_B) ⊆ Null(L_B) always, and the digraph is *generically
persistent* when the generic ranks agree. The *defect* dim Null(L_B) - dim Null(R_B) (generic) is
zero exactly then.

The Rust core decides it by exact ranks modulo random 62-bit primes at random integer positions
(the machinery of :func:`bearingrs.generic.random_rank_mod_p`): block row i of L_B times
M_i = prod_j |e_ij|^2 is an integer matrix of the same rank. The generic rank of R_B is known
exactly (pebble game), the computed rank of L_B can only be too low, so ``persistent=True`` is a
proof and ``persistent=False`` is wrong with probability at most ``failure_probability_bound``
(Schwartz–Zippel plus the chance that the prime divides a minor, raised to the number of trials).

For a non-persistent digraph the report names the agents whose out-neighbourhoods carry the
defect (adding the rows of their own out-edges to L_B raises its rank) and a **greedy** repair:
edge reversals or additions, one at a time, each the one that lowers the defect most at the
witnessing positions (reversals preferred on ties), falling back to making an edge two-way (an
undirected graph is always persistent). It is small, not minimum; the repaired digraph is
certified persistent.

>>> import bearingrs as br
>>> fig5a = [(0, 3), (1, 0), (1, 2), (2, 3), (1, 3)]    # agent 1 looks at three agents
>>> br.is_generically_persistent(4, fig5a, d=2)
False
>>> r = br.generic_persistence(4, fig5a, d=2)
>>> r.rigid, r.defect, r.defect_agents, r.repair
(True, 1, [1], [('reverse', 1, 0)])
"""

from __future__ import annotations

from . import _core
from ._validation import as_edges

__all__ = ["DEFAULT_TRIALS", "GenericPersistence", "generic_persistence", "is_generically_persistent"]

#: Default number of independent trials (random positions and prime); at most MAX_PERSISTENCE_TRIALS.
DEFAULT_TRIALS = 4
#: Default coordinate bound: coordinates are uniform in 1..2**40.
DEFAULT_BOUND = 2**40

#: The report (a frozen class defined in the Rust core); see `generic_persistence`.
GenericPersistence = _core.GenericPersistence


def generic_persistence(
    n: int,
    edges,
    d: int = 2,
    *,
    seed: int = 0,
    bound: int = DEFAULT_BOUND,
    trials: int = DEFAULT_TRIALS,
    repair: bool = True,
) -> GenericPersistence:
    """Generic bearing persistence of the digraph (n, edges) in R^d, with a diagnosis.

    Parameters
    ----------
    n : number of agents (>= 2).
    edges : (m, 2) integer array-like of directed edges (i, j) = "agent i measures j", no
        self-loops; repeated edges collapse, (i, j) and (j, i) are two edges.
    d : dimension, 2 <= d <= 256.
    seed : seed of the random positions and primes (0..2**64 - 1).
    bound : coordinates are drawn from 1..bound (2..2**60).
    trials : independent trials, 1..MAX_PERSISTENCE_TRIALS (the loop stops at the first trial
        that proves persistence).
    repair : compute the greedy repair of a non-persistent digraph (only when d·n <=
        MAX_REPAIR_COLUMNS = 256; otherwise ``repair`` is None).

    Bad n, d, seed, bound or trials raise `ParameterError`; an n too large for memory raises
    `ResourceLimitError` before allocating; bad edges raise `FormationError`.

    Returns
    -------
    a `GenericPersistence` (frozen; attribute or item access) with ``rigidity_rank`` (generic
    rank of R_B, exact), ``laplacian_rank`` (of L_B, a lower bound that is generic with
    probability >= 1 - failure_probability_bound), ``rigidity_nullity``, ``laplacian_nullity``,
    ``defect`` (their difference), ``rigid``, ``persistent``, ``defect_agents``,
    ``failure_probability_bound`` (0 when persistence is proved), ``repair`` (a list of
    ("reverse" | "add", i, j); empty when persistent), ``repaired_edges``, the witnessing
    ``positions`` and ``prime``, and ``trials`` used.

    >>> r = generic_persistence(4, [(0, 3), (0, 1), (1, 2), (2, 3), (1, 3)])    # paper, Fig. 4(a)
    >>> r.persistent, r.rigid, r.failure_probability_bound
    (True, True, 0.0)
    """
    return _core.generic_persistence(n, as_edges(edges), d, seed, bound, trials, bool(repair))


def is_generically_persistent(n: int, edges, d: int = 2, *, seed: int = 0, trials: int = DEFAULT_TRIALS) -> bool:
    """Whether almost every realization of the digraph in R^d is bearing persistent.

    :func:`generic_persistence` without the repair. In R^2 every digraph with at most two
    out-edges per agent is (Proposition 1 of the paper: generic positions are non-collinear).

    >>> is_generically_persistent(4, [(0, 3), (0, 1), (2, 1), (2, 3)])    # Fig. 5(b), generic positions
    True
    """
    return generic_persistence(n, edges, d, seed=seed, trials=trials, repair=False).persistent
