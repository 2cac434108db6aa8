"""A fingerprint of the frames a gain depends on, recorded in ``gain.json`` and checked by ``export`` and ``hil``.

The gain's columns are the signals of ``PlantSensors`` and its rows the forces of ``ActuatorCmd``; the
fixed-point formats of the generated C follow their scales.  :func:`dbc_record` hashes a canonical
description of those two frames (id, length, and per signal: start bit, length, byte order, sign, scale,
offset, range, unit), so a gain made for another layout is refused while comments or unrelated frames
may change freely.

Examples
--------
>>> rec = dbc_record()
>>> rec["file"], rec["frames"], len(rec["sha256"])
('suspension.dbc', ['PlantSensors', 'ActuatorCmd'], 64)
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from can_bus.layout import DBC_PATH, load_database
from suspension_core.errors import ArtifactError

__all__ = ["GAIN_FRAMES", "dbc_description", "dbc_record"]

#: the frames whose layout a gain (and its generated C) depends on
GAIN_FRAMES = ("PlantSensors", "ActuatorCmd")


def dbc_description(path: str | Path = DBC_PATH) -> dict[str, Any]:
    """The canonical, JSON-able description of :data:`GAIN_FRAMES` in the DBC at ``path``.

    Raises
    ------
    ArtifactError
        the DBC cannot be loaded or lacks one of the frames.
    """
    db = load_database(path)
    out: dict[str, Any] = {}
    for name in GAIN_FRAMES:
        try:
            m = db.get_message_by_name(name)
        except KeyError:
            raise ArtifactError(f"DBC {str(path)!r}: no frame {name!r} (a gain needs {', '.join(GAIN_FRAMES)})") \
                from None
        out[name] = {
            "frame_id": int(m.frame_id), "length": int(m.length), "is_fd": bool(m.is_fd),
            "signals": [{"name": s.name, "start": int(s.start), "length": int(s.length), "byte_order": s.byte_order,
                         "signed": bool(s.is_signed), "scale": float(s.scale), "offset": float(s.offset),
                         "minimum": None if s.minimum is None else float(s.minimum),
                         "maximum": None if s.maximum is None else float(s.maximum), "unit": s.unit or ""}
                        for s in m.signals],
        }
    return out


def dbc_record(path: str | Path = DBC_PATH) -> dict[str, Any]:
    """``{"file": <name>, "frames": [...], "sha256": <hash of the canonical description>}``."""
    blob = json.dumps(dbc_description(path), sort_keys=True, separators=(",", ":"), allow_nan=False)
    return {"file": Path(path).name, "frames": list(GAIN_FRAMES), "sha256": hashlib.sha256(blob.encode()).hexdigest()}
