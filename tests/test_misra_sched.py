"""MISRA C:2012 on the generated C of the speed-scheduled controller (``suspension_sched.*``), as
tests/test_misra.py checks the fixed-speed controller's: cppcheck's MISRA addon with the host's and the
Cortex-M4's type sizes; no Mandatory or Required finding and no other cppcheck finding in ``suspension_sched.*``,
and every Advisory finding kept there recorded in ``docs/misra.md``.  Skips when cppcheck is absent.
"""

from __future__ import annotations

import pytest
from test_misra import CPPCHECK, PLATFORMS, RECORD, recorded_rules, rule_categories, run_cppcheck
from test_sched_fixedpoint import make_schedule

from codegen.render import SCHED_HEADER_NAME, SCHED_SOURCE_NAME
from codegen.render_schedule import render_schedule
from codegen.schedule import design_scheduled
from synthesis.schedule import read_schedule

pytestmark = pytest.mark.skipif(CPPCHECK is None,
                                reason="cppcheck not installed (CI installs it with .ci/install-cppcheck)")
OWN = (SCHED_HEADER_NAME, SCHED_SOURCE_NAME)


@pytest.fixture(scope="module", params=sorted(PLATFORMS))
def findings(request, tmp_path_factory):
    work = tmp_path_factory.mktemp(f"misra-sched-{request.param}")
    design = design_scheduled(read_schedule(make_schedule(work / "sched")), Ts=1e-3, umax=1500.0)
    c_dir = work / "c"
    c_dir.mkdir()
    for name, text in render_schedule(design).items():
        (c_dir / name).write_text(text, encoding="utf-8")
    return request.param, run_cppcheck(c_dir, work, PLATFORMS[request.param])


def test_addon_ran(findings):
    _, found = findings
    assert any(f.rule for f in found), "no MISRA finding at all (cantools' code always has some): addon not run?"


def test_no_mandatory_required_or_other_findings_in_the_scheduled_c(findings):
    platform, found = findings
    cats = rule_categories()
    bad = [f for f in found if f.file in OWN and (not f.rule or cats.get(f.rule, "Required") != "Advisory")]
    assert not bad, f"{platform}: " + "\n".join(f"{f.file}:{f.line}: {f.error_id} {f.message}" for f in bad)


def test_advisory_findings_are_recorded(findings):
    platform, found = findings
    own, _ = recorded_rules()
    unrecorded = [f for f in found if f.file in OWN and f.rule and f.rule not in own]
    assert not unrecorded, f"{platform}: not in {RECORD.name}: " + "\n".join(
        f"{f.file}:{f.line}: {f.error_id} {f.message}" for f in unrecorded)
