"""Bad input everywhere a user types or loads something (issue 8, item 4).

* every key of the configuration schema, found by walking the dataclasses: a wrong type, a boolean for a
  number, NaN/inf, a huge integer, and (where the field has bounds) an out-of-range value; unknown and
  missing keys; files that are not TOML, missing, or directories;
* the value-taking arguments of every subcommand;
* ``gain.json``: old format, edited (checksum), another spec or DBC, and every field's type and range,
  refused by ``read_gain``, ``export`` and ``hil``;
* refused input leaves nothing written.

Each refusal: exit status 2, exactly one line on stderr naming the offending key/value, no traceback.
"""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys
import typing
from pathlib import Path

import numpy as np
import pytest
from tomlcases import DROP, dumps, mutate, set_dotted

from can_bus.fingerprint import dbc_record
from suspension.cli import EXIT_CODES, main
from suspension_core.config import DEFAULT_CONFIG, ProjectConfig, load_config
from suspension_core.errors import ArtifactError
from synthesis.artifact import FORMAT, canonical_checksum, read_gain, write_gain

DATA = Path(__file__).parent / "data"
GAIN_I = DATA / "gain_pang2019_I.json"
ROOT = Path(__file__).resolve().parents[1]


# ---------------------------------------------------------------------------------------------------------
# helpers

def shipped() -> dict:
    import tomllib

    return tomllib.loads(DEFAULT_CONFIG.read_text("utf-8"))


def mutated(dotted: str, value) -> dict:
    return mutate(shipped(), dotted, value)


def refused(capsys, argv: list[str], *needles: str) -> str:
    """Run the CLI in-process; assert exit 2 and one stderr line holding every needle; return the line."""
    rc = main(argv)
    cap = capsys.readouterr()
    lines = [ln for ln in cap.err.splitlines() if ln.strip()]
    assert rc == 2, (rc, cap.err)
    assert len(lines) == 1, cap.err
    assert "Traceback" not in cap.err
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


def leaves(cls=ProjectConfig, prefix: str = ""):
    """(dotted key, dataclass field, type) of every leaf of the schema."""
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        key = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(hints[f.name]):
            yield from leaves(hints[f.name], key + ".")
        else:
            yield key, f, hints[f.name]


def _numeric(tp) -> bool:
    return tp in (int, float) or float in typing.get_args(tp)


def bad_values():
    """(dotted key, bad value, why) for every leaf of the schema."""
    for key, f, tp in leaves():
        if tp is str:
            yield key, 2019, "number-for-string"
            yield key, ["x"], "list-for-string"
        elif tp is bool:
            yield key, 1, "integer-for-bool"
            yield key, "yes", "string-for-bool"
        else:
            yield key, "12", "string-for-number"
            yield key, True, "bool-for-number"
            yield key, [1.0], "list-for-number"
            yield key, {"x": 1.0}, "table-for-number"
            if tp is int:
                yield key, 1.5, "float-for-integer"
            if float in (tp, *typing.get_args(tp)):
                yield key, math.nan, "nan"
                yield key, math.inf, "inf"
                yield key, -math.inf, "minus-inf"
                yield key, 10**400, "integer-too-large-for-float"
        m = f.metadata
        if _numeric(tp):
            if m.get("gt") is not None:
                yield key, float(m["gt"]) if tp is not int else int(m["gt"]), "at-exclusive-lower-bound"
            if m.get("ge") is not None:
                yield key, m["ge"] - 1, "below-lower-bound"
            if m.get("le") is not None:
                yield key, m["le"] * 10 + 1 if tp is int else m["le"] * 1.5 + 1, "above-upper-bound"
                yield key, 10**30, "huge-integer"
            if m.get("lt") is not None:
                yield key, m["lt"], "at-exclusive-upper-bound"
        if m.get("choices"):
            yield key, "not-a-choice", "not-a-choice"
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            yield key, DROP, "missing"
    # cross-field and special values
    yield "design.w_l2_bound", "off", "l2-bound-word"
    yield "design.w_l2_bound", -0.5, "l2-bound-negative"
    yield "design.umax", 5000.0, "force-beyond-dbc"
    yield "name", "pang 2019", "name-with-space"
    for section in ("vehicle", "design", "controller", "can"):
        yield f"{section}.colour", "red", "unknown-key"
        yield section, DROP, "missing-section"
        yield section, 3, "number-for-section"
    yield "colour", "red", "unknown-top-level-key"


