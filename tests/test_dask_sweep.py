"""``suspension sweep`` (issue 17): one real design point on the embedded cluster (Controller II, the paper's LMI,
about 20 s), its row, gain and summary; a re-run designs nothing; a campaign runs the gain the sweep wrote."""

from __future__ import annotations

from pathlib import Path

import pyarrow.parquet as pq

from studies.sweep import SWEEP_COLUMNS
from suspension.cli import main
from suspension_core.config import load_config
from synthesis.artifact import read_gain


def test_suspension_sweep_designs_stores_and_reuses(tmp_path, capsys):
    spec = tmp_path / "sweep.toml"
    spec.write_text('[sweep]\ncontroller = "II"\n\n[axes]\nspeeds_kmh = [45.0]\ndelay_bounds_ms = [[5, 10]]\n',
                    encoding="utf-8")
    out = tmp_path / "out"
    assert main(["sweep", str(spec), "--workers", "1", "--out", str(out)]) == 0
    assert "sweep: 1 designs (1 designed now, 0 reused), 0 failed" in capsys.readouterr().out
    table = pq.read_table(out / "sweep.parquet")
    assert table.column_names == [c for c, _ in SWEEP_COLUMNS]
    (row,) = table.to_pylist()
    assert row["case"] == "pang2019-45kmh-tau5-10ms-m0.9-1.1" and row["method"] == "paper"
    assert row["certificate_passed"] and row["error"] == "" and row["certificate_worst"] < row["gamma"]
    gain = out / row["gain_file"]
    art = read_gain(gain)
    assert art.controller == "II" and art.gamma == row["gamma"]
    assert art.spec_hash == load_config().spec_hash()       # the point at the configuration's own values
    assert "Designed and certified: **1 of 1**" in (out / "summary.md").read_text(encoding="utf-8")
    assert (out / "plots" / "sweep.png").is_file() and not (out / "plots" / "failures.png").exists()

    assert main(["sweep", str(spec), "--out", str(out)]) == 0
    assert "(0 designed now, 1 reused)" in capsys.readouterr().out
    assert read_gain(gain).gamma == art.gamma

    camp = tmp_path / "campaign.toml"
    camp.write_text(f'[campaign]\ngain = "{Path("out") / row["gain_file"]}"\nduration_s = 2.0\n', encoding="utf-8")
    assert main(["campaign", str(camp), "--workers", "1", "--out", str(tmp_path / "camp")]) == 0
    (run,) = pq.read_table(tmp_path / "camp" / "campaign.parquet").to_pylist()
    # Controller II (no preview, the paper's H-infinity design) meets the requirements; it is not tuned for RMS
    # comfort: its heave ratio to the passive car is measured, not asserted
    assert run["ok"] and run["check_design"] == "pass" and run["ratio_d2zc"] > 0
