"""schedule.json: the speed schedule's file contract (write, strict read, the one interpolation rule)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from suspension_core.errors import ArtifactError
from synthesis.artifact import read_gain, write_gain
from synthesis.schedule import GainSchedule, SchedulePoint, interpolation_weights, read_schedule, write_schedule

DATA = Path(__file__).parent / "data"
L = 2.8


def _schedule(tmp_path: Path, speeds=(20.0, 45.0, 90.0)) -> Path:
    base = read_gain(DATA / "gain_pang2019_I.json")
    points = []
    for k, v in enumerate(speeds):
        art = dataclasses.replace(base, K=base.K * (1.0 + 0.1 * k), name=f"v{v:g}")
        rel = f"v{v:g}/gain.json"
        write_gain(tmp_path / rel, art)
        points.append(SchedulePoint(v, L / (v / 3.6), read_gain(tmp_path / rel), rel))
    sched = GainSchedule("pang2019_I-sched", "I", "ride", "0" * 64, L, (speeds[0], speeds[-1]), tuple(points),
                         check={"passed": True}, dbc=base.dbc, versions={})
    return write_schedule(tmp_path / "schedule.json", sched)


def test_round_trip_and_interpolation(tmp_path):
    s = read_schedule(_schedule(tmp_path))
    assert s.speeds_kmh == (20.0, 45.0, 90.0)
    K0, K1 = s.points[0].gain.K, s.points[1].gain.K
    np.testing.assert_allclose(s.gain_at(32.5), 0.5 * (K0 + K1), rtol=1e-15)
    np.testing.assert_array_equal(s.gain_at(5.0), K0)                     # held below the grid
    np.testing.assert_array_equal(s.gain_at(200.0), s.points[2].gain.K)   # and above it
    A, B = s.filter_at(45.0, 1e-3)
    from synthesis.discretize import preview_filter_zoh
    Ae, Be = preview_filter_zoh(L / 12.5, 1e-3)
    np.testing.assert_allclose(A, Ae, rtol=1e-12)
    np.testing.assert_allclose(B, Be, rtol=1e-12)


@pytest.mark.parametrize("v, expected", [(20.0, (0, 0.0)), (45.0, (1, 0.0)), (67.5, (1, 0.5)), (90.0, (1, 1.0))])
def test_weights(v, expected):
    assert interpolation_weights((20.0, 45.0, 90.0), v) == expected


def test_edited_schedule_refused(tmp_path):
    path = _schedule(tmp_path)
    doc = json.loads(path.read_text())
    doc["points"][1]["speed_kmh"] = 50.0
    path.write_text(json.dumps(doc))
    with pytest.raises(ArtifactError, match="checksum mismatch"):
        read_schedule(path)


def test_replaced_gain_refused(tmp_path):
    path = _schedule(tmp_path)
    g = read_gain(tmp_path / "v45/gain.json")
    write_gain(tmp_path / "v45/gain.json", dataclasses.replace(g, K=g.K * 2))
    with pytest.raises(ArtifactError, match="v45/gain.json: its checksum is not the one the schedule recorded"):
        read_schedule(path)


def test_bad_grid_refused_before_writing(tmp_path):
    with pytest.raises(ArtifactError, match="strictly increasing"):
        _schedule(tmp_path, speeds=(45.0, 20.0, 90.0))
    assert not (tmp_path / "schedule.json").exists()
