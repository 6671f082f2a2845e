"""Generic ranks at scale: the pebble game and the modular rank against PyRigi's ``is_rigid``.

Graphs (R^2): random Laman graphs by Henneberg moves (type I, or type II with probability 1/2,
the moves of ``bearingrs.generate.henneberg``; built here in O(n) since that generator scans all
earlier agents per move) in construction order, the same edges shuffled, undirected kNN graphs
(``bearingrs.generate.knn``, k = 4), and a square grid with both diagonals in every cell (rigid,
twice over-braced; its edges shuffled: ``grid_shuffled``, n rounded down to a square). Every measurement runs in a fresh subprocess (peak RSS =
``ru_maxrss`` of that process, graph construction included) with a timeout.

    python benches/generic_ranks.py --out benches/results/generic-ranks 1000 3000 10000 30000 100000

Build with ``maturin develop --release`` (or ``pip install .``) first.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

FAMILIES = ("henneberg", "henneberg_shuffled", "knn4", "grid_shuffled")
OPS = ("is_generically_rigid", "generic_rigidity", "random_rank_mod_p", "pyrigi_is_rigid")


def henneberg_edges(n: int, seed: int = 0) -> np.ndarray:
    """Random Laman graph by Henneberg type I / II moves (split probability 1/2), O(n)."""
    rng = np.random.default_rng(seed)
    pairs = [(0, 1)]
    for v in range(2, n):
        if v >= 3 and rng.random() < 0.5:
            k = int(rng.integers(len(pairs)))
            a, b = pairs[k]
            pairs[k] = pairs[-1]
            pairs.pop()
            c = int(rng.integers(v - 2))
            for x in sorted((a, b)):  # the c-th agent of 0..v-1 other than a, b
                if c >= x:
                    c += 1
            pairs += [(a, v), (b, v), (c, v)]
        else:
            a, b = rng.choice(v, size=2, replace=False).tolist()
            pairs += [(a, v), (b, v)]
    return np.array(pairs, dtype=np.int64)


def grid_edges(side: int) -> np.ndarray:
    """A side x side grid with its four sides and both diagonals in every cell."""
    idx = np.arange(side * side).reshape(side, side)
    blocks = [
        (idx[:, :-1], idx[:, 1:]),
        (idx[:-1], idx[1:]),
        (idx[:-1, :-1], idx[1:, 1:]),
        (idx[:-1, 1:], idx[1:, :-1]),
    ]
    return np.concatenate([np.stack([a.ravel(), b.ravel()], 1) for a, b in blocks])


def graph(family: str, n: int) -> np.ndarray:
    if family == "henneberg":
        return henneberg_edges(n)
    if family == "henneberg_shuffled":
        e = henneberg_edges(n)
        return e[np.random.default_rng(1).permutation(len(e))]
    if family == "grid_shuffled":
        e = grid_edges(math.isqrt(n))
        return e[np.random.default_rng(1).permutation(len(e))]
    if family == "knn4":
        import bearingrs as br

        return np.asarray(br.generate.knn(n, 4, seed=0, directed=False).edges)
    raise ValueError(family)


def child(family: str, n: int, op: str) -> dict:
    import resource

    import bearingrs.generic as gen  # imports are not timed (for either library)

    if family == "grid_shuffled":
        n = math.isqrt(n) ** 2
    edges = graph(family, n)
    t = time.perf_counter()
    if op == "pyrigi_is_rigid":
        from pyrigi import Graph

        g = Graph([(int(i), int(j)) for i, j in edges])
        g.add_vertices(range(n))
        t = time.perf_counter()  # PyRigi's graph construction (networkx) is not timed
        value = bool(g.is_rigid(dim=2))
    else:
        if op == "is_generically_rigid":
            value = bool(gen.is_generically_rigid(n, edges, 2))
        elif op == "generic_rigidity":
            r = gen.generic_rigidity(n, edges, 2)
            value = [bool(r.rigid), int(r.rank), len(r.components)]
        else:
            r = gen.random_rank_mod_p(n, edges, 2, seed=3)
            value = [bool(r.rigid), int(r.rank)]
    seconds = time.perf_counter() - t
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return {"seconds": seconds, "peak_rss_mib": rss, "value": value, "m": int(len(edges))}


def slope(points):
    pts = [(math.log(n), math.log(s)) for n, s in points if s and s > 0]
    if len(pts) < 2:
        return None
    x, y = np.array(pts).T
    return float(np.polyfit(x, y, 1)[0])


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sizes", nargs="*", type=int, default=[1000, 3000, 10000, 30000, 100000])
    ap.add_argument("--out", default="benches/results/generic-ranks")
    ap.add_argument("--families", default=",".join(FAMILIES))
    ap.add_argument("--ops", default=",".join(OPS))
    ap.add_argument("--timeout", type=float, default=300.0)
    ap.add_argument("--child", nargs=3, metavar=("FAMILY", "N", "OP"), help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        print(json.dumps(child(a.child[0], int(a.child[1]), a.child[2])))
        return
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    results = []
    skip = set()  # (family, op) that timed out at a smaller n
    for family in a.families.split(","):
        for n in a.sizes:
            for op in a.ops.split(","):
                row = {"family": family, "n": n, "op": op}
                if (family, op) in skip:
                    row["status"] = "skipped (timed out at a smaller n)"
                else:
                    cmd = [sys.executable, __file__, "--child", family, str(n), op]
                    try:
                        p = subprocess.run(cmd, capture_output=True, text=True, timeout=a.timeout)
                        if p.returncode == 0:
                            row.update(json.loads(p.stdout.strip().splitlines()[-1]))
                            row["status"] = "ok"
                        else:
                            row["status"] = "error: " + p.stderr.strip().splitlines()[-1][:200]
                    except subprocess.TimeoutExpired:
                        row["status"] = f"timeout > {a.timeout:.0f} s"
                        skip.add((family, op))
                results.append(row)
                print(json.dumps(row), flush=True)
                (out / "results.json").write_text(json.dumps(results, indent=1))
    write_markdown(out, results, a)


def write_markdown(out: Path, results, a):
    lines = [
        "| family | n | pairs | op | time (s) | peak RSS (MiB) | result |",
        "|---|---:|---:|---|---:|---:|---|",
    ]
    for r in results:
        t = f"{r['seconds']:.3f}" if r.get("status") == "ok" else r["status"]
        rss = f"{r['peak_rss_mib']:.0f}" if r.get("status") == "ok" else ""
        lines.append(
            f"| {r['family']} | {r['n']} | {r.get('m', '')} | {r['op']} | {t} | {rss} | {r.get('value', '')} |"
        )
    lines += ["", "Log-log slopes of time against n (fitted over the sizes that ran):", ""]
    lines += ["| family | op | slope | sizes |", "|---|---|---:|---|"]
    for family in sorted({r["family"] for r in results}):
        for op in OPS:
            pts = [
                (r["n"], r["seconds"])
                for r in results
                if r["family"] == family and r["op"] == op and r.get("status") == "ok"
            ]
            s = slope(pts)
            if s is not None:
                lines.append(f"| {family} | {op} | {s:.2f} | {', '.join(str(n) for n, _ in pts)} |")
    (out / "results.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
