"""The docstring examples are runnable and correct."""

import doctest
import importlib

import pytest

MODULES = [
    "bearingrs",
    "bearingrs.formation",
    "bearingrs.examples",
    "bearingrs.reference",
    "bearingrs.generic",
    "bearingrs.simulation",
    "bearingrs.sparse",
    "bearingrs.stability",
    "bearingrs.exact",
    "bearingrs.explore",
    "bearingrs.cli_examples",
    "bearingrs.persistence",
    "bearingrs.digraph_atlas",
    "bearingrs.dense",
]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    result = doctest.testmod(importlib.import_module(name), optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0, f"{name} has no examples"
    assert result.failed == 0
