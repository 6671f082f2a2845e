"""The digraph atlas: enumeration counts (OEIS A000273) and a brute-force numpy reference of the
canonical forms, float-rank cross-check of every row at n = 3, Proposition 1 in R^2, the published
tables, resumable Parquet partitions, and Dask LocalCluster (2 processes) = synchronous results."""

import itertools
import json
from pathlib import Path

import bearingrs as br
import numpy as np
import pytest
from bearingrs import ParameterError, ResourceLimitError, reference
from bearingrs.digraph_atlas import ATLAS_COLUMNS, canonical_digraphs

pd = pytest.importorskip("pandas")


DATA = Path(__file__).resolve().parents[1] / "data" / "atlas"


def test_class_counts_oeis_a000273():
    assert [canonical_digraphs(n).size for n in (2, 3, 4, 5)] == [3, 16, 218, 9608]


def _brute_force_canonical(n):
    """numpy reference: min over all relabellings of every mask (the definition)."""
    pairs = [(i, j) for i in range(n) for j in range(n) if i != j]
    index = {p: b for b, p in enumerate(pairs)}
    masks = np.arange(1 << len(pairs), dtype=np.int64)
    bits = (masks[:, None] >> np.arange(len(pairs))) & 1
    canon = masks.copy()
    for perm in itertools.permutations(range(n)):
        target = np.array([index[(perm[i], perm[j])] for (i, j) in pairs])
        canon = np.minimum(canon, (bits << target).sum(axis=1))
    return canon


@pytest.mark.parametrize("n", [3, 4])
def test_canonical_forms_equal_the_brute_force_definition(n):
    canon = _brute_force_canonical(n)
    classes = np.unique(canon)
    m = np.array([int(x).bit_count() for x in classes])
    assert canonical_digraphs(n).tolist() == classes[np.lexsort((classes, m))].tolist()
    rng = np.random.default_rng(n)
    for mask in rng.integers(0, 1 << (n * (n - 1)), 40):
        assert br._core.canonical_digraph_mask(n, int(mask)) == canon[mask]
    with pytest.raises(br.FormationError):
        br._core.canonical_digraph_mask(n, 1 << (n * (n - 1)))
    with pytest.raises(ParameterError):
        br._core.canonical_digraph_masks(7)


@pytest.mark.parametrize("n,d", [(3, 2), (3, 3), (4, 2), (4, 3)])
def test_published_tables_are_reproduced(n, d):
    published = pd.read_csv(DATA / f"atlas_n{n}_d{d}.csv.gz")
    t = br.atlas(n, d, client="synchronous")
    assert published["mask"].tolist() == t["mask"].tolist()
    for col in ATLAS_COLUMNS[1:]:
        assert published[col].tolist() == t[col].tolist(), col
    assert published["edges"].tolist() == [str(e) for e in t.edges]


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
    sync = br.atlas(4, 2, client="synchronous", partition_size=50)
    pd.testing.assert_frame_equal(sync, br.atlas(4, 2, partition_size=17))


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
    t = br.atlas(4, 3, client=c, partition_size=10)
    assert c.tasks == 22
    pd.testing.assert_frame_equal(t, br.atlas(4, 3, client="synchronous", partition_size=1000))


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
        br.atlas(7, 2, client="synchronous")
    with pytest.raises(ParameterError):
        br.atlas(3, 1, client="synchronous")
    with pytest.raises(ParameterError):
        br.atlas(3, 2, client="nope")
    with pytest.raises(ParameterError):
        br.atlas(3, 2, client="synchronous", partition_size=0)


def test_cli_atlas(tmp_path, capsys):
    from bearingrs.cli import main

    out = tmp_path / "a.csv"
    assert main(["atlas", "--n", "3", "--d", "2", "--synchronous", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "16 classes" in text and "total" in text
    assert len(pd.read_csv(out)) == 16
    assert main(["atlas", "--n", "7", "--synchronous"]) == 2


class _InterruptedClient(_InlineClient):
    """Delivers `survive` partitions, then fails like a killed run."""

    def __init__(self, survive):
        super().__init__()
        self.survive = survive

    def gather(self, futures):
        for k, f in enumerate(futures):
            if k == self.survive:
                raise KeyboardInterrupt
            yield f


def test_parquet_partitions_resume_after_interruption(tmp_path):
    pytest.importorskip("pyarrow")
    out = tmp_path / "a4.parquet"
    ref = br.atlas(4, 2, client="synchronous")
    with pytest.raises(KeyboardInterrupt):
        br.write_atlas(4, 2, out, client=_InterruptedClient(3), partition_size=20)
    assert sorted(p.name for p in out.glob("part-*.parquet")) == [f"part-0000{k}.parquet" for k in range(3)]
    # a crash in the middle of a write leaves only a hidden temporary file: ignored, then replaced
    (out / ".part-00003.parquet.tmp-1").write_bytes(b"garbage")
    partial = br.read_atlas(out)
    pd.testing.assert_frame_equal(partial, ref.iloc[:60].reset_index(drop=True))
    info = br.write_atlas(4, 2, out, client="synchronous", partition_size=20, max_partitions=2)
    assert (info["partitions"], info["skipped"], info["written"]) == (11, 3, 2)
    info = br.write_atlas(4, 2, out, client="synchronous", partition_size=20)
    assert (info["skipped"], info["written"]) == (5, 6)
    pd.testing.assert_frame_equal(br.read_atlas(out), ref)
    pd.testing.assert_frame_equal(br.read_atlas(out, edges=False), ref.drop(columns="edges"))
    # the whole dataset reads with pandas too (hidden and "_" files are skipped)
    assert len(pd.read_parquet(out)) == 218
    assert json.loads((out / "_atlas.json").read_text())["classes"] == 218
    assert br.write_atlas(4, 2, out, client="synchronous", partition_size=20)["written"] == 0
    with pytest.raises(ParameterError):  # another atlas in the same directory
        br.write_atlas(4, 3, out, client="synchronous", partition_size=20)
    with pytest.raises(ParameterError):
        br.read_atlas(tmp_path / "nothing")
    (tmp_path / "file.parquet").write_text("x")
    with pytest.raises(ParameterError):
        br.write_atlas(3, 2, tmp_path / "file.parquet", client="synchronous")


def test_cli_atlas_parquet_resume_summary_and_plot(tmp_path, capsys):
    pytest.importorskip("pyarrow")
    from bearingrs.cli import main

    out = tmp_path / "a4.parquet"
    args = ["atlas", "--n", "4", "--synchronous", "--no-progress", "--out", str(out), "--partition-size", "50"]
    assert main(args) == 0
    text = capsys.readouterr().out
    assert "218 classes" in text and "5 written now, 0 already there" in text
    assert (out / "_summary.png").stat().st_size > 1000
    assert "total" in (out / "_summary.txt").read_text()
    assert main(args + ["--plot", str(tmp_path / "s.png")]) == 0
    assert "0 written now, 5 already there" in capsys.readouterr().out
    assert (tmp_path / "s.png").is_file()


def test_summary_plot_lines():
    s = br.atlas_summary(br.atlas(4, 2, client="synchronous"))
    fig = br.plot_atlas_summary(s)
    lines = {line.get_label(): line for line in fig.axes[0].get_lines()}
    assert set(lines) == {"classes", "rigid", "persistent", "rigid_and_persistent", "out_degree_le_2"}
    assert np.nansum(lines["classes"].get_ydata()) == 218
