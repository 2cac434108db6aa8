"""The CLI's help is plain text: no reST markup from the docstrings it is made of, and each command its own
description."""

from __future__ import annotations

import re

import pytest

from suspension.cli import COMMANDS, main

MARKUP = re.compile(r"``|:(func|mod|class|meth|data|attr|exc):`")


def _help(capsys, argv) -> str:
    with pytest.raises(SystemExit) as ei:
        main(argv)
    assert ei.value.code == 0
    return capsys.readouterr().out


@pytest.mark.parametrize("argv", [["--help"]] + [[c, "--help"] for c in COMMANDS + ["soak"]]
                         + [["bus", c, "--help"] for c in ("load", "frames", "which")])
def test_help_is_plain_text(capsys, argv):
    out = _help(capsys, argv)
    assert out.strip() and not MARKUP.search(out), MARKUP.search(out)


def test_faults_and_soak_describe_themselves(capsys):
    faults, soak = _help(capsys, ["faults", "--help"]), _help(capsys, ["soak", "--help"])
    assert "suspension faults: the fault campaign" in faults and "soak.json" not in faults.split("options:")[0]
    assert "suspension soak: the long lockstep run" in soak