BAD = [pytest.param(k, v, id=f"{k}-{why}") for k, v, why in bad_values()]


def test_the_walk_covers_every_key():
    keys = {k for k, _, _ in leaves()}
    assert len(keys) == 1 + 14 + 9 + 1 + 6          # name, vehicle, design, controller, can
    assert keys == {k for k, _, why in bad_values() if why.startswith(("string-for", "number-for-string",
                                                                       "integer-for-bool"))}


@pytest.mark.parametrize("dotted, value", BAD)
def test_every_bad_config_key_exits_2_with_one_line(tmp_path, capsys, dotted, value):
    f = tmp_path / "bad.toml"
    f.write_text(dumps(mutated(dotted, value)), encoding="utf-8")
    build = tmp_path / "build"
    line = refused(capsys, ["synth", "--config", str(f), "--controller", "III", "--build-dir", str(build)],
                   "suspension synth: error: ConfigError: ")
    assert dotted in line
    if value is not DROP:
        shown = repr(value) if not isinstance(value, float) or math.isfinite(value) else str(value)
        assert shown in line or (isinstance(value, dict)), line
    else:
        assert "missing" in line
    assert not build.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["bad.toml"]


@pytest.mark.parametrize("content, needle", [
    pytest.param("this is not toml", "not valid TOML", id="not-toml"),
    pytest.param('{"name": "pang2019"}', "not valid TOML", id="json"),
    pytest.param(b"name = '\xff'", "not valid TOML", id="not-utf8"),
    pytest.param("", "name: missing key", id="empty"),
    pytest.param(None, "cannot read", id="missing-file"),
    pytest.param("DIR", "cannot read", id="directory"),
])
def test_unreadable_config_files(tmp_path, capsys, content, needle):
    f = tmp_path / "c.toml"
    if content == "DIR":
        f.mkdir()
    elif isinstance(content, bytes):
        f.write_bytes(content)
    elif content is not None:
        f.write_text(content, encoding="utf-8")
    for cmd in (["synth", "--build-dir", str(tmp_path / "b")], ["hil", "--runs-dir", str(tmp_path / "r")],
                ["export", "--gain", str(GAIN_I), "--out", str(tmp_path / "c")], ["bus", "load"]):
        refused(capsys, cmd + ["--config", str(f)], needle)
    assert sorted(p.name for p in tmp_path.iterdir()) == (["c.toml"] if content is not None else [])


