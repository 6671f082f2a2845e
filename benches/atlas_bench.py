"""Throughput of the digraph atlas and of the explorer on Dask (1 and 2 workers), and the per-class
cost of the atlas's exact modular ranks against a vectorised numpy float rank.

    python benches/atlas_bench.py [--out benches/results/atlas] [--classes 100000] [--explore-samples 20000]

Build optimised first (the dev profile leaves the crate unoptimised), e.g.
`maturin develop --release` or `CARGO_PROFILE_DEV_OPT_LEVEL=3 maturin develop`.

Measured:
- enumeration: `canonical_digraphs(n)` for n = 5, 6 (Rust, rayon over both cores);
- atlas throughput (classes/s): a fixed random sample of `--classes` n = 6 classes (seed 0) and
  all 9 608 n = 5 classes, in R^2, on a `LocalCluster` of 1 and 2 worker processes (one thread
  each; every partition is one Rust call on one thread), cluster start-up excluded; scaling
  efficiency = (rate with 2 workers) / (2 x rate with 1 worker); also in-process (rayon);
- explorer (samples/s): `explore(n=6, d=2, samples, client=...)` on 1 and 2 workers, and in-process;
- per-class cost, single thread, same n = 6 classes: `_core.atlas_rows(parallel=False)` (pebble
  game + modular ranks of L_B and R~, exact verdicts) against numpy: R_B and L_B of every class
  built at one random float realization, stacked, and `np.linalg.matrix_rank` (batched SVD) of
  both stacks (float verdicts, no certificate); the numpy BLAS pinned to one thread.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np
from bearingrs.digraph_atlas import canonical_digraphs
from bearingrs.explore import explore


def _sample_classes(n: int, count: int, seed: int = 0) -> np.ndarray:

    masks = canonical_digraphs(n)
    if count >= len(masks):
        return masks
    rng = np.random.default_rng(seed)
    return np.sort(rng.choice(masks, size=count, replace=False))


def numpy_float_ranks(n: int, d: int, masks: np.ndarray, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Float ranks of R_B and L_B of every mask at one random realization each (vectorised)."""
    pairs = [(i, j) for i in range(n) for j in range(n) if i != j]
    k = len(pairs)
    src = np.array([i for i, _ in pairs])
    dst = np.array([j for _, j in pairs])
    rng = np.random.default_rng(seed)
    b = len(masks)
    p = rng.standard_normal((b, n, d))
    e = p[:, dst] - p[:, src]  # (b, k, d)
    e /= np.linalg.norm(e, axis=2, keepdims=True)
    proj = np.eye(d) - e[..., :, None] * e[..., None, :]  # (b, k, d, d)
    bits = ((masks[:, None] >> np.arange(k)) & 1).astype(float)  # (b, k)
    proj = proj * bits[:, :, None, None]
    h = np.zeros((k, n))
    h[np.arange(k), src] = -1.0
    h[np.arange(k), dst] = 1.0
    s = np.zeros((k, n))
    s[np.arange(k), src] = 1.0
    # R~ = diag(P_k) (H (x) I): (b, k d, n d); rows of absent edges are zero
    r = np.einsum("kj,bkxy->bkxjy", h, proj).reshape(b, k * d, n * d)
    # L_B block (i, j) = sum_k S[k, i] (-H[k, j]) P_k ... = sum over out-edges of i of P (q_i - q_j)
    lap = np.einsum("ki,kj,bkxy->bixjy", s, -h, proj).reshape(b, n * d, n * d)
    return np.linalg.matrix_rank(r), np.linalg.matrix_rank(lap)


def _warm() -> None:
    """Imports a worker needs (the atlas tasks build pandas frames), run once before timing."""
    import bearingrs.digraph_atlas  # noqa: F401
    import bearingrs.explore  # noqa: F401
    import pandas  # noqa: F401


def _rate(count: int, seconds: float) -> float:
    return count / seconds if seconds > 0 else float("inf")


