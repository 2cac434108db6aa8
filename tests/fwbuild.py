"""Helper of the firmware-loop tests (test_c_firmware_loop, test_sched_firmware_loop): the Cortex-M4 build of a
generated firmware loop, checked the same way for the fixed-gain and the scheduled controller."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

from codegen import build

__all__ = ["check_arm_firmware_build"]


def check_arm_firmware_build(files: dict[str, str], tmp_path: Path, core: str) -> None:
    """Build ``files`` (the rendered C) for Cortex-M4 (``-Werror``: a warning fails) and check the loop object
    ``suspension_fw.o``: code under 4 KiB, no static RAM, ``suspension_fw_tick`` under 512 B of stack, and (with
    ``arm-none-eabi-nm``) no symbol it needs beyond the controller ``core``'s (``suspension_ctrl`` or
    ``suspension_sched``) init / step / fail-safe, the cantools pack / unpack it uses, memset and memcpy."""
    c_dir = tmp_path / "c"
    c_dir.mkdir()
    for name, text in files.items():
        (c_dir / name).write_text(text, encoding="utf-8")
    res = build.build_arm(c_dir, tmp_path / "arm")
    fw = res.size_of("suspension_fw.o")
    assert 0 < fw.text < 4096 and fw.data == 0 and fw.bss == 0
    assert dict(res.stack_bytes)["suspension_fw_tick"] < 512
    nm = shutil.which("arm-none-eabi-nm")
    if nm:
        undefined = set(subprocess.run([nm, "-u", str(tmp_path / "arm" / "suspension_fw.o")], check=True,
                                       capture_output=True, text=True).stdout.split()) - {"U"}
        allowed = {f"{core}_init", f"{core}_step", f"{core}_fail_safe", "suspension_actuator_cmd_pack",
                   "suspension_ctrl_status_pack", "suspension_plant_sensors_unpack", "memset", "memcpy"}
        assert undefined <= allowed, undefined - allowed
