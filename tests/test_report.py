"""``suspension report`` and the per-run report: the tables against the runs' metrics.json and the paper's
numbers, the requirements, refusals in one line, nothing half-written, determinism, the Fig. 2-3 model,
the printed gains."""

from __future__ import annotations

import json
import math
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from can_bus.factory import open_buses
from hil.runner import run_scenario
from hil.scenario import UNCONTROLLED, Scenario, parse_delay
from studies.paper_gains import (
    ORDERINGS,
    PAPER_GAINS,
    evaluate_paper_gain,
    in_project_order,
)
from studies.report import make_report
from studies.report_data import PAPER_TABLE2, PAPER_TABLE3, REPORT_FORMAT
from studies.report_designs import find_designs
from studies.run_report import write_run_report
from suspension_core.errors import ArtifactError, ConfigError

DATA = Path(__file__).parent / "data"
GAIN = {"I": DATA / "gain_pang2019_I.json", "II": DATA / "gain_pang2019_II.json"}
SEED = Path(__file__).resolve().parents[2] / "shared" / "seed" / "pang2019-robust-preview-suspension.txt"
BUMP_S, RANDOM_S = 1.5, 0.5   # the bump reaches the front wheel at 1 s


@pytest.fixture(autouse=True)
def _no_bus_left_open():
    yield
    assert open_buses() == ()


def _build_dir(root: Path, cfg, controllers=("I", "II")) -> Path:
    for c in controllers:
        d = root / f"{cfg.name}_{c}"
        d.mkdir(parents=True, exist_ok=True)
        shutil.copy(GAIN[c], d / "gain.json")
    return root


@pytest.fixture(scope="module")
def made(cfg, tmp_path_factory):
    """One report over I and II with short runs (module scope: ~20 s)."""
    root = tmp_path_factory.mktemp("report")
    build = _build_dir(root / "build", cfg)
    calls = []
    path = make_report(cfg, build_dir=build, runs_dir=root / "runs", out_dir=root / "reports" / "r",
                       bump_duration=BUMP_S, random_duration=RANDOM_S, controllers=("I", "II"),
                       on_progress=lambda i, n, what: calls.append((i, n, what)), fault_duration=1.6)
    return path, root, calls


def _metrics(runs_dir: Path) -> dict[tuple[str, str, str], dict]:
    out = {}
    for d in sorted(runs_dir.iterdir()):
        if d.name.startswith("."):
            continue
        m = json.loads((d / "metrics.json").read_text())
        sc = m["scenario"]
        key = (sc["label"] or UNCONTROLLED, sc["road"], sc["delay"]["kind"])
        assert key not in out, f"two runs for {key}"
        out[key] = m
    return out


def _section(text: str, start: str, end: str) -> str:
    i = text.index(start)
    j = text.index(end, i + len(start))
    return text[i:j]


def _cells(block: str, first: str) -> list[str]:
    for line in block.splitlines():
        if line.startswith("| ") and line[2:].strip().startswith(first):
            return [c.strip() for c in re.split(r"(?<!\\)\|", line)[1:-1]]
    raise AssertionError(f"no row {first!r} in\n{block}")


def _arrow(v: float, ref: float) -> str:
    p = 100 * (v - ref) / ref
    return f"{v:.4f} (↓{-p:.2f} %)" if p < 0 else f"{v:.4f} (↑{p:.2f} %)"


