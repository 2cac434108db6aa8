"""The base's file helpers: the atomic text write and the one reader of a JSON artifact."""

from __future__ import annotations

import os
import stat

import pytest

from suspension_core.errors import ArtifactError
from suspension_core.paths import read_json_object, write_text_atomic


def test_atomic_write_keeps_the_umask_mode_and_leaves_no_temporary(tmp_path):
    """The written file has the mode a plain ``open`` gives under the umask (a temporary from mkstemp would
    keep 0600 through the rename), with and without ``fsync``; a replaced file is replaced whole."""
    old = os.umask(0o022)
    try:
        plain = tmp_path / "plain.txt"
        plain.write_text("x")
        for fsync in (False, True):
            p = write_text_atomic(tmp_path / "sub" / f"a{fsync}.json", "{}", fsync=fsync)
            assert stat.S_IMODE(p.stat().st_mode) == stat.S_IMODE(plain.stat().st_mode) == 0o644
            write_text_atomic(p, "[1]", fsync=fsync)
            assert p.read_text() == "[1]"
    finally:
        os.umask(old)
    assert sorted(q.name for q in (tmp_path / "sub").iterdir()) == ["aFalse.json", "aTrue.json"]


def test_atomic_write_failure_leaves_the_old_file_and_no_temporary(tmp_path):
    p = write_text_atomic(tmp_path / "a.txt", "old")
    with pytest.raises(UnicodeEncodeError):
        write_text_atomic(p, "bad \udc80 surrogate")
    assert p.read_text() == "old" and [q.name for q in tmp_path.iterdir()] == ["a.txt"]


@pytest.mark.parametrize("content, needle", [
    (None, r"cannot read \(No such file or directory\): run `x` first$"),
    ("DIR", r"cannot read \(Is a directory\): run `x` first$"),
    (b"\xff\xfe{}", r"not valid JSON \(not UTF-8: invalid start byte at byte 0\)$"),
    ("", r"not valid JSON \(Expecting value: line 1 column 1 \(char 0\)\)$"),
    ('{"a": [1', r"not valid JSON \("),
    ("[" * 100000 + "]" * 100000, r"not valid JSON \("),
    ("[1, 2]", r"expected a JSON object, found list$"),
    ("null", r"expected a JSON object, found NoneType$"),
])
def test_json_artifact_refusals_are_one_line_naming_the_file(tmp_path, content, needle):
    p = tmp_path / "m.json"
    if content == "DIR":
        p.mkdir()
    elif isinstance(content, bytes):
        p.write_bytes(content)
    elif content is not None:
        p.write_text(content)
    with pytest.raises(ArtifactError, match=needle) as ei:
        read_json_object(p, missing_hint=": run `x` first" if content in (None, "DIR") else "")
    msg = str(ei.value)
    assert msg.startswith(f"{p}: ") and "\n" not in msg


def test_json_artifact_reads_an_object(tmp_path):
    p = tmp_path / "m.json"
    p.write_text('{"format": "x/1", "v": [1.5, null]}')
    assert read_json_object(p) == {"format": "x/1", "v": [1.5, None]}
