"""Shared fixtures: the configuration and the three designs, solved once per session."""

from __future__ import annotations

import os
import shutil
import tempfile

import pytest

from can_bus.fingerprint import dbc_record
from suspension_core.config import load_config
from synthesis.pipeline import synthesize

_CACHE: str | None = None


def pytest_configure(config):
    """A fresh build cache (codegen.cache) for the session, unless the caller chose one: no test sees
    builds from outside it, and nothing lands in the user's ~/.cache."""
    global _CACHE
    if "SUSPENSION_CACHE" not in os.environ:
        _CACHE = tempfile.mkdtemp(prefix="suspension-cache-")
        os.environ["SUSPENSION_CACHE"] = _CACHE


def pytest_unconfigure(config):
    if _CACHE is not None:
        shutil.rmtree(_CACHE, ignore_errors=True)
        os.environ.pop("SUSPENSION_CACHE", None)


@pytest.fixture(scope="session")
def cfg():
    return load_config()


@pytest.fixture(scope="session")
def built(tmp_path_factory, cfg):
    """Controllers III, II and I synthesised once for the session (I takes ~20-30 s)."""
    root = tmp_path_factory.mktemp("build")
    out = {}
    for c in ("III", "II", "I"):
        art, path, reused = synthesize(cfg, c, root, method="paper", dbc=dbc_record())
        assert not reused
        out[c] = (art, path)
    return root, out


@pytest.fixture(scope="session")
def design_file(tmp_path_factory, cfg):
    """``design_file(name)``: a ``fixedpoint.json`` of ``tests/data/gain_<name>.json`` under the packaged
    configuration, as the HIL runner hands it to a firmware node (:meth:`codegen.export.LoadedDesign.design_file`)."""
    from pathlib import Path

    from codegen.export import load_design

    made: dict[str, Path] = {}

    def get(name: str = "pang2019_I") -> Path:
        if name not in made:
            folder = tmp_path_factory.mktemp(f"design-{name}")
            made[name] = load_design(Path(__file__).parent / "data" / f"gain_{name}.json", cfg).design_file(folder)
        return made[name]

    return get
