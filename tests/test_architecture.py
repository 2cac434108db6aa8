"""The house's contracts that import-linter does not state: no private name crosses a module.

``lint-imports`` (pyproject.toml) checks the package layers; these tests read every module's AST and refuse

* ``from X import _name`` of another module's private name (libraries and tests);
* a private *attribute* of an object the module does not own: ``obj._name`` (or ``getattr(obj, "_name")``,
  ``setattr``, ``hasattr``, ``delattr`` with a constant name) where ``obj`` is not ``self``/``cls`` and the
  module itself defines no ``_name`` (no ``def``/``class`` of that name, no assignment to it, no
  ``__slots__`` entry) -- a module may use its own private names on its own objects, not another module's
  (nor a third-party library's).  Dunder names are public.

The crossings still to remove are listed with their reason (issue 15) so that the lists can only shrink.
"""

from __future__ import annotations

import ast
import functools
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("suspension", "suspension_core", "studies", "umlrun", "sdpipm", "vehicle", "synthesis", "codegen",
            "firmware_model", "can_bus", "hil")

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
    """Tests (and the benchmarks) go through public contracts: none imports a private name of the package it
    tests."""
    found = sorted(x for x in _private_imports(("tests", "benchmarks")) if not x[1].startswith("tests"))
    assert found == [], found


def test_the_known_crossings_are_still_there():
    """A crossing removed must leave the list too (so the list stays the true debt)."""
    assert KNOWN <= set(_private_imports())


# ---------------------------------------------------------------------------------------------- attributes
#: (module, object, attribute) of the library modules: private attributes of another module's objects still
#: read, each with its reason (issue 15)
KNOWN_ATTRIBUTES: dict[tuple[str, str, str], str] = {
    ("can_bus.factory", "b", "_is_shutdown"):
        "python-can has no public shut-down flag on a bus; open_buses() prunes the buses shut down",
    ("suspension.cli", "p", "_actions"):
        "argparse has no public way to walk a parser's options (the help is made plain text after registration)",
    ("suspension.cli", "argparse", "_SubParsersAction"):
        "argparse gives the type of add_subparsers() no public name (to find the subcommands while walking)",
    ("suspension.cli", "a", "_choices_actions"):
        "argparse keeps the subcommands' one-line help only there",
}

#: the same for tests/ and benchmarks/: private attributes of the packages they test still read (none left)
KNOWN_TEST_ATTRIBUTES: dict[tuple[str, str, str], str] = {
}

_ATTR_CALLS = ("getattr", "setattr", "hasattr", "delattr")


def _private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def _own_names(tree: ast.AST) -> set[str]:
    """The names a module defines: functions, classes, assigned names and attributes, ``__slots__`` entries."""
    own: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            own.add(node.name)
        elif isinstance(node, ast.Attribute) and isinstance(node.ctx, (ast.Store, ast.Del)):
            own.add(node.attr)
        elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
            own.add(node.id)
        elif isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "__slots__"
                                                  for t in node.targets):
            own |= {e.value for e in ast.walk(node.value) if isinstance(e, ast.Constant) and isinstance(e.value, str)}
    return own


@functools.cache
def _private_attributes(dirs: tuple[str, ...] = PACKAGES) -> frozenset[tuple[str, str, str]]:
    """``(module, object, attribute)`` of every private attribute read on an object the module does not own."""
    return frozenset(_scan_attributes(dirs))


def _scan_attributes(dirs: tuple[str, ...]):
    for pkg in dirs:
        for f in sorted((ROOT / pkg).rglob("*.py")):
            mod = ".".join(f.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")
            tree = ast.parse(f.read_text(encoding="utf-8"))
            own = _own_names(tree)
            for node in ast.walk(tree):
                if isinstance(node, ast.Attribute):
                    obj, attr = node.value, node.attr
                elif isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in _ATTR_CALLS \
                        and len(node.args) >= 2 and isinstance(node.args[1], ast.Constant) \
                        and isinstance(node.args[1].value, str):
                    obj, attr = node.args[0], node.args[1].value
                else:
                    continue
                if not _private(attr) or attr in own or (isinstance(obj, ast.Name) and obj.id in ("self", "cls")):
                    continue
                yield mod, ast.unparse(obj), attr


def test_no_private_attribute_of_another_module_is_read():
    """Library code reads other modules' objects through their public names (hil.cplant gets the plant's
    modal data from PlantEmulator.modal_form(), not from its private attributes)."""
    found = _private_attributes()
    assert found - set(KNOWN_ATTRIBUTES) == set(), sorted(found - set(KNOWN_ATTRIBUTES))


def test_tests_read_no_private_attribute():
    """Tests go through public contracts and golden outputs: no test reads a private attribute of an object of
    the package it tests (or of a library it compares with)."""
    found = _private_attributes(("tests", "benchmarks"))
    assert found - set(KNOWN_TEST_ATTRIBUTES) == set(), sorted(found - set(KNOWN_TEST_ATTRIBUTES))


def test_the_known_attribute_crossings_are_still_there():
    """A crossing removed must leave its list too (so the lists stay the true debt)."""
    assert set(KNOWN_ATTRIBUTES) <= _private_attributes()
    assert set(KNOWN_TEST_ATTRIBUTES) <= _private_attributes(("tests",))
