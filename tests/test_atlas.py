"""The digraph atlas: enumeration counts (OEIS A000273), float-rank cross-check of every row at
n = 3, Proposition 1 in R^2, and Dask LocalCluster (2 processes) = synchronous results."""

import bearingrs as br
import numpy as np
import pytest
from bearingrs import ParameterError, ResourceLimitError, reference
from bearingrs.digraph_atlas import ATLAS_COLUMNS, canonical_digraphs

pd = pytest.importorskip("pandas")


def test_class_counts_oeis_a000273():
    assert [canonical_digraphs(n).size for n in (2, 3, 4)] == [3, 16, 218]


def test_every_row_at_n3_matches_float_ranks():
    rng = np.random.default_rng(0)
    for d in (2, 3):
        t = br.atlas(3, d, client="synchronous")
        assert list(t.columns) == list(ATLAS_COLUMNS) and len(t) == 16
        for row in t.itertuples():
            p = rng.standard_normal((3, d))
            e = np.array(row.edges, dtype=np.int64).reshape(-1, 2)
            if len(e):
                nr = 3 * d - reference.numerical_rank(reference.rigidity_matrix(p, e))
                nl = 3 * d - reference.numerical_rank(reference.bearing_laplacian(p, e))
            else:
                nr = nl = 3 * d
            assert (row.rigidity_nullity, row.laplacian_nullity) == (nr, nl), row.edges
            assert row.generically_persistent == (nr == nl)
            assert row.generically_rigid == (nr == d + 1)
            assert row.m == len(row.edges)


def test_proposition_1_in_the_plane_n4():
    t = br.atlas(4, 2, client="synchronous")
    assert len(t) == 218
    prop1 = t[t.max_out_degree <= 2]
    assert prop1.generically_persistent.all()
    # out-degree <= 1 is persistent in every dimension
    t3 = br.atlas(4, 3, client="synchronous")
    assert t3[t3.max_out_degree <= 1].generically_persistent.all()
    # acyclic column: the directed 4-cycle is not acyclic, a transitive tournament is
    assert not t.loc[t.edges.map(len) == 0, "generically_rigid"].any()
    s = br.atlas_summary(t)
    assert s.loc["total", "classes"] == 218 and s.loc["total", "rigid_out_degree_le_2_not_persistent"] == 0


def test_local_cluster_equals_synchronous():
    # client=None: an embedded LocalCluster with 2 worker processes (one cluster start, a few s)
    pytest.importorskip("dask.distributed")
    sync = br.atlas(4, 2, client="synchronous", batch_size=50)
    pd.testing.assert_frame_equal(sync, br.atlas(4, 2, batch_size=17))


class _InlineClient:
    """Duck-typed stand-in for dask.distributed.Client (map/gather), to test the client path."""

    def __init__(self):
        self.tasks = 0

    def map(self, f, items, pure=True):
        self.tasks += len(items)
        return [f(x) for x in items]

    def gather(self, futures):
        return futures


def test_user_client_path_and_batch_independence():
    c = _InlineClient()
    t = br.atlas(4, 3, client=c, batch_size=10)
    assert c.tasks == 22
    pd.testing.assert_frame_equal(t, br.atlas(4, 3, client="synchronous", batch_size=1000))


def test_acyclic_and_validation():
    t = br.atlas(3, 2, client="synchronous")
    cyc = t[
        t.edges.map(
            lambda e: sorted(e) == [(0, 1), (1, 2), (2, 0)] or len(e) == 3 and not any((j, i) in e for i, j in e)
        )
    ]
    assert set(cyc.acyclic) == {True, False}  # the directed triangle and the transitive one
    # acyclic digraphs up to isomorphism: 6 on 3 nodes, 31 on 4 (OEIS A003087)
    assert int(t.acyclic.sum()) == 6
    assert int(br.atlas(4, 2, client="synchronous").acyclic.sum()) == 31
    with pytest.raises(ParameterError):
        br.atlas(1, 2, client="synchronous")
    with pytest.raises(ResourceLimitError):
        br.atlas(6, 2, client="synchronous")
    with pytest.raises(ParameterError):
        br.atlas(3, 1, client="synchronous")
    with pytest.raises(ParameterError):
        br.atlas(3, 2, client="nope")
    with pytest.raises(ParameterError):
        br.atlas(3, 2, client="synchronous", batch_size=0)


def test_cli_atlas(tmp_path, capsys):
    from bearingrs.cli import main

    out = tmp_path / "a.csv"
    assert main(["atlas", "--n", "3", "--d", "2", "--synchronous", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "16 classes" in text and "total" in text
    assert len(pd.read_csv(out)) == 16
    assert main(["atlas", "--n", "7", "--synchronous"]) == 2
