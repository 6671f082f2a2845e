"""A real 2-worker Dask LocalCluster with processes (started once for this module, a few seconds):
the atlas, its Parquet partitions and the explorer give the same results as in one process."""

import bearingrs as br
import pytest
from bearingrs.explore import explore

distributed = pytest.importorskip("dask.distributed")
pd = pytest.importorskip("pandas")


@pytest.fixture(scope="module")
def client():
    with (
        distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster,
        distributed.Client(cluster) as c,
    ):
        yield c


def test_atlas_on_two_workers_equals_synchronous(client, tmp_path):
    assert len(client.scheduler_info()["workers"]) == 2
    sync = br.atlas(4, 3, client="synchronous")
    pd.testing.assert_frame_equal(br.atlas(4, 3, client=client, partition_size=13), sync)
    if pytest.importorskip("pyarrow"):
        out = tmp_path / "a4d3.parquet"
        info = br.write_atlas(4, 3, out, client=client, partition_size=30, max_partitions=4)
        assert info["written"] == 4
        info = br.write_atlas(4, 3, out, client=client, partition_size=30)
        assert (info["skipped"], info["written"]) == (4, 4)
        pd.testing.assert_frame_equal(br.read_atlas(out), sync)


def test_explore_on_two_workers_equals_single_process(client):
    kw = {"n": (4, 5), "samples": 300, "seed": 11, "keep": 3, "coord_bound": 6}
    single = explore(**kw)
    for part in (300, 70):
        spread = explore(**kw, client=client, partition_size=part)
        assert spread.config == single.config
        for n in (4, 5):
            a, b = spread.per_n[n], single.per_n[n]
            assert a == b, (n, a, b)
            assert [c.sample for c in a.worst] == [c.sample for c in b.worst]
            assert [c.exact.verdict for c in a.worst] == [c.exact.verdict for c in b.worst]
    # real coordinates (no exact certificates) and Proposition 1 filter
    kw = {"n": 6, "samples": 200, "seed": 2, "keep": 2, "coord_bound": None, "require_proposition_1": True}
    assert explore(**kw, client=client, partition_size=64).per_n[6] == explore(**kw).per_n[6]


def test_explore_cli_scheduler(client, capsys):
    from bearingrs.cli import main

    args = ["explore", "--n", "4", "--samples", "120", "--seed", "5", "--keep", "2", "--no-progress", "--json"]
    assert main(args) == 0
    single = capsys.readouterr().out
    assert main(args + ["--scheduler", client.scheduler.address, "--partition-size", "50"]) == 0
    assert capsys.readouterr().out == single


def test_explore_client_validation(client):
    with pytest.raises(br.ParameterError):
        explore(n=4, samples=10, client="nope")
    with pytest.raises(br.ParameterError):
        explore(n=4, samples=10, client=client, partition_size=0)
    with pytest.raises(br.ParameterError):  # the configuration is checked before any task is sent
        explore(n=4, samples=10, min_out=3, max_out=2, client=client)
    with pytest.raises(br.ParameterError):
        br._core.explore_assemble(4, 2, 0, (5, 1, 1, 1, 1, 0, 0), [])  # counts do not add up
