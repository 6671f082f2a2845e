"""PyRigi interop (optional: ``pip install bearingrs[pyrigi]``, Python >= 3.11).

PyRigi studies bar-and-joint (distance) frameworks. In R^2 infinitesimal bearing rigidity and
infinitesimal distance rigidity are equivalent (a planar bearing constraint is a distance
constraint turned by 90 degrees: R_B and the distance rigidity matrix have equal rank up to the
d + 1 versus 3 trivial motions), so `Framework.is_inf_rigid()` cross-checks
`Formation.is_infinitesimally_rigid()` there; in R^3 and higher the notions differ.

PyRigi frameworks are undirected: `to_pyrigi` keeps each pair of a formation once (a directed
formation loses its orientations), `from_pyrigi` returns an undirected `Formation` with agent k
at vertex ``list(framework.graph.nodes)[k]``.
"""

from __future__ import annotations

from ._core import FormationError

__all__ = ["from_pyrigi", "to_pyrigi"]


def _pyrigi():
    try:
        import pyrigi
    except ImportError:
        raise ImportError(
            "PyRigi is an optional extra: pip install 'bearingrs[pyrigi]' (needs Python >= 3.11)"
        ) from None
    return pyrigi


def to_pyrigi(f, labels=None):
    """A `pyrigi.Framework` on the formation's pairs (vertices 0..n-1, or ``labels[k]``) at its
    positions."""
    pyrigi = _pyrigi()
    names = list(range(f.n)) if labels is None else list(labels)
    if len(names) != f.n or len(set(names)) != f.n:
        raise FormationError(f"labels must be {f.n} distinct vertex labels")
    pairs = {tuple(sorted((int(i), int(j)))) for i, j in f.edges.tolist()}
    graph = pyrigi.Graph()
    graph.add_nodes_from(names)
    graph.add_edges_from((names[i], names[j]) for i, j in sorted(pairs))
    return pyrigi.Framework(graph, {names[k]: [float(x) for x in f.positions[k]] for k in range(f.n)})


def from_pyrigi(framework, *, return_labels: bool = False):
    """An undirected `Formation` from a `pyrigi.Framework` (numerical realization); with
    ``return_labels=True`` also the vertex list (agent k = vertex labels[k])."""
    from .formation import Formation

    _pyrigi()
    try:
        graph = framework.graph
        realization = framework.realization(as_points=True, numerical=True)
    except AttributeError:
        raise FormationError(f"expected a pyrigi.Framework, got {type(framework).__name__}") from None
    nodes = list(graph.nodes)
    index = {v: k for k, v in enumerate(nodes)}
    f = Formation.undirected([realization[v] for v in nodes], [(index[u], index[v]) for u, v in graph.edges])
    return (f, nodes) if return_labels else f
