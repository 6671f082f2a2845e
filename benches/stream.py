"""A STREAM-style triad (a = b + s c) in numpy: the machine's attainable memory bandwidth,
measured in the benchmark process so kernel timings can be compared with the physical limit.

Counts 24 bytes per element (STREAM's convention: two reads, one write). numpy has no fused
triad, so the work is done in blocks of 2^15 elements small enough for the cache: per block,
s * c goes to a cache-resident scratch and b + scratch is written to a; only the three arrays
stream through memory. Threads (numpy releases the GIL in ufunc loops) each take one contiguous
part of the arrays.

    python benches/stream.py [--length N] [--repetitions R] [--threads T]
"""

from __future__ import annotations

import argparse
import itertools
import threading
import time

import numpy as np

BLOCK = 1 << 15


def _triad_part(a: np.ndarray, b: np.ndarray, c: np.ndarray, s: float) -> None:
    scratch = np.empty(BLOCK)
    for start in range(0, len(a), BLOCK):
        stop = min(start + BLOCK, len(a))
        tmp = scratch[: stop - start]
        np.multiply(c[start:stop], s, out=tmp)
        np.add(b[start:stop], tmp, out=a[start:stop])


def triad_bandwidth(length: int = 50_000_000, repetitions: int = 5, threads: int = 1) -> float:
    """Best-of-`repetitions` triad bandwidth in bytes per second over arrays of `length`
    doubles, split over `threads` threads."""
    if length < 1 or repetitions < 1 or threads < 1:
        raise ValueError("length, repetitions and threads must be >= 1")
    a, b, c = np.zeros(length), np.ones(length), np.full(length, 2.0)
    bounds = np.linspace(0, length, threads + 1).astype(int)
    best = float("inf")
    for rep in range(repetitions):
        s = 3.0 + rep
        parts = [(a[lo:hi], b[lo:hi], c[lo:hi]) for lo, hi in itertools.pairwise(bounds)]
        workers = [threading.Thread(target=_triad_part, args=(*part, s)) for part in parts]
        start = time.perf_counter()
        for w in workers:
            w.start()
        for w in workers:
            w.join()
        best = min(best, time.perf_counter() - start)
    assert a[0] == 1.0 + (2 + repetitions) * 2.0
    return 24.0 * length / best


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--length", type=int, default=50_000_000)
    parser.add_argument("--repetitions", type=int, default=5)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    print(triad_bandwidth(args.length, args.repetitions, args.threads))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