def bench_atlas_workers(masks_by_n: dict, d: int, workers: int) -> dict:
    from bearingrs import digraph_atlas
    from dask.distributed import Client, LocalCluster

    out = {}
    with (
        LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None) as cluster,
        Client(cluster) as client,
    ):
        client.run(_warm)  # imports (pandas included) outside the timing
        for n, masks in masks_by_n.items():
            parts = {k: masks[k : k + 1024] for k in range(0, len(masks), 1024)}
            got = []
            t0 = time.perf_counter()
            digraph_atlas._run(n, d, client, parts, lambda k, f: got.append(len(f)))
            dt = time.perf_counter() - t0
            assert sum(got) == len(masks)
            out[n] = {"classes": len(masks), "seconds": dt, "classes_per_s": _rate(len(masks), dt)}
    return out


def bench_explore(samples: int, client) -> dict:

    t0 = time.perf_counter()
    r = explore(n=6, d=2, samples=samples, seed=0, keep=5, client=client, partition_size=max(1, samples // 16))
    dt = time.perf_counter() - t0
    return {"samples": samples, "seconds": dt, "samples_per_s": _rate(samples, dt), "accepted": r.per_n[6].accepted}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="benches/results/atlas")
    ap.add_argument("--classes", type=int, default=100000)
    ap.add_argument("--explore-samples", type=int, default=20000)
    args = ap.parse_args()

    from bearingrs import _core
    from dask.distributed import Client, LocalCluster
    from threadpoolctl import threadpool_limits

    res: dict = {"machine": {"cpus": os.cpu_count(), "python": platform.python_version()}}
    enum = {}
    for n in (5, 6):
        t0 = time.perf_counter()
        c = canonical_digraphs(n)
        enum[n] = {"classes": int(len(c)), "seconds": time.perf_counter() - t0}
    res["enumeration"] = enum
    print("enumeration", enum, flush=True)

    m6 = _sample_classes(6, args.classes)
    m5 = canonical_digraphs(5)
    masks_by_n = {6: m6, 5: m5}

    # per-class cost, one thread
    t0 = time.perf_counter()
    rows = _core.atlas_rows(6, 2, m6, seed=0, bound=2**40, trials=4, parallel=False)
    t_rust = time.perf_counter() - t0
    with threadpool_limits(1):
        t0 = time.perf_counter()
        rr, rl = numpy_float_ranks(6, 2, m6)
        t_np = time.perf_counter() - t0
    agree = float(np.mean((12 - rr == rows["rigidity_nullity"]) & (12 - rl == rows["laplacian_nullity"])))
    res["per_class"] = {
        "n": 6,
        "d": 2,
        "classes": int(len(m6)),
        "rust_exact_us": 1e6 * t_rust / len(m6),
        "numpy_float_us": 1e6 * t_np / len(m6),
        "numpy_over_rust": t_np / t_rust,
        "float_and_exact_nullities_agree": agree,
    }
    print("per class", res["per_class"], flush=True)

    # in-process (rayon, both cores)
    t0 = time.perf_counter()
    _core.atlas_rows(6, 2, m6, seed=0, bound=2**40, trials=4, parallel=True)
    dt = time.perf_counter() - t0
    res["atlas_in_process"] = {"classes": int(len(m6)), "seconds": dt, "classes_per_s": _rate(len(m6), dt)}

    atl = {w: bench_atlas_workers(masks_by_n, 2, w) for w in (1, 2)}
    res["atlas_dask"] = {str(w): {str(n): v for n, v in by_n.items()} for w, by_n in atl.items()}
    res["atlas_scaling_efficiency"] = {
        str(n): atl[2][n]["classes_per_s"] / (2 * atl[1][n]["classes_per_s"]) for n in masks_by_n
    }
    print("atlas", res["atlas_dask"], res["atlas_scaling_efficiency"], flush=True)

    ex = {"in_process": bench_explore(args.explore_samples, None)}
    for w in (1, 2):
        with (
            LocalCluster(n_workers=w, threads_per_worker=1, processes=True, dashboard_address=None) as cluster,
            Client(cluster) as client,
        ):
            client.run(_warm)
            ex[str(w)] = bench_explore(args.explore_samples, client)
    ex["scaling_efficiency"] = ex["2"]["samples_per_s"] / (2 * ex["1"]["samples_per_s"])
    res["explore"] = ex
    print("explore", ex, flush=True)

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "atlas_bench.json").write_text(json.dumps(res, indent=2))
    print(f"written {out / 'atlas_bench.json'}")


if __name__ == "__main__":
    main()