# ---------------------------------------------------------------------------------------------- tables
def test_tables_hold_the_paper_numbers_and_the_measured_ones(made):
    path, root, _ = made
    text = path.read_text(encoding="utf-8")
    m = _metrics(root / "runs")
    assert len(m) == 3 * 2 * 2 + 12   # the matrix, and K2A, K2B, K3B (stable as printed) x road x delay
    for title, nxt, delay, paper in (("**Table 2**", "**Table 3**", "zero", PAPER_TABLE2),
                                     ("**Table 3**", "## 2.", "sine", PAPER_TABLE3)):
        block = _section(text, title, nxt)
        head = _cells(block, "Performance index")
        assert head == ["Performance index", "Uncontrolled", "Controller I", "Controller II"]
        for k, (key, sym) in enumerate((("rms_d2zc", "z̈c"), ("rms_d2phi", "φ̈"))):
            ref = m[(UNCONTROLLED, "random", delay)]["ride"][key]
            mine = _cells(block, f"RMS {sym} [")
            assert mine[1] == f"{ref:.4f}"
            for col, lab in ((2, "I"), (3, "II")):
                assert mine[col] == _arrow(m[(lab, "random", delay)]["ride"][key], ref)
            theirs = [r for r in block.splitlines() if r.startswith(f"| RMS {sym}") and "paper" in r]
            cells = [c.strip() for c in theirs[0].split("|")[1:-1]]
            assert cells[1] == f"{paper[UNCONTROLLED][k]:.4f}"
            for col, lab in ((2, "I"), (3, "II")):
                want = "–" if lab not in paper else f"{paper[lab][k]:.4f} (↓{paper[lab][2 + k]:.2f} %)"
                assert cells[col] == want
    # the paper's printed values, literally
    for s in ("0.3872", "0.1368 (↓64.66 %)", "0.2823 (↓27.09 %)", "0.0318 (↓66.36 %)", "0.0655 (↓30.75 %)",
              "0.2685 (↓30.66 %)", "0.0469 (↓50.37 %)"):
        assert s in text
    # report.json holds exactly the runs' numbers
    data = json.loads((path.parent / "report.json").read_text())
    assert data["format"] == "suspension-report/1"
    for row in data["rms"]:
        ride = m[(row["controller"], row["road"], row["delay"])]["ride"]
        assert row["rms_d2zc"] == ride["rms_d2zc"] and row["rms_d2phi"] == ride["rms_d2phi"]
    # bump tables: no paper row, but the measured values
    bump = _section(text, "## 2.", "## 3.")
    assert ", paper" not in bump
    assert _cells(bump, "RMS z̈c [")[1] == f"{m[(UNCONTROLLED, 'bump', 'zero')]['ride']['rms_d2zc']:.4f}"


def test_requirements_table(made, cfg):
    path, root, _ = made
    text = path.read_text(encoding="utf-8")
    m = _metrics(root / "runs")
    block = _section(text, "## 3.", "## 4.")
    rows = [r for r in block.splitlines() if re.match(r"\| (Uncontrolled|Controller I+) ", r)]
    assert len(rows) == 12
    from hil.plots import load_signals

    for line in rows:
        c = [x.strip() for x in re.split(r"(?<!\\)\|", line)[1:-1]]
        lab = UNCONTROLLED if c[0] == "Uncontrolled" else c[0].split()[1]
        delay = "zero" if c[2] == "τ = 0" else "sine"
        mm = m[(lab, c[1], delay)]
        ride = mm["ride"]
        assert c[3] == f"{ride['rms_d2zc']:.4f}"
        assert c[8] == "/".join(f"{x * cfg.design.zmax:.4f}" for x in ride["peak_deflection_ratio"])
        assert c[9] == ("yes" if max(ride["peak_deflection_ratio"]) < 1 else "**NO**")
        assert c[10] == "/".join(f"{x:.3f}" for x in ride["peak_tyre_load_ratio"])
        assert c[11] == ("yes" if max(ride["peak_tyre_load_ratio"]) < 1 else "**NO**")
        assert c[14] == "yes"                     # the ECU saturates: |u| <= 1500 N always
        s = load_signals(root / "runs" / mm["run_id"])
        at = [int(np.sum(np.abs(s[k]) >= cfg.design.umax - 0.05)) for k in ("u_cmd_f", "u_cmd_r")]
        assert c[13] == f"{at[0]}/{at[1]}"
        if lab == UNCONTROLLED:
            assert c[5] == "ref."
        else:
            ref = m[(UNCONTROLLED, c[1], delay)]["ride"]
            smaller = ride["rms_d2zc"] < ref["rms_d2zc"] and ride["rms_d2phi"] < ref["rms_d2phi"]
            assert c[5] == ("yes" if smaller else "**NO**")
    # Controller I's preview gains drive the actuators to the limit on the bump (the known finding)
    assert "Controller I raises RMS z̈c on the bump" in text
    assert _cells(block, "Controller I ")[13] != "0/0"


