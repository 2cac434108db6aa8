"""MISRA C:2012 on the generated ECU C: cppcheck's MISRA addon on freshly rendered files, with the host's and
the Cortex-M4's type sizes; no Mandatory or Required finding in the files of the project's templates
(``suspension_ctrl.*``, ``suspension_fw.*``), and every Advisory finding and every finding in cantools' code
(``suspension_can.*``) recorded in the deviation record ``docs/misra.md``.

The category of each rule comes from ``docs/misra_c2012_rules.txt`` (also cppcheck's ``--rule-texts`` file: it
gives every rule its own message, without which cppcheck merges the findings of different rules on one line
into one); a rule missing there counts as Required.  Skips when cppcheck is absent (CI installs it with
``.ci/install-cppcheck``).
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import pytest

from codegen import render
from codegen.fixedpoint import design_from_artifact
from synthesis.artifact import read_gain

ROOT = Path(__file__).resolve().parent.parent
DATA = Path(__file__).parent / "data"
RULES = ROOT / "docs" / "misra_c2012_rules.txt"
RECORD = ROOT / "docs" / "misra.md"
CPPCHECK = shutil.which("cppcheck")
pytestmark = pytest.mark.skipif(CPPCHECK is None,
                                reason="cppcheck not installed (CI installs it with .ci/install-cppcheck)")

OWN = (render.HEADER_NAME, render.SOURCE_NAME, render.FW_HEADER_NAME, render.FW_SOURCE_NAME)
CANTOOLS = (render.CAN_HEADER_NAME, render.CAN_SOURCE_NAME)
#: cppcheck's type sizes of each build: the host library (gcc, x86-64) and the ECU (arm-none-eabi-gcc
#: -mcpu=cortex-m4 -mthumb: ILP32, with the compiler's target macros; the generated C tests none of them)
PLATFORMS = {
    "host": ("--platform=unix64",),
    "cortex-m4": ("--platform=arm32-wchar_t4", "-D__arm__", "-D__thumb__", "-D__thumb2__", "-D__ARM_ARCH_7EM__"),
}
#: one design with the preview filter, one without: the two shapes of the templates
CASES = ("pang2019_I", "pang2019_II")
CATEGORIES = ("Mandatory", "Required", "Advisory")


@dataclass(frozen=True)
class Finding:
    """One cppcheck finding: the file's name, the line, the MISRA rule ("10.4"; "" for a non-MISRA check) and
    cppcheck's id and message."""

    file: str
    line: int
    rule: str
    error_id: str
    message: str


def rule_categories(path: Path = RULES) -> dict[str, str]:
    """Rule ("10.4") -> category, from the ``Rule N.M <Category>`` lines between "Appendix A" and "Appendix B"."""
    out: dict[str, str] = {}
    inside = False
    for line in path.read_text(encoding="utf-8").splitlines():
        if line.startswith("Appendix A"):
            inside = True
        elif line.startswith("Appendix B"):
            break
        elif inside and line.startswith("Rule "):
            m = re.fullmatch(r"Rule (\d+\.\d+) (\w+)", line.strip())
            assert m, f"{path.name}: {line!r}: expected 'Rule N.M <category>'"
            out[m.group(1)] = m.group(2)
    return out


def recorded_rules(path: Path = RECORD) -> tuple[set[str], set[str]]:
    """The rules of the deviation record's two tables: (kept in the project's files, accepted in cantools' code),
    the rows starting ``| N.M |`` of the sections "## Advisory rules kept ..." and "## cantools ..."."""
    sections = {}
    for part in path.read_text(encoding="utf-8").split("\n## ")[1:]:
        title, _, body = part.partition("\n")
        sections[title] = body
    own = [b for t, b in sections.items() if t.startswith("Advisory rules kept")]
    can = [b for t, b in sections.items() if t.startswith("cantools")]
    assert len(own) == 1 and len(can) == 1, f"{path.name}: sections {sorted(sections)}"
    row = re.compile(r"^\|\s*(\d+\.\d+)\s*\|", re.M)
    return set(row.findall(own[0])), set(row.findall(can[0]))


