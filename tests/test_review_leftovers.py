"""Leftovers of the last review: one measure of available memory for the JSON reader's cap,
`Formation.stability`'s exact-certificate keywords, and the CLI's one-line error format."""

from __future__ import annotations

import os

import bearingrs as br
import pytest
from bearingrs import _core, serialize
from strategies import assert_one_line_error, cli

GIB, MIB = 1 << 30, 1 << 20


# --- 1. The JSON reader's size cap follows the library's available-memory measure ---------------
@pytest.mark.parametrize(
    ("available", "cap"),
    [
        (None, 2 * GIB),  # unknown: the ceiling
        (64 * GIB, 2 * GIB),  # plenty: the ceiling
        (4 * GIB + 2, 2 * GIB),  # half is 1 byte above the ceiling
        (3 * GIB, 1536 * MIB),  # half the available memory
        (1 * GIB + 7, 512 * MIB + 3),  # floor division
        (10 * MIB, 64 * MIB),  # at least 64 MiB
        (0, 64 * MIB),
    ],
)
def test_json_cap_follows_the_available_memory_binding(monkeypatch, available, cap):
    monkeypatch.setattr(_core, "available_memory_bytes", lambda: available)

    def no_sysconf(*_):
        raise AssertionError("the cap must not measure memory itself")

    monkeypatch.setattr(os, "sysconf", no_sysconf)
    assert serialize._json_size_cap() == cap


def test_available_memory_binding_reads_memavailable():
    got = _core.available_memory_bytes()
    try:
        with open("/proc/meminfo") as f:
            line = next(row for row in f if row.startswith("MemAvailable:"))
    except (OSError, StopIteration):
        assert got is None
        return
    expected = int(line.split()[1]) * 1024
    assert isinstance(got, int) and got > 0
    assert 0.5 * expected < got < 2 * expected  # the same quantity, read moments apart


@pytest.mark.skipif(not os.path.exists("/dev/zero"), reason="needs /dev/zero")
def test_cli_reader_stops_at_half_the_available_memory(capsys, monkeypatch):
    # 200 MiB available: the cap is 100 MiB (MAX_JSON_BYTES untouched), and /dev/zero stops there.
    monkeypatch.setattr(_core, "available_memory_bytes", lambda: 200 * MIB)
    status, _, err = cli(["analyze", "/dev/zero"], capsys)
    assert_one_line_error(status, err, "/dev/zero", "more than 100 MiB of JSON")