def test_certificates_and_paper_gains_sections(made):
    path, _, calls = made
    text = path.read_text(encoding="utf-8")
    cert = _section(text, "## 4.", "## 5.")
    row = _cells(cert, "Controller I ")
    g = json.loads(GAIN["I"].read_text())
    assert row[1] == f"{g['gamma']:.4f}" and row[2] == "8.5394" and row[3] == "passed"
    assert row[4] == f"{g['certificate']['worst_norm']:.4f}"
    paper = _section(text, "## 5.", "## 6.")
    k1 = _cells(paper, "K1 (I)")
    assert k1[1:3] == ["A", "printed"] and k1[6] == "0/55" and k1[7] == "∞ (unstable)" and k1[8] == "**NO**"
    assert "K2A" in paper and "assumed" in paper
    # progress: every step announced once, in order, ending at n/n
    n = calls[-1][1]
    assert [c[0] for c in calls] == list(range(1, n + 1)) and calls[-1][0] == n
    assert (path.parent / "fig2_sigma_controllers.png").read_bytes()[:4] == b"\x89PNG"
    for name in ("fig3_sigma_mass.png", "fig4_bump_tau0.png", "fig7_random_tau.png"):
        assert f"]({name})" in text and (path.parent / name).is_file()
    # every run of the report got its own report.md, linked from the invocation section
    inv = text[text.index("## This invocation"):]
    links = re.findall(r"\]\(([^)]+/report\.md)\)", inv)
    assert len(links) == 24
    for ln in links:
        assert (path.parent / ln).resolve().is_file()


def test_same_inputs_give_the_same_report(cfg, tmp_path):
    build = _build_dir(tmp_path / "build", cfg, ("II",))
    outs = []
    for k in range(2):
        p = make_report(cfg, build_dir=build, runs_dir=tmp_path / "runs", out_dir=tmp_path / f"rep{k}",
                        bump_duration=0.3, random_duration=0.3, controllers=("II",), fault_duration=None)
        outs.append(p)
    a, b = (p.read_text(encoding="utf-8") for p in outs)
    cut = "## This invocation"
    assert a[:a.index(cut)] == b[:b.index(cut)]
    assert a != b    # the second set of runs got other (suffixed) ids: only the last section differs
    for name in ("report.json", "fig2_sigma_controllers.png", "fig5_bump_tau.png"):
        assert (outs[0].parent / name).read_bytes() == (outs[1].parent / name).read_bytes(), name