def test_subprocess_entry_point_gives_one_line(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text(dumps(mutated("vehicle.ms", math.nan)), encoding="utf-8")
    r = subprocess.run([sys.executable, "-m", "suspension.cli", "synth", "--config", str(f),
                        "--build-dir", str(tmp_path / "b")], capture_output=True, text=True, timeout=120, check=False)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    line = "suspension synth: error: ConfigError: vehicle.ms = nan: expected a finite number"
    assert r.stderr.strip().splitlines() == [line]


# ---------------------------------------------------------------------------------------------------------
# command-line values

ARGS = [
    # hil
    (["hil", "--duration", "-1"], "duration = -1.0"),
    (["hil", "--duration", "nan"], "duration = nan"),
    (["hil", "--duration", "1e9"], "duration = 1000000000.0"),
    (["hil", "--speed", "0"], "speed = 0.0"),
    (["hil", "--speed", "inf"], "speed = inf"),
    (["hil", "--speed", "ramp:20:x:30"], "speed 'ramp:20:x:30'"),
    (["hil", "--speed", "ramp:20:120"], "speed 'ramp:20:120'"),
    (["hil", "--speed", "brake:30:100:6"], "speed 'brake:30:100:6'"),
    (["hil", "--speed", "brake:100:30:0"], "deceleration 0.0"),
    (["hil", "--speed", "pwl:0:20,0:30"], "speed 'pwl:0:20,0:30'"),
    (["hil", "--speed", "const:0"], "speed 'const:0'"),
    (["hil", "--speed", "const:400"], "400 km/h"),
    (["hil", "--speed", "warp:9"], "speed 'warp:9'"),
    (["hil", "--mass", "-5"], "mass = -5.0"),
    (["hil", "--mass", "1e400"], "mass = inf"),
    (["hil", "--seed", "-1"], "seed = -1"),
    (["hil", "--faults", "garbage"], "'garbage'"),
    (["hil", "--faults", "loss:2"], "loss = 2.0"),
    (["hil", "--faults", "loss:nan"], "loss = nan"),
    (["hil", "--faults", ""], "faults ''"),
    (["hil", "--bus", "nonsense"], "'nonsense'"),
    (["hil", "--bus", "socketcan:"], "'socketcan:'"),
    (["hil", "--delay", "foo"], "delay 'foo'"),
    (["hil", "--delay", "constant:nan"], "delay mean = nan"),
    (["hil", "--delay", "random:10:5"], "delay lo"),
    (["hil", "--class", "Z"], "'Z'"),
    (["hil", "--gain", "/nonexistent/gain.json"], "/nonexistent/gain.json not found"),
    (["hil", "--gain", str(DATA)], "is a directory"),
    (["hil", "--gain", str(ROOT / "README.md")], "not valid JSON"),
    (["hil", "--gain", str(GAIN_I), "--name", "../escape", "--duration", "0.002"], "'../escape'"),
    # synth
    (["synth", "--solver", "NOPE", "--controller", "III"], "'NOPE'"),
    (["synth", "--method", "rcc", "--controller", "III"], "--method rcc"),
    # export / certify
    (["export", "--gain", "/nonexistent/gain.json"], "cannot read"),
    (["export", "--gain", str(DATA)], "is a directory"),
    (["certify", "--gain", str(DATA)], "is a directory"),
    # report, demo (checked before anything runs)
    (["report", "--bump-duration", "-1"], "bump duration = -1.0"),
    (["report", "--random-duration", "nan"], "random-road duration = nan"),
    (["report", "--controllers", "IV"], "controller 'IV': expected some of I, II, III, or <controller>-<method>"),
    (["report", "--controllers", "I-best"], "controller 'I-best'"),
    (["report", "--controllers", "I", "I"], "each at most once"),
    (["demo", "--bus", "nonsense"], "'nonsense'"),
    (["demo", "--bump-duration", "-1"], "--bump-duration -1.0"),
    (["demo", "--random-duration", "inf"], "--random-duration inf"),
    # bus
    (["bus", "load", "--rate", "0"], "rate_hz = 0.0"),
    (["bus", "load", "--rate", "-1"], "rate_hz = -1.0"),
    (["bus", "load", "--rate", "nan"], "rate_hz = nan"),
    (["bus", "which", "nonsense:x"], "'nonsense:x'"),
]


@pytest.mark.parametrize("argv, needle", [pytest.param(a, n, id=" ".join(a)) for a, n in ARGS])
def test_bad_argument_values_exit_2_with_one_line(tmp_path, capsys, monkeypatch, argv, needle):
    monkeypatch.chdir(tmp_path)         # default output folders (build/, runs/, reports/) would land here
    if argv[0] == "hil" and "--gain" not in argv:
        argv = argv + ["--gain", str(GAIN_I)]   # a valid gain, so that the value itself is what is refused
    dirs = {"hil": ["--runs-dir", "runs"], "synth": ["--build-dir", "build"], "report": ["--out", "rep"],
            "demo": ["--build-dir", "build", "--runs-dir", "runs", "--reports-dir", "rep"]}
    refused(capsys, argv + dirs.get(argv[0], []), needle)
    assert list(tmp_path.iterdir()) == []


ARGPARSE = [
    ["hil", "--duration", "abc"], ["hil", "--seed", "1e3"], ["hil", "--controller", "IV"], ["hil", "--road", "gravel"],
    ["hil", "--mode", "slow"], ["synth", "--controller", "IV"], ["synth", "--method", "best"],
    ["synth", "--form", "x"], ["export"], ["certify"], ["hil", "--firmware-impl", "rust"],
    ["demo", "--bump-duration", "x"], ["bus", "load", "--rate", "fast"], ["nonsense"],
]


@pytest.mark.parametrize("argv", [pytest.param(a, id=" ".join(a)) for a in ARGPARSE])
def test_argparse_errors_are_usage_plus_one_error_line(capsys, argv):
    with pytest.raises(SystemExit) as ei:
        main(argv)
    assert ei.value.code == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert lines[0].startswith("usage: suspension") and "Traceback" not in err
    assert [ln for ln in lines if "error:" in ln] == [lines[-1]] and lines[-1].startswith("suspension")


# ---------------------------------------------------------------------------------------------------------
# paths: a file where a directory is expected, a directory that cannot be created

def test_output_directory_that_is_a_file_is_refused(tmp_path, capsys):
    f = tmp_path / "afile"
    f.write_text("keep me")
    refused(capsys, ["synth", "--controller", "III", "--build-dir", str(f)], "--build-dir", "not a directory")
    refused(capsys, ["hil", "--gain", str(GAIN_I), "--runs-dir", str(f)], "--runs-dir", "not a directory")
    refused(capsys, ["hil", "--gain", str(GAIN_I), "--runs-dir", str(f / "sub")], "cannot be created")
    refused(capsys, ["export", "--gain", str(GAIN_I), "--out", str(f), "--no-arm"], "--out", "not a directory")
    refused(capsys, ["demo", "--reports-dir", str(f), "--build-dir", str(tmp_path / "b"),
                     "--runs-dir", str(tmp_path / "r")], "--reports-dir")
    assert f.read_text() == "keep me" and sorted(p.name for p in tmp_path.iterdir()) == ["afile"]


def test_export_never_replaces_a_folder_it_did_not_write(tmp_path, capsys):
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep me")
    refused(capsys, ["export", "--gain", str(GAIN_I), "--out", str(mine), "--no-arm"], "'notes.txt'")
    out = tmp_path / "proj" / "c"
    (tmp_path / "proj" / "obj").mkdir(parents=True)
    (tmp_path / "proj" / "obj" / "thesis.tex").write_text("keep me too")
    refused(capsys, ["export", "--gain", str(GAIN_I), "--out", str(out), "--no-arm"], "object directory", "thesis.tex")
    assert (mine / "notes.txt").read_text() == "keep me"
    assert (tmp_path / "proj" / "obj" / "thesis.tex").read_text() == "keep me too" and not out.exists()
    assert not list(tmp_path.rglob(".export-*"))


# ---------------------------------------------------------------------------------------------------------
# gain.json

def _load(p: Path = GAIN_I) -> dict:
    return json.loads(p.read_text(encoding="utf-8"))


def _reseal(d: dict) -> dict:
    """A deliberately edited document with a valid checksum, so that the field checks see the edit."""
    d = {k: v for k, v in d.items() if k != "checksum"}
    return {**d, "checksum": canonical_checksum(d)}


def _put(tmp_path: Path, d: dict | str, reseal: bool = True) -> Path:
    p = tmp_path / "pang2019_I" / "gain.json"
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(d if isinstance(d, str) else json.dumps(_reseal(d) if reseal else d), encoding="utf-8")
    return p


def test_shipped_gains_are_format_2_and_valid():
    for p in sorted(DATA.glob("gain_*.json")):
        d = _load(p)
        assert d["format"] == FORMAT == "suspension-gain/2"
        art = read_gain(p)
        assert art.dbc["file"] == "suspension.dbc" and len(art.dbc["sha256"]) == 64
        assert art.spec_hash == load_config().spec_hash()


def test_write_then_read_round_trips_and_the_writer_refuses_what_the_reader_would(tmp_path):
    art = read_gain(GAIN_I)
    p = write_gain(tmp_path / "g.json", art)
    back = read_gain(p)
    assert np.array_equal(back.K, art.K) and back.dbc == art.dbc and back.tau_certified_s == art.tau_certified_s
    assert _load(p)["checksum"] == _load(GAIN_I)["checksum"]     # deterministic: same fields, same checksum
    bad = dataclasses.replace(art, K=art.K[:, :3])
    with pytest.raises(ArtifactError, match=r"K has shape \(2, 3\)"):
        write_gain(tmp_path / "bad" / "g.json", bad)
    assert not (tmp_path / "bad").exists()


def _edit(key, value):
    def f(d):
        set_dotted(d, key, value)
    return f


FIELD_CASES = [
    ("K", [[1.0, 2.0]], "K has shape"),
    ("K", "K", "expected a list of rows"),
    ("K.0", [True] * 10, "K[0,0] = True: expected a number"),
    ("K.1", ["1"] * 10, "K[1,0] = '1': expected a number"),
    ("K.1", [1.0] * 9, "rows of lengths"),
    ("state_names", ["x"] * 9, "state_units has 10 entries: expected 9"),
    ("state_names", [1] * 10, "state_names = [1, 1"),
    ("state_units", ["m"] * 3, "state_units has 3 entries: expected 10"),
    ("input_names", ["uf [N]"], "input_names has 1 entries: expected 2"),
    ("gamma", 0, "gamma = 0: expected a finite number > 0"),
    ("gamma", "8.5", "gamma = '8.5'"),
    ("gamma", True, "gamma = True"),
    ("preview", "yes", "preview = 'yes': expected true or false"),
    ("tau_certified_s", [0.01, 0.005], "tau_certified_s = [0.01, 0.005]: expected two finite non-negative"),
    ("tau_certified_s", [-0.001, 0.005], "tau_certified_s = [-0.001, 0.005]"),
    ("tau_certified_s", [0.005], "tau_certified_s = [0.005]"),
    ("masses_kg", [0.0, 759.0], "masses_kg = [0.0, 759.0]: expected two finite positive"),
    ("masses_kg", [621.0, "759"], "masses_kg = [621.0, '759']"),
    ("w_l2_bound", -0.05, "w_l2_bound = -0.05"),
    ("spec_hash", "abc", "spec_hash = 'abc': expected [0-9a-f]{64}"),
    ("name", "", "name = ''"),
    ("solver", [], "solver = []: expected an object"),
    ("dbc", "suspension.dbc", "dbc = 'suspension.dbc'"),
    ("dbc.sha256", "x", "sha256 = 'x'"),
    ("method", DROP, "missing key 'method'"),
    ("gamma", DROP, "missing key 'gamma'"),
    ("colour", "red", "unknown key 'colour'"),
    ("format", "suspension-gain/1", "format = 'suspension-gain/1': expected 'suspension-gain/2'"),
    ("format", DROP, "format = no format field: expected 'suspension-gain/2'"),
]


@pytest.mark.parametrize("key, value, needle", [pytest.param(*c, id=f"{c[0]}-{c[1]!r}"[:40]) for c in FIELD_CASES])
def test_every_gain_field_is_checked(tmp_path, key, value, needle):
    d = _load()
    _edit(key, value)(d)
    p = _put(tmp_path, d)
    with pytest.raises(ArtifactError) as ei:
        read_gain(p)
    msg = str(ei.value)
    assert needle in msg and str(p) in msg and len(msg.splitlines()) == 1, msg


@pytest.mark.parametrize("text, needle", [
    pytest.param(None, "checksum mismatch: the file was edited or corrupted; regenerate it with `suspension synth`",
                 id="hand-edited"),
    pytest.param("", "not valid JSON", id="empty"),
    pytest.param("[1, 2]", "expected a JSON object, found list", id="list"),
    pytest.param('{"format": "suspension-gain/2", "K": [[1', "not valid JSON", id="truncated"),
    pytest.param("NOCHECKSUM", "checksum = None: missing", id="no-checksum"),
    pytest.param("NAN", "checksum mismatch", id="nan-in-K"),
])
def test_corrupted_or_edited_gain_is_refused(tmp_path, text, needle):
    d = _load()
    if text is None:
        d["K"][0][0] *= 1.0001                       # a hand edit: checksum not updated
        text = json.dumps(d)
    elif text == "NOCHECKSUM":
        del d["checksum"]
        text = json.dumps(d)
    elif text == "NAN":
        d["K"][0][0] = float("nan")
        text = json.dumps(d)
    p = _put(tmp_path, text)
    with pytest.raises(ArtifactError) as ei:
        read_gain(p)
    assert needle in str(ei.value) and len(str(ei.value).splitlines()) == 1


def _other_dbc(d: dict) -> None:
    d["dbc"] = {"file": "other.dbc", "frames": ["PlantSensors", "ActuatorCmd"], "sha256": "ab" * 32}


GAIN_REFUSALS = [
    pytest.param(lambda d: d["K"][0].__setitem__(0, d["K"][0][0] + 1.0), False, ["checksum mismatch"], id="edited"),
    pytest.param(_edit("format", "suspension-gain/1"), True, ["format = 'suspension-gain/1'", "suspension synth"],
                 id="format-1"),
    pytest.param(_edit("spec_hash", "0" * 64), True,
                 ["spec_hash 000000000000... differs", "3b780ec4c610...", "suspension synth"], id="other-spec"),
    pytest.param(_other_dbc, True, ["'other.dbc' sha256 abababababab...", "'suspension.dbc' is sha256 ",
                                    "suspension synth"], id="other-dbc"),
]


@pytest.mark.parametrize("mutate, reseal, needles", GAIN_REFUSALS)
def test_export_and_hil_refuse_bad_gains_and_write_nothing(tmp_path, capsys, mutate, reseal, needles):
    d = _load()
    mutate(d)
    p = _put(tmp_path, d, reseal=reseal)
    refused(capsys, ["export", "--gain", str(p), "--no-arm"], "suspension export: error: ArtifactError: ", *needles)
    refused(capsys, ["hil", "--gain", str(p), "--runs-dir", str(tmp_path / "runs"), "--duration", "0.01"],
            "suspension hil: error: ArtifactError: ", *needles)
    assert sorted(x.name for x in p.parent.iterdir()) == ["gain.json"] and not (tmp_path / "runs").exists()


def test_hil_refuses_a_stale_build_gain(tmp_path, capsys):
    d = _load()
    d["format"] = "suspension-gain/1"
    del d["dbc"], d["checksum"]
    build = tmp_path / "build"
    _put(build, d, reseal=False)
    line = refused(capsys, ["hil", "--build-dir", str(build), "--runs-dir", str(tmp_path / "runs")],
                   "format = 'suspension-gain/1': expected 'suspension-gain/2'; regenerate it with `suspension synth`")
    assert str(build / "pang2019_I" / "gain.json") in line and not (tmp_path / "runs").exists()


def test_synth_solves_again_over_a_stale_gain(tmp_path, cfg):
    """The demo's `synthesise or reuse` step: a refused build/<name>/gain.json is replaced, not an error."""
    from synthesis.pipeline import synthesize

    art, path, reused = synthesize(cfg, "III", tmp_path, dbc=dbc_record())
    assert not reused
    d = _load(path)
    d["format"] = "suspension-gain/1"
    del d["checksum"], d["dbc"]
    path.write_text(json.dumps(d))
    _, path2, reused2 = synthesize(cfg, "III", tmp_path, dbc=dbc_record())
    assert path2 == path and not reused2 and read_gain(path).dbc == art.dbc
    d = _load(path)
    d["gamma"] *= 0.5                                     # hand-edited: checksum mismatch -> solved again
    path.write_text(json.dumps(d))
    assert synthesize(cfg, "III", tmp_path, dbc=dbc_record())[2] is False
    assert synthesize(cfg, "III", tmp_path, dbc=dbc_record())[2] is True     # and now reused


# ---------------------------------------------------------------------------------------------------------
# exit codes

def test_exit_codes_are_documented_in_help_and_readme(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert "## Exit codes" in readme
    for code in EXIT_CODES:
        assert f"  {code} " in out
        assert f"| {code} |" in readme
    assert set(EXIT_CODES) == {0, 1, 2, 4, 5, 130}
