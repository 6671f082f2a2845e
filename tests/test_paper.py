"""The paper's Section IV-A, exactly, and the other example formations."""

import bearingrs as br
import numpy as np
import pytest

SQUARE = np.array([[-1.0, 1.0], [1.0, 1.0], [1.0, -1.0], [-1.0, -1.0]])
# Columns of the paper's Null(R_B) display for Figs. 4(a) and 5(a).
PAPER_NULL_RB = np.array(
    [[1, 0, -1], [0, 1, 1], [1, 0, 1], [0, 1, 1], [1, 0, 1], [0, 1, -1], [1, 0, -1], [0, 1, -1]], float
)
PAPER_EXTRA_NULL_LB = np.array([0, 2, -1, 1, -2, 0, 0, 0], float)


def same_span(basis, vectors, tol=1e-10):
    """Both have the same column span: equal dimension and vectors inside span(basis)."""
    if basis.shape[1] != np.linalg.matrix_rank(vectors):
        return False
    residual = vectors - basis @ (basis.T @ vectors)
    return np.linalg.norm(residual) < tol * max(1.0, np.linalg.norm(vectors))


def test_paper_coordinates_are_the_stated_ones():
    for name in ("fig4a", "fig5a"):
        np.testing.assert_array_equal(br.examples.paper(name).positions, SQUARE)
    # Figs. 4(a) and 5(a) differ only in the direction of the edge between agents 1 and 2.
    a, b = (set(map(tuple, br.examples.paper(x).edges.tolist())) for x in ("fig4a", "fig5a"))
    assert a - b == {(0, 1)} and b - a == {(1, 0)}


@pytest.mark.parametrize(
    "name, rank_rb, rank_lb, rigid, persistent, prop1",
    [
        ("fig4a", 5, 5, True, True, True),
        ("fig4b", 4, 4, False, True, True),
        ("fig5a", 5, 4, True, False, False),
        ("fig5b", 4, 3, False, False, False),
    ],
)
def test_section_iv_verdicts(name, rank_rb, rank_lb, rigid, persistent, prop1):
    f = br.examples.paper(name)
    a = f.analyze()
    assert (a.rigidity_rank, a.laplacian_rank) == (rank_rb, rank_lb)
    assert (a.infinitesimally_rigid, a.persistent) == (rigid, persistent)
    assert f.satisfies_proposition_1() == prop1
    assert not a.ambiguous
    # The decisions are far from the cut: every kept singular value is O(1), every dropped one
    # is rounding noise.
    for decision in (a.rigidity, a.laplacian):
        assert decision.smallest_kept > 1e-3
        assert decision.largest_dropped is None or decision.largest_dropped < 1e-12


def test_null_spaces_of_fig4a_and_fig5a_are_the_papers():
    for name in ("fig4a", "fig5a"):
        a = br.examples.paper(name).analyze()
        assert a.rigidity_null_space.shape == (8, 3)
        assert same_span(a.rigidity_null_space, PAPER_NULL_RB)
        assert same_span(a.trivial_motions, PAPER_NULL_RB)
    a4 = br.examples.paper("fig4a").analyze()
    assert same_span(a4.laplacian_null_space, PAPER_NULL_RB)
    a5 = br.examples.paper("fig5a").analyze()
    assert same_span(a5.laplacian_null_space, np.column_stack([PAPER_NULL_RB, PAPER_EXTRA_NULL_LB]))
    # ... and the extra vector is a genuine equilibrium that is not bearing equivalent.
    lb = br.examples.paper("fig5a").bearing_laplacian()
    assert np.abs(lb @ PAPER_EXTRA_NULL_LB).max() < 1e-14
    assert np.abs(br.examples.paper("fig5a").rigidity_matrix() @ PAPER_EXTRA_NULL_LB).max() > 0.1


def test_fig1_triangles_are_bearing_equivalent_with_opposite_bearings():
    fa, fb = br.examples.paper("fig1a"), br.examples.paper("fig1b")
    assert fa.is_bearing_equivalent(fb.positions) and fb.is_bearing_equivalent(fa.positions)
    np.testing.assert_allclose(fa.bearings(), -fb.bearings(), atol=1e-15)
    moved = fa.positions.copy()
    moved[1] += [0.3, 0.0]
    assert not fa.is_bearing_equivalent(moved)


def test_proposition_1_remark_points_at_fig5b():
    # The paper's remark names Fig. 5(a), but the collinear out-edges are those of agent 3 in 5(b).
    assert br.examples.paper("fig5b").proposition_1_violations() == [2]
    assert br.examples.paper("fig5a").proposition_1_violations() == [1]  # agent 2: three out-edges


def test_unknown_example_name():
    with pytest.raises(br.FormationError, match="fig4a"):
        br.examples.paper("fig9")
