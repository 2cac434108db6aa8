"""PNG plots of a HIL run, laid out like the paper's Fig. 4-7 (time responses under the road input)."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from suspension_core.errors import ArtifactError
from suspension_core.paths import read_json_object

__all__ = ["PLOT_FILE", "load_signals", "plot_run"]

log = logging.getLogger(__name__)

PLOT_FILE = "response.png"


def load_signals(run_dir: Path) -> dict[str, np.ndarray]:
    """The columns of ``<run_dir>/signals.csv`` as arrays keyed by column name."""
    path = Path(run_dir) / "signals.csv"
    try:
        data = np.genfromtxt(path, delimiter=",", names=True)
    except OSError as exc:
        raise ArtifactError(f"{path}: cannot read ({exc})") from None
    if data.dtype.names is None or "t" not in data.dtype.names:
        raise ArtifactError(f"{path}: not a HIL signals file (no 't' column)")
    return {n: np.atleast_1d(data[n]) for n in data.dtype.names}


def plot_run(run_dir: Path, config=None) -> Path:
    """Write ``response.png``: body heave and pitch acceleration, suspension-deflection ratio,
    dynamic tyre-load ratio and actuator force (front and rear), against time.

    The limits (zmax, umax, static tyre loads at the run's body mass) come from ``config`` (default:
    the shipped configuration) and the scenario recorded in ``metrics.json``.
    """
    from suspension_core.config import load_config

    cfg = config or load_config()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run_dir = Path(run_dir)
    s = load_signals(run_dir)
    meta = {}
    mpath = run_dir / "metrics.json"
    if mpath.is_file():
        meta = read_json_object(mpath)
    mass = (meta.get("scenario") or {}).get("mass") or cfg.vehicle.ms
    zmax, umax = cfg.design.zmax, cfg.design.umax
    ft = cfg.vehicle.static_tyre_loads(mass)
    title = run_dir.name + (" (partial)" if meta.get("partial") else "")
    t = s["t"]
    fig, ax = plt.subplots(5, 1, figsize=(8, 11), sharex=True, constrained_layout=True)
    ax[0].plot(t, s["d2zc"], lw=0.8)
    ax[0].set_ylabel("body accel.\n$\\ddot z_c$ [m/s$^2$]")
    ax[1].plot(t, s["d2phi"], lw=0.8)
    ax[1].set_ylabel("pitch accel.\n$\\ddot\\varphi$ [rad/s$^2$]")
    for key, lab in (("defl_f", "front"), ("defl_r", "rear")):
        ax[2].plot(t, s[key] / zmax, lw=0.8, label=lab)
    ax[2].set_ylabel("deflection\n$(z_s-z_u)/z_{max}$")
    kt_load_f = (ft[0] - s["tyre_load_f"]) / ft[0] if "tyre_load_f" in s else None
    if kt_load_f is not None:
        ax[3].plot(t, kt_load_f, lw=0.8, label="front")
        ax[3].plot(t, (ft[1] - s["tyre_load_r"]) / ft[1], lw=0.8, label="rear")
    ax[3].set_ylabel("dynamic/static\ntyre load")
    ax[4].plot(t, s["u_applied_f"], lw=0.8, label="front")
    ax[4].plot(t, s["u_applied_r"], lw=0.8, label="rear")
    ax[4].set_ylabel("force [N]")
    ax[4].set_xlabel("time [s]")
    for a, lim in ((ax[2], 1.0), (ax[3], 1.0), (ax[4], umax)):
        a.axhline(lim, color="k", ls=":", lw=0.8)
        a.axhline(-lim, color="k", ls=":", lw=0.8)
        a.legend(loc="upper right", fontsize=8)
    for a in ax:
        a.grid(True, lw=0.3)
    ax[0].set_title(title)
    out = run_dir / PLOT_FILE
    tmp = out.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=110, metadata={"Software": None})
    plt.close(fig)
    tmp.replace(out)
    log.info("wrote %s", out)
    return out
