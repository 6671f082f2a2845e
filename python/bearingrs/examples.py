"""The formations of the paper (Zhao & Zelazo, CDC 2015), with agents renumbered 0-based.

Fig. 4(a)/5(a) use the coordinates the paper states in Section IV-A, p = (-1, 1), (1, 1), (1, -1),
(-1, -1). Figs. 1, 4(b) and 5(b) have no stated coordinates; they are taken from the paper's TikZ
source (Fig. 4(b) draws the same square; Fig. 5(b) maps the TikZ points (0,4), (8/3,0), (0,0),
(-8/3,0) by the map x -> x/2 - (1, 1) that sends the TikZ square onto the stated one; its
coordinates are kept as exact Fractions, so `analyze(exact=True)` certifies the figure itself).

>>> import bearingrs as br
>>> br.examples.paper("fig5a").edges.tolist()
[[0, 3], [1, 0], [1, 2], [2, 3], [1, 3]]
"""

from __future__ import annotations

from fractions import Fraction

from .formation import Formation, FormationError

_SQUARE = [[-1.0, 1.0], [1.0, 1.0], [1.0, -1.0], [-1.0, -1.0]]
_TRIANGLE = [[-2.0, -1.0], [0.0, 2.0], [2.0, -1.0]]

_PAPER = {
    # Fig. 1(a): directed triangle 1->2->3->1; 1(b) is its point reflection (opposite bearings).
    "fig1a": (_TRIANGLE, [(0, 1), (1, 2), (2, 0)], "bearing-equivalent triangle with bearings g*"),
    "fig1b": ([[-x, -y] for x, y in _TRIANGLE], [(0, 1), (1, 2), (2, 0)], "the same triangle with bearings -g*"),
    "fig4a": (_SQUARE, [(0, 3), (0, 1), (1, 2), (2, 3), (1, 3)], "persistent and infinitesimally rigid"),
    "fig4b": (_SQUARE, [(0, 3), (1, 0), (1, 2), (2, 3)], "persistent, not rigid"),
    "fig5a": (_SQUARE, [(0, 3), (1, 0), (1, 2), (2, 3), (1, 3)], "infinitesimally rigid, not persistent"),
    "fig5b": (
        [[-1, 1], [Fraction(1, 3), -1], [-1, -1], [Fraction(-7, 3), -1]],
        [(0, 3), (0, 1), (2, 1), (2, 3)],
        "neither rigid nor persistent (agent 3's two out-edges are collinear)",
    ),
}

PAPER_FORMATIONS: tuple[str, ...] = tuple(_PAPER)


def paper(name: str) -> Formation:
    """The formation of the paper's figure `name`: one of "fig1a", "fig1b", "fig4a", "fig4b",
    "fig5a", "fig5b".

    >>> import bearingrs as br
    >>> br.examples.paper("fig4a")
    Formation(n=4, d=2, m=5, directed)
    """
    try:
        positions, edges, _ = _PAPER[name]
    except KeyError:
        raise FormationError(f"unknown paper formation {name!r}; choose one of {', '.join(_PAPER)}") from None
    return Formation(positions, edges)


def describe(name: str) -> str:
    """The paper's one-line characterisation of formation `name`."""
    if name not in _PAPER:
        raise FormationError(f"unknown paper formation {name!r}; choose one of {', '.join(_PAPER)}")
    return _PAPER[name][2]