def run_cppcheck(c_dir: Path, work: Path, platform: tuple[str, ...]) -> list[Finding]:
    """cppcheck with the MISRA addon (rule texts from :data:`RULES`) on every file of ``c_dir``; its
    intermediate files go to ``work``."""
    build_dir = work / "cppcheck-build"
    build_dir.mkdir(parents=True, exist_ok=True)
    addon = work / "misra.json"
    addon.write_text(json.dumps({"script": "misra.py", "args": [f"--rule-texts={RULES}"]}), encoding="utf-8")
    cmd = [str(CPPCHECK), f"--addon={addon}", "--enable=style", "--inline-suppr", "--std=c99", *platform,
           f"--cppcheck-build-dir={build_dir}", "--xml", "-q", str(c_dir)]
    proc = subprocess.run(cmd, capture_output=True, text=True, check=True)
    assert "Bailing out" not in proc.stderr, proc.stderr[-2000:]
    findings = []
    for err in ET.fromstring(proc.stderr).iter("error"):
        loc = err.find("location")
        eid = err.get("id", "")
        rule = eid.removeprefix("misra-c2012-") if eid.startswith("misra-c2012-") else ""
        file, line = (Path(loc.get("file", "")).name, int(loc.get("line", "0"))) if loc is not None else ("", 0)
        findings.append(Finding(file, line, rule, eid, err.get("msg", "")))
    return findings


@pytest.fixture(scope="module", params=[(c, p) for c in CASES for p in PLATFORMS], ids=lambda cp: f"{cp[0]}-{cp[1]}")
def checked(request, tmp_path_factory):
    case, platform = request.param
    work = tmp_path_factory.mktemp(f"misra-{case}-{platform}")
    c_dir = work / "c"
    c_dir.mkdir()
    design = design_from_artifact(read_gain(DATA / f"gain_{case}.json"), 1e-3, 0.224, 1500.0)
    for name, text in render.render_all(design).items():
        (c_dir / name).write_text(text, encoding="utf-8")
    return case, platform, run_cppcheck(c_dir, work, PLATFORMS[platform])


def _lines(findings: list[Finding], cats: dict[str, str]) -> str:
    return "\n".join(f"  {f.file}:{f.line}: {f.error_id} ({cats.get(f.rule, 'unclassified')}) {f.message}"
                     for f in findings)


def test_rule_table():
    cats = rule_categories()
    assert cats and set(cats.values()) <= set(CATEGORIES), cats
    # the findings named in issue 16, with their MISRA C:2012 categories
    for rule in ("10.1", "10.4", "10.8", "15.7", "17.7"):
        assert cats[rule] == "Required", rule
    for rule in ("2.5", "8.9", "15.5"):
        assert cats[rule] == "Advisory", rule
    own, can = recorded_rules()
    assert own <= set(cats) and can <= set(cats), (own, can)
    assert all(cats[r] == "Advisory" for r in own), "the record keeps only Advisory rules in the project's files"


def test_addon_ran(checked):
    """The addon's findings are there (cantools' header always has unused macros): an empty report is not a pass."""
    _, _, findings = checked
    assert any(f.rule == "2.5" and f.file == render.CAN_HEADER_NAME for f in findings), findings[:5]


def test_no_mandatory_or_required_in_templates(checked):
    case, platform, findings = checked
    cats = rule_categories()
    bad = [f for f in findings if f.file in OWN and f.rule and cats.get(f.rule, "Required") != "Advisory"]
    assert not bad, f"{case} ({platform}): Mandatory/Required MISRA C:2012 findings in the project's templates:\n" \
                    + _lines(bad, cats)


def test_no_other_cppcheck_findings_in_templates(checked):
    case, platform, findings = checked
    other = [f for f in findings if f.file in OWN and not f.rule]
    assert not other, f"{case} ({platform}): cppcheck findings in the project's templates:\n" + _lines(other, {})


def test_findings_are_recorded(checked):
    """Every Advisory rule left in the project's files, and every rule cantools' code breaks, is in docs/misra.md."""
    case, platform, findings = checked
    cats = rule_categories()
    own, can = recorded_rules()
    unrecorded = [f for f in findings if f.rule and ((f.file in OWN and f.rule not in own)
                                                     or (f.file in CANTOOLS and f.rule not in can))]
    assert not unrecorded, f"{case} ({platform}): findings not in the deviation record {RECORD.name}:\n" \
                           + _lines(unrecorded, cats)
    assert all(f.file in OWN + CANTOOLS for f in findings), {f.file for f in findings}
