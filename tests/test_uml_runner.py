"""The UML runner (umlrun, scripts/uml-run): output, exit status, vcan0, cleanup.

Tests that boot a kernel skip, with the reason, only where ``linux.uml`` or
its CAN modules are missing (``.ci/install-uml`` installs them; CI has them).
"""

from __future__ import annotations

import dataclasses
import io
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from umlrun.guest import EXIT_RUNNER_FAILED, render_init
from umlrun.host import CAN_MODULES, UmlNotInstalled, UmlSetup, discover
from umlrun.runner import EXIT_TIMEOUT, group_alive, run

ROOT = Path(__file__).resolve().parent.parent
UML_RUN = ROOT / "scripts" / "uml-run"
VCAN_UP = ROOT / "scripts" / "vcan-up"

try:
    discover()
    _MISSING = ""
except UmlNotInstalled as exc:
    _MISSING = str(exc)


@pytest.fixture()
def need_uml() -> None:
    if _MISSING:
        pytest.skip(f"UML not installed: {_MISSING}")


def _uml_run(*args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, str(UML_RUN), *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout, stdin=subprocess.DEVNULL)


def _uml_dirs() -> set[str]:
    return {p.name for p in Path(tempfile.gettempdir()).glob("uml-run-*")}


# --- no kernel needed ---------------------------------------------------------------------------


def test_missing_kernel_names_install_script(tmp_path: Path) -> None:
    with pytest.raises(UmlNotInstalled, match=r"install user-mode-linux: \.ci/install-uml"):
        run(["true"], kernel=tmp_path / "linux.uml")


def test_cli_missing_kernel_exit_status(tmp_path: Path) -> None:
    proc = _uml_run("--kernel", str(tmp_path / "nope"), "--", "true")
    assert proc.returncode == EXIT_RUNNER_FAILED
    assert ".ci/install-uml" in proc.stderr


def test_cli_requires_command() -> None:
    proc = _uml_run("--")
    assert proc.returncode == 2
    assert "no command given" in proc.stderr


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"mem": "lots"}, r"mem='lots': expected a size"),
    ({"mem": "1M"}, r"expected at least 64M"),
    ({"timeout": 0}, r"timeout=0: expected a positive"),
    ({"iface": "bad name"}, r"iface='bad name'"),
])
def test_rejects_bad_arguments(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        run(["true"], **kwargs)


def test_init_script_loads_modules_in_order() -> None:
    setup = UmlSetup(kernel=Path("/usr/bin/linux.uml"), version="6.1.176",
                         modules=tuple(Path("/m/kernel") / m for m in CAN_MODULES),
                         ip=Path("/usr/sbin/ip"), insmod=Path("/usr/sbin/insmod"))
    text = render_init(setup, Path("/tmp/w"), ["echo", "a b"], cwd="/work", fd=True)
    positions = [text.index(f"/m/kernel/{m}") for m in CAN_MODULES]
    assert positions == sorted(positions)
    assert "ip link add dev vcan0 type vcan" in text
    assert "mtu 72" in text
    assert "echo 'a b' </dev/null >\"$W/stdout\"" in text
    no_kmod = render_init(dataclasses.replace(setup, insmod=None), Path("/tmp/w"), ["true"], cwd="/")
    assert "finit_module" in no_kmod and "insmod" not in no_kmod.replace("insmod (kmod)", "")


# --- booting UML --------------------------------------------------------------------------------


def test_stdout_and_exit_status_pass_through(need_uml: None) -> None:
    proc = _uml_run("-q", "--", "sh", "-c", "echo out-line; echo err-line >&2; exit 3")
    assert proc.returncode == 3, proc.stderr
    assert proc.stdout == "out-line\n", "stdout must carry the command's output only (no boot noise)"
    assert "err-line" in proc.stderr


def test_signal_status_and_binary_output(need_uml: None) -> None:
    payload = bytes(range(256))
    out = io.BytesIO()
    result = run([sys.executable, "-c", "import sys, os; sys.stdout.buffer.write(bytes(range(256))); "
                      "sys.stdout.flush(); os.kill(os.getpid(), 15)"], stdout=out, stderr=io.BytesIO())
    assert result.returncode == 128 + 15
    assert out.getvalue() == payload


def test_vcan0_up_inside_with_environment(need_uml: None, tmp_path: Path) -> None:
    env = dict(os.environ, UML_TEST_TOKEN="tok en'$x")
    script = ("import os, sys; n='/sys/class/net/vcan0/'; r=lambda f: open(n+f).read().strip(); "
              "print(r('type'), int(r('flags'), 16) & 1, r('mtu')); print(os.environ['UML_TEST_TOKEN']); "
              "print(os.getcwd()); print(sys.prefix)")
    result = run([sys.executable, "-c", script], capture=True, cwd=tmp_path, env=env)
    assert result.returncode == 0, result.stderr
    lines = result.stdout.decode().splitlines()
    assert lines[0] == "280 1 16", "vcan0 must exist (ARPHRD_CAN), be up and classic (mtu 16)"
    assert lines[1] == "tok en'$x"
    assert lines[2] == str(tmp_path)
    assert lines[3] == sys.prefix
    assert result.boot_s is not None and result.boot_s < 60


def test_fd_mtu_and_vcan_up_script(need_uml: None) -> None:
    cmd = f"{VCAN_UP} vcan1 >/dev/null && {VCAN_UP} --fd vcan1 && cat /sys/class/net/vcan0/mtu /sys/class/net/vcan1/mtu"
    result = run(["sh", "-c", cmd], capture=True, fd=True)
    assert result.returncode == 0, result.stderr
    assert result.stdout.decode().split() == ["vcan-up:", "vcan1", "is", "up", "(mtu", "72,", "CAN", "FD)", "72",
                                              "72"]


def test_cleans_up_processes_and_temp_dir(need_uml: None) -> None:
    before = _uml_dirs()
    result = run(["true"], capture=True)
    assert result.returncode == 0
    assert not result.workdir.exists()
    assert group_alive(result.pgid) == []
    assert _uml_dirs() <= before


def test_timeout_kills_the_kernel(need_uml: None) -> None:
    before = _uml_dirs()
    result = run(["sleep", "600"], capture=True, timeout=8)
    assert result.timed_out and result.returncode == EXIT_TIMEOUT
    assert result.total_s < 30
    assert group_alive(result.pgid) == []
    assert _uml_dirs() <= before


@pytest.mark.parametrize("fd", [False, True], ids=["classic", "fd"])
def test_socketcan_suite_through_runner(need_uml: None, fd: bool) -> None:
    """Real SocketCAN, end to end: the socketcan tests run inside UML via scripts/uml-run."""
    args = ["--fd"] if fd else []
    files = ["tests/test_socketcan.py"] + (["tests/test_can_factory.py"] if fd else [])
    proc = _uml_run(*args, "--timeout", "240", "--", "python", "-m", "pytest", "-m", "socketcan",
                    *files, "-q", "-p", "no:cacheprovider", "-rs")
    assert proc.returncode == 0, f"stdout:\n{proc.stdout}\nstderr:\n{proc.stderr}"
    if fd:  # raw classic, raw FD, the project's (FD) frames, and the bus factory on vcan0
        assert "4 passed" in proc.stdout and "skipped" not in proc.stdout, proc.stdout
    else:  # classic bus: only the raw classic test can run
        assert "1 passed, 2 skipped" in proc.stdout, proc.stdout
        assert "mtu is not 72" in proc.stdout
