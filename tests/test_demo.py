"""``suspension demo`` end to end (short runs), on the session's fresh synthesis."""

from __future__ import annotations

import shutil
from pathlib import Path

from codegen.build import ARM_CC
from suspension.cli import main


def test_demo_end_to_end(built, tmp_path, capsys):
    root, _ = built
    build = tmp_path / "build"
    shutil.copytree(root, build)          # the demo reuses the session's gains (same spec) and exports beside them
    argv = ["demo", "--build-dir", str(build), "--runs-dir", str(tmp_path / "runs"), "--reports-dir",
            str(tmp_path / "reports"), "--bus", "virtual", "--bump-duration", "1.2", "--random-duration", "0.6"]
    if shutil.which(ARM_CC) is None:
        argv.append("--no-arm")
    assert main(argv) == 0
    out = capsys.readouterr().out
    for c in ("I", "II", "III"):
        assert f"Controller {c}: certified gamma" in out and "reused" in out
        assert (build / f"pang2019_{c}" / "c" / "suspension_ctrl.h").is_file()
    # the shipped design is designed within the run (not in the session's build), exported and built
    assert "Controller I-ride: certified gamma" in out and "designed in" in out
    assert (build / "pang2019_I-ride" / "c" / "suspension_ctrl.h").is_file()
    import re

    runs = [Path(m) for m in re.findall(r"real time; (\S+)/ \(signals.csv", out)]
    assert len(runs) == 3 and all("I-ride" in r.name for r in runs)
    assert ["bump" in r.name for r in runs] == [True, False, False]
    for r in runs:
        assert all((r / f).is_file() for f in ("signals.csv", "can.asc", "metrics.json", "response.png", "report.md"))
    report = tmp_path / "reports" / "pang2019" / "report.md"
    text = report.read_text(encoding="utf-8")
    assert "Table 2" in text and "Table 3" in text and "0.3872" in text and "8.5394" in text
    summary = text.split("## Summary", 1)[1].split("## 1.", 1)[0]
    assert summary.lstrip().startswith("- **Shipped controller (Controller I (ride)")
    assert (report.parent / "fig2_sigma_controllers.png").is_file()
    assert (report.parent / "fig3_sigma_mass.png").is_file()
    assert f"report {report}" in out and "demo complete" in out


def test_demo_bad_bus_is_one_line(tmp_path, capsys):
    rc = main(["demo", "--bus", "udp:thing", "--build-dir", str(tmp_path)])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "udp" in err
    assert not any(tmp_path.iterdir())


def test_demo_absent_socketcan_interface_is_refused_before_anything_is_written(tmp_path, capsys):
    rc = main(["demo", "--bus", "vcan9", "--build-dir", str(tmp_path)])
    err = capsys.readouterr().err
    assert rc == 5 and len(err.strip().splitlines()) == 1 and "vcan9 is absent or down" in err
    assert not any(tmp_path.iterdir())
