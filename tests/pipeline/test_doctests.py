"""The examples in pipeline/'s docstrings run, and give what they say (``doctest``)."""

from __future__ import annotations

import doctest
import importlib
import pkgutil

import pytest

import pipeline

MODULES = sorted(m.name for m in pkgutil.iter_modules(pipeline.__path__, "pipeline.")
                 if not m.name.rsplit(".", 1)[1].startswith("_"))


def test_public_modules_are_found():
    assert "pipeline.gradient" in MODULES and "pipeline.distances" in MODULES


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE,
                             report=False)
    assert result.failed == 0, f"{name}: {result.failed} of {result.attempted} examples failed"


def test_examples_exist_where_the_docs_show_them():
    # The modules whose public functions carry examples; a refactor that drops the
    # examples (or breaks their collection) fails here rather than passing silently.
    attempted = {name: doctest.testmod(importlib.import_module(name), report=False).attempted
                 for name in ("pipeline.gradient", "pipeline.distances", "pipeline.metrics",
                              "pipeline.segment", "pipeline.psd")}
    assert all(n > 0 for n in attempted.values()), attempted