# ---------------------------------------------------------------------------------------------- refusals
def test_missing_gain_is_refused_in_one_line(cfg, tmp_path, capsys):
    build = _build_dir(tmp_path / "build", cfg, ("I",))
    out = tmp_path / "rep"
    with pytest.raises(ConfigError) as ei:
        make_report(cfg, build_dir=build, runs_dir=tmp_path / "runs", out_dir=out, controllers=("I", "II", "III"),
                    fault_duration=None)
    msg = str(ei.value)
    assert "\n" not in msg
    assert str(build / "pang2019_II" / "gain.json") in msg and "suspension synth --controller II III" in msg
    assert not out.exists() and not (tmp_path / "runs").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["build"]

    from suspension.cli import main

    rc = main(["report", "--build-dir", str(build), "--runs-dir", str(tmp_path / "runs"), "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1
    assert err.startswith("suspension report: error: ConfigError:") and "suspension synth --controller II III" in err
    rc = main(["report", "--build-dir", str(build), "--controllers", "I", "--bump-duration", "-1",
               "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and "bump duration = -1.0" in err


def test_gain_of_another_spec_is_refused(cfg, tmp_path):
    build = _build_dir(tmp_path / "build", cfg, ("I",))
    p = build / "pang2019_I" / "gain.json"
    from synthesis.artifact import canonical_checksum

    d = json.loads(p.read_text())
    d["spec_hash"] = "0" * 64
    del d["checksum"]
    p.write_text(json.dumps({**d, "checksum": canonical_checksum(d)}))   # edited on purpose, resealed
    with pytest.raises(ArtifactError, match=r"spec_hash 000000000000 does not match .*--force"):
        make_report(cfg, build_dir=build, runs_dir=tmp_path / "runs", out_dir=tmp_path / "rep", controllers=("I",),
                    fault_duration=None)


def test_a_folder_that_is_not_a_report_is_not_replaced(cfg, tmp_path):
    build = _build_dir(tmp_path / "build", cfg, ("I",))
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("keep me")
    with pytest.raises(ConfigError, match="not a report"):
        make_report(cfg, build_dir=build, runs_dir=tmp_path / "runs", out_dir=out, controllers=("I",),
                    fault_duration=None)
    assert (out / "notes.txt").read_text() == "keep me" and len(list(out.iterdir())) == 1


def _old_report(out: Path) -> dict[str, bytes]:
    out.mkdir(parents=True)
    (out / "report.json").write_text(json.dumps({"format": REPORT_FORMAT}))
    (out / "report.md").write_text("# the previous report\n")
    return {p.name: p.read_bytes() for p in out.iterdir()}


@pytest.mark.parametrize("fail_at, exc", [(2, RuntimeError), (5, KeyboardInterrupt)])
def test_nothing_half_written_when_interrupted(cfg, tmp_path, fail_at, exc):
    """An error or Ctrl-C at any step leaves the previous report as it was and no temporary folder."""
    build = _build_dir(tmp_path / "build", cfg, ("I",))
    out = tmp_path / "reports" / "r"
    before = _old_report(out)

    def boom(i, n, what):
        if i == fail_at:
            raise exc(f"stop at {what}")

    with pytest.raises(exc):
        make_report(cfg, build_dir=build, runs_dir=tmp_path / "runs", out_dir=out, bump_duration=0.2,
                    random_duration=0.2, controllers=("I",), on_progress=boom, fault_duration=None)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert sorted(p.name for p in out.parent.iterdir()) == ["r"]


def test_ctrl_c_inside_a_hil_run_publishes_nothing(cfg, tmp_path, monkeypatch):
    import hil.runner

    real = hil.runner.run_scenario
    seen = []

    def interrupted(sc, **kw):
        def on_step(k, n):
            if k == 20:
                raise KeyboardInterrupt
        seen.append(sc)
        return real(sc, **kw, on_step=on_step)

    monkeypatch.setattr(hil.runner, "run_scenario", interrupted)
    build = _build_dir(tmp_path / "build", cfg, ("I",))
    out = tmp_path / "reports" / "r"
    with pytest.raises(KeyboardInterrupt):
        make_report(cfg, build_dir=build, runs_dir=tmp_path / "runs", out_dir=out, bump_duration=0.2,
                    random_duration=0.2, controllers=("I",), fault_duration=None)
    assert len(seen) == 1 and not out.exists() and list(out.parent.iterdir()) == []
    (run,) = [d for d in (tmp_path / "runs").iterdir()]
    assert json.loads((run / "metrics.json").read_text())["partial"] is True


# ---------------------------------------------------------------------------------------------- run report
def test_run_report(cfg, tmp_path):
    res = run_scenario(Scenario(controller=GAIN["I"], road="bump", duration=0.2, delay=parse_delay("sine"),
                                label="I"), config=cfg, runs_dir=tmp_path)
    path = write_run_report(res.run_dir)
    assert path == res.run_dir / "report.md"
    text = path.read_text(encoding="utf-8")
    ride = res.metrics["ride"]
    assert text.startswith(f"# HIL run {res.run_dir.name}\n")
    assert "200 of 200 steps, complete" in text
    assert f"{ride['rms_d2zc']:.4f} ({ride['wk_rms_d2zc']:.4f})" in text
    assert "τ(t) = 7.5 + 2.5 sin(t/25) ms" in text and "met in every sample" in text
    assert "response.png" not in text and "[metrics.json](metrics.json)" in text
    from hil.plots import plot_run

    plot_run(res.run_dir, cfg)
    assert "![time response](response.png)" in write_run_report(res.run_dir).read_text(encoding="utf-8")
    assert not [p for p in res.run_dir.iterdir() if p.name.startswith(".")]


def test_run_report_of_a_partial_and_of_a_broken_run(cfg, tmp_path):
    res = run_scenario(Scenario(controller=UNCONTROLLED, road="random", duration=0.1), config=cfg, runs_dir=tmp_path)
    mp = res.run_dir / "metrics.json"
    m = json.loads(mp.read_text())
    m.update(partial=True, steps=1, ride=None)
    mp.write_text(json.dumps(m))
    text = write_run_report(res.run_dir).read_text(encoding="utf-8")
    assert "**PARTIAL** (interrupted)" in text and "No ride metrics" in text
    mp.write_text("{not json")
    with pytest.raises(ArtifactError, match="not valid JSON"):
        write_run_report(res.run_dir)
    with pytest.raises(ArtifactError, match="cannot read"):
        write_run_report(tmp_path / "nowhere")


# ---------------------------------------------------------------------------------------------- models
def test_true_plant_response_with_pade_is_the_design_models(cfg):
    """With the Pade rear input, sqrt((q1 H_zc)^2 + (q2 H_phi)^2) is the certificate's sigma_max."""
    from synthesis.artifact import read_gain
    from synthesis.certificate import sigma_max_response
    from synthesis.comfort import ride_frequency_response
    from synthesis.polytope import model_at

    K = read_gain(GAIN["I"]).K
    w = np.logspace(-1, 3, 80)
    for Kx in (K, np.zeros_like(K)):
        for ms, tau in ((621.0, 0.0), (759.0, 0.0083)):
            H = ride_frequency_response(cfg.vehicle, cfg.design, Kx, tau, ms, w / (2 * np.pi), wheelbase="pade")
            z = np.hypot(cfg.design.q1 * np.abs(H[:, 0]), cfg.design.q2 * np.abs(H[:, 1]))
            ref = sigma_max_response(model_at(cfg.vehicle, cfg.design, ms, True), Kx, tau, w)
            np.testing.assert_allclose(z, ref, rtol=1e-10)
    exact = ride_frequency_response(cfg.vehicle, cfg.design, K, 0.0, 690.0, w / (2 * np.pi))[:, :2]
    pade = ride_frequency_response(cfg.vehicle, cfg.design, K, 0.0, 690.0, w / (2 * np.pi), wheelbase="pade")[:, :2]
    low = w < 1.0
    np.testing.assert_allclose(np.abs(exact[low]), np.abs(pade[low]), rtol=1e-2)
    assert np.max(np.abs(exact[~low] - pade[~low])) > 1e-2   # the Pade filter is not the delay at high omega


def test_printed_gains_constants_and_orderings(cfg):
    K1 = PAPER_GAINS[0]
    assert K1.name == "K1" and K1.matrix()[1, 3] == pytest.approx(-340870.0)
    assert np.array_equal(in_project_order(K1, "A"), K1.matrix())
    B = in_project_order(PAPER_GAINS[1], "B")
    assert B[0, 2] == pytest.approx(309.0) and B[0, 4] == pytest.approx(-61985.0)
    assert np.array_equal(in_project_order(PAPER_GAINS[2], "B", -1), -in_project_order(PAPER_GAINS[2], "B"))
    for order in ORDERINGS.values():
        assert sorted(order) == sorted(ORDERINGS["A"])
    with pytest.raises(ConfigError, match="ordering"):
        in_project_order(K1, "C")
    # the facts the report states: K1 in the assumed order is unstable without delay, K2 stable
    ev1, ev2 = evaluate_paper_gain(cfg, K1, "A"), evaluate_paper_gain(cfg, PAPER_GAINS[1], "A")
    assert ev1.spectral_abscissa > 0 and not ev1.stable_tau0_nominal and not ev1.stable_delay_nominal
    assert ev2.spectral_abscissa < 0 and ev2.stable_tau0_nominal and ev2.stable_delay_nominal
    assert math.isfinite(ev2.delay.worst_norm) and ev2.delay.worst_norm > ev2.delay.uncontrolled_norm


@pytest.mark.skipif(not SEED.is_file(), reason=f"seed text not at {SEED}")
def test_printed_gains_are_the_seeds():
    """Every printed digit, in order, in the seed's paragraph for that gain (the minus sign is U+2212)."""
    text = SEED.read_text(encoding="utf-8").replace("\u2212", "-")
    anchors = {"K1": "control gain matrix K1 as", "K2": "control gain matrix K2 as", "K3": "K3 = 104"}
    for g in PAPER_GAINS:
        i = text.index(anchors[g.name])
        nums = [float(x) for x in re.findall(r"-?\d+\.\d{4}", text[i:i + 700])]
        want = [x for row in g.printed for x in row]
        for k in range(len(nums) - len(want) + 1):
            if nums[k:k + len(want)] == want:
                break
        else:
            raise AssertionError(f"{g.name}: {want} not found in the seed's numbers {nums}")


def test_report_has_the_fault_table(made):
    path, _root, calls = made
    text = path.read_text(encoding="utf-8")
    sec = _section(text, "## 8. Faults", "## This invocation")
    assert "| loss-10 |" in sec and "| babble |" in sec and "All requirements held: yes." in sec
    assert "run `" not in sec                      # deterministic: no run ids in the report body
    data = json.loads((path.parent / "faults.json").read_text())
    assert data["ok"] and data["duration_s"] == 1.6
    assert json.loads((path.parent / "report.json").read_text())["faults"]["ok"] is True
    assert any(what == "fault campaign" for _, _, what in calls)


# ------------------------------------------------------------------------------------------ designs beyond the paper
GAIN_RIDE = DATA / "gain_pang2019_I-ride.json"


def _method_dir(build: Path, cfg, label: str, src: Path) -> Path:
    d = build / f"{cfg.name}_{label}"
    d.mkdir(parents=True, exist_ok=True)
    shutil.copy(src, d / "gain.json")
    return d / "gain.json"


def _reseal(p: Path, **changes) -> None:
    from synthesis.artifact import canonical_checksum

    d = json.loads(p.read_text())
    d.update(changes)
    del d["checksum"]
    p.write_text(json.dumps({**d, "checksum": canonical_checksum(d)}))


def test_designs_beyond_the_paper_are_found_and_stale_ones_left_out(cfg, tmp_path):
    build = _build_dir(tmp_path / "build", cfg, ("I",))
    assert find_designs(cfg, build) == ([], {})
    _method_dir(build, cfg, "I-ride", GAIN_RIDE)
    stale = _method_dir(build, cfg, "I-rcc", GAIN_RIDE)
    _reseal(stale, method="rcc", spec_hash="1" * 64)
    labels, skipped = find_designs(cfg, build)
    assert labels == ["I-ride"]
    assert list(skipped) == ["I-rcc"] and "spec_hash 111111111111" in skipped["I-rcc"]
    assert "suspension synth --controller I --method rcc --force" in skipped["I-rcc"]
    # a file in a method's folder must hold that method's design
    _reseal(stale, method="ride", spec_hash=json.loads(GAIN_RIDE.read_text())["spec_hash"])
    labels, skipped = find_designs(cfg, build)
    assert labels == ["I-ride"] and "method 'ride', expected 'rcc'" in skipped["I-rcc"]
    _reseal(stale, method="rcc", spec_hash="1" * 64)
    # asked for by name, a stale or missing design is refused in one line
    with pytest.raises(ArtifactError, match="spec_hash 111111111111"):
        make_report(cfg, build_dir=build, runs_dir=tmp_path / "runs", out_dir=tmp_path / "rep",
                    controllers=("I", "I-rcc"), fault_duration=None)
    with pytest.raises(ConfigError) as ei:
        make_report(cfg, build_dir=build, runs_dir=tmp_path / "runs", out_dir=tmp_path / "rep",
                    controllers=("II", "III", "II-rcc"), fault_duration=None)
    msg = str(ei.value)
    assert "\n" not in msg
    assert "`suspension synth --controller II III` and `suspension synth --controller II --method rcc`" in msg
    for bad in ("I-foo", "IV", "IV-hinf"):
        with pytest.raises(ConfigError, match=f"controller {bad!r}: expected some of I, II, III, or "):
            make_report(cfg, build_dir=build, runs_dir=tmp_path / "runs", out_dir=tmp_path / "rep",
                        controllers=(bad,), fault_duration=None)
    assert not (tmp_path / "runs").exists() and not (tmp_path / "rep").exists()


def test_report_shows_a_design_beyond_the_paper_against_the_targets(cfg, tmp_path):
    """The default report picks up build/pang2019_I-ride (the shipped design): beside I in Tables 2-3, in the
    targets table with the numbers of its own runs and gain.json, and first in the summary."""
    build = _build_dir(tmp_path / "build", cfg, ("I",))
    _method_dir(build, cfg, "I-ride", GAIN_RIDE)
    _method_dir(build, cfg, "II", GAIN["II"])
    _method_dir(build, cfg, "III", GAIN["II"])   # only so that the default I, II, III resolve: ...
    _reseal(build / f"{cfg.name}_III" / "gain.json", controller="III")   # ... a stand-in, not compared below
    path = make_report(cfg, build_dir=build, runs_dir=tmp_path / "runs", out_dir=tmp_path / "rep",
                       bump_duration=1.5, random_duration=0.5, fault_duration=None)
    text = path.read_text(encoding="utf-8")
    m = _metrics(tmp_path / "runs")
    assert ("I-ride", "random", "sine") in m
    t3 = _section(text, "**Table 3**", "## 2.")
    assert _cells(t3, "Performance index")[-1] == "Controller I (ride)"
    ref = m[(UNCONTROLLED, "random", "sine")]["ride"]
    mine = m[("I-ride", "random", "sine")]["ride"]
    assert _cells(t3, "RMS z̈c [")[-1] == _arrow(mine["rms_d2zc"], ref["rms_d2zc"])
    assert _cells(t3, "RMS z̈c [m/s²], paper")[-1] == "–"
    # ISO 2631 weighted rows beside the plain ones
    assert _cells(t3, "Wk-weighted RMS z̈c")[-1] == _arrow(mine["wk_rms_d2zc"], ref["wk_rms_d2zc"])
    assert _cells(t3, "We-weighted RMS φ̈")[-1] == _arrow(mine["we_rms_d2phi"], ref["we_rms_d2phi"])
    block = _section(text, "### Designs beyond the paper", "## 5.")
    row = _cells(block, "Controller I (ride)")
    g = json.loads(GAIN_RIDE.read_text())
    assert row[1] == f"{g['gamma']:.4f}" and row[2] == "yes"            # 8.4602 < 8.5394
    pz = 100 * (mine["rms_d2zc"] - ref["rms_d2zc"]) / ref["rms_d2zc"]
    pp = 100 * (mine["rms_d2phi"] - ref["rms_d2phi"]) / ref["rms_d2phi"]
    assert row[4] == (f"(↓{-pz:.2f} %)" if pz < 0 else f"(↑{pz:.2f} %)")
    assert row[6] == ("yes" if pz <= -50 and pp <= -50 else "**NO**")
    fast = g["solver"]["wall_time_s"] <= 30.0
    assert row[10] == f"{g['solver']['wall_time_s']:.1f} ({g['solver']['solver']})"
    assert row[11] == ("yes" if fast else "**NO**")
    data = json.loads((path.parent / "report.json").read_text())
    (b,) = data["beyond_paper"]
    assert b["label"] == "I-ride" and b["gamma_below_paper"] is True
    assert row[12] == ("yes" if b["all_targets_met"] else "**NO**")
    summary = _section(text, "## Summary", "## 1.") if "## Summary" in text else text
    assert "**Shipped controller (Controller I (ride)" in summary
    assert b["random_d2zc_change_pct"] == pytest.approx(pz)
    assert f"Controller I (ride): certified γ = {g['gamma']:.4f}" in text
