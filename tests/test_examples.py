"""The numpydoc ``Examples`` of every library module run and give what they print (``doctest``).

The house style documents public functions with examples; this keeps them true.  One test per module that
has examples, so a failure names the module."""

from __future__ import annotations

import doctest
import importlib
import pkgutil

import numpy as np
import pytest

PACKAGES = ("suspension_core", "vehicle", "synthesis", "codegen", "firmware_model", "can_bus", "hil", "studies",
            "umlrun", "sdpipm", "suspension")


def _modules() -> list[str]:
    out = []
    for pkg in PACKAGES:
        m = importlib.import_module(pkg)
        out.append(pkg)
        out += [i.name for i in pkgutil.walk_packages(m.__path__, pkg + ".") if not i.name.endswith("__main__")]
    finder = doctest.DocTestFinder()
    return [name for name in out if any(t.examples for t in finder.find(importlib.import_module(name)))]


@pytest.mark.parametrize("name", _modules())
def test_examples(name):
    module = importlib.import_module(name)
    with np.printoptions(legacy=False):
        res = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE, verbose=False,
                              report=True)
    assert res.failed == 0, f"{name}: {res.failed} of {res.attempted} examples failed (output above)"
