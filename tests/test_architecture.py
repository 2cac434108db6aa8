"""The house's contracts that import-linter does not state: no private name is imported across modules.

``lint-imports`` (pyproject.toml) checks the package layers; this test reads every library module's AST and
refuses ``from X import _name`` of another module's private name.  The crossings still to remove are listed
with their reason (issue 15) so that the list can only shrink.  (Private *attributes* read across modules --
``hil/cplant.py`` on the plant emulator's modal data, ``hil/plant.py`` on the road's slope -- are not imports
and not caught here; they are issue 15's too.)"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("suspension", "suspension_core", "studies", "umlrun", "sdpipm", "vehicle", "synthesis", "codegen", "firmware_model", "can_bus", "hil")

#: (importing module, imported module, name): still to make public or to move (issue 15)
KNOWN: set[tuple[str, str, str]] = set()


def _private_imports(dirs=PACKAGES):
    for pkg in dirs:
        for f in sorted((ROOT / pkg).rglob("*.py")):
            mod = ".".join(f.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")
            for node in ast.walk(ast.parse(f.read_text(encoding="utf-8"))):
                if isinstance(node, ast.ImportFrom) and node.module and node.level == 0 \
                        and node.module.split(".")[0] in PACKAGES and node.module != mod:
                    for a in node.names:
                        if a.name.startswith("_") and not a.name.startswith("__"):
                            yield mod, node.module, a.name


def test_no_private_name_crosses_a_module():
    found = set(_private_imports())
    assert found - KNOWN == set(), sorted(found - KNOWN)


def test_tests_import_no_private_name():
    """Tests go through public contracts: no test imports a private name of the package it tests."""
    found = sorted(x for x in _private_imports(("tests",)) if not x[1].startswith("tests"))
    assert found == [], found


def test_the_known_crossings_are_still_there():
    """A crossing removed must leave the list too (so the list stays the true debt)."""
    assert KNOWN <= set(_private_imports())
