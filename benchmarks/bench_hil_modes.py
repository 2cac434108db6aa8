"""HIL in real time and over vcan0 (issue 6, part 7; the lockstep figure is benchmarks/bench_hil.py).

    python benchmarks/bench_hil_modes.py [--gain tests/data/gain_pang2019_I.json] [--quick]

Rows:

* ``realtime_virtual``: ``run_scenario(mode="realtime")`` over the in-process virtual bus (the
  firmware node in a thread), a 20 s class-B run of Controller I with tau(t): cycle jitter
  (actual start of each plant cycle minus its wall-clock schedule) p50 / p99 / max, deadline misses
  (no ActuatorCmd within the period of its sample), overruns (a cycle's work ending after the next
  sample instant), and the command latency (sensor frame sent -> ActuatorCmd received).
* ``vcan_uml_lockstep``: inside user-mode Linux (``scripts/uml-run --fd``) with the plant in one
  process and the firmware in another over SocketCAN vcan0, lockstep, 5 s: real-time factor
  (target >= 1).  Also the same inside UML over the virtual bus (one process), to separate the
  bus and process-switch cost from the rest; and both again with the compiled plant and the C
  firmware (``*_compiled``: ``plant_impl="c"``, ``firmware_impl="c"``).
* ``vcan_uml_realtime``: the same inside UML in real-time mode: jitter and misses.
* ``vcan_uml_compiled_engine``: inside UML, the compiled engine split over vcan0
  (:func:`hil.fastlock.run_compiled` with ``bus="socketcan:vcan0"``: the plant's C loop in this
  process, the C firmware served by C in ``python -m hil.fastnode``), a 20 s run:
  ``real_time_factor`` of the step loop, ``whole_real_time_factor`` of the whole call (the node
  process's start, the outputs).  ``virtual_uml_compiled_engine``: the same in-process in UML.
* ``pingpong_floor_us_per_round_trip``: inside UML, two processes exchanging one 48-byte and one
  6-byte frame per round trip over vcan0 with python-can and nothing else -- the least one lockstep
  step between two Python processes can cost there.  ``c_floor``: the same exchange between two C
  processes on raw sockets (``round_trip_us``), and the cost of one trivial system call
  (``syscall_us``, getppid) and of one ``clock_gettime`` (``clock_us``) inside UML -- what makes
  Python slow there (every system call and clock read traps into the guest kernel).

The UML rows are skipped (with the reason) where linux.uml is not installed.  Results go to
``benchmarks/results/hil_modes.json``.  The machine is shared: wall-clock figures vary run to run.
"""

from __future__ import annotations

import argparse
import json
import logging
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hil.runner import run_scenario  # noqa: E402
from hil.scenario import Scenario, parse_delay  # noqa: E402
from suspension_core.config import load_config  # noqa: E402
from umlrun.host import UmlNotInstalled, discover  # noqa: E402

log = logging.getLogger("bench_hil_modes")
RESULTS = ROOT / "benchmarks" / "results" / "hil_modes.json"
DEFAULT_GAIN = ROOT / "tests" / "data" / "gain_pang2019_I.json"

_INNER = r"""
import json, sys, tempfile
sys.path.insert(0, {root!r})
from hil.runner import run_scenario
from hil.scenario import Scenario, parse_delay
from suspension_core.config import load_config
cfg = load_config()
out = {{}}
warm = Scenario(controller={gain!r}, road="random", duration=0.05, delay=parse_delay("sine"), label="I")
run_scenario(warm, config=cfg, runs_dir=tempfile.mkdtemp(), plant_impl="c", firmware_impl="c")   # build the C
for key, bus, mode, plant, fw in {cases!r}:
    sc = Scenario(controller={gain!r}, road="random", duration={dur!r}, delay=parse_delay("sine"), label="I")
    r = run_scenario(sc, config=cfg, bus=bus, runs_dir=tempfile.mkdtemp(), mode=mode, plant_impl=plant,
                     firmware_impl=fw)
    out[key] = {{"timing": r.metrics["timing"], "rms_d2zc": r.metrics["ride"]["rms_d2zc"],
                "e2e_firmware": r.metrics["e2e"]["firmware"]}}
# the floor: the same exchange with no work at all -- a second process echoes a 6-byte frame for each
# 48-byte frame, python-can on both sides, blocking receives (what one lockstep step costs at least)
import subprocess, time, can
echo = ("import can,sys\n"
        "b = can.Bus(interface='socketcan', channel='vcan0', fd=True)\n"
        "print('READY', flush=True)\n"
        "while True:\n"
        "    m = b.recv(timeout=2.0)\n"
        "    if m is None or m.arbitration_id == 0x7FF: break\n"
        "    b.send(can.Message(arbitration_id=0x100, data=bytes(6), is_fd=True, is_extended_id=False))\n"
        "b.shutdown()\n")
p = subprocess.Popen([sys.executable, "-c", echo], stdout=subprocess.PIPE, text=True)
p.stdout.readline()
bus = can.Bus(interface="socketcan", channel="vcan0", fd=True)
msg = can.Message(arbitration_id=0x110, data=bytes(48), is_fd=True, is_extended_id=False)
n = 2000
t = time.perf_counter()
for _ in range(n):
    bus.send(msg)
    bus.recv(timeout=2.0)
out["pingpong_floor_us"] = (time.perf_counter() - t) / n * 1e6
bus.send(can.Message(arbitration_id=0x7FF, data=bytes(1), is_fd=True, is_extended_id=False))
bus.shutdown()
p.wait()
from hil.fastlock import run_compiled
for key, bus in (("vcan_uml_compiled_engine", "socketcan:vcan0"), ("virtual_uml_compiled_engine", "virtual")):
    sc = Scenario(controller={gain!r}, road="random", duration={cdur!r}, delay=parse_delay("sine"), label="I")
    t = time.perf_counter()
    r = run_compiled(sc, config=cfg, bus=bus, runs_dir=tempfile.mkdtemp())
    whole = time.perf_counter() - t
    out[key] = {{"timing": dict(r.metrics["timing"], whole_wall_s=whole, whole_real_time_factor={cdur!r} / whole),
                "rms_d2zc": r.metrics["ride"]["rms_d2zc"], "e2e_firmware": r.metrics["e2e"]["firmware"]}}
proc = subprocess.run([{floor!r}, "3000"], capture_output=True, text=True, timeout=300)
out["c_floor"] = dict(zip(proc.stdout.split()[::2], map(float, proc.stdout.split()[1::2])))
print("RESULT " + json.dumps(out))
"""

#: the C round-trip floor (two processes, raw CAN sockets on vcan0), built on the host, run inside UML
_FLOOR_C = r"""
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>
#include <time.h>
#include <net/if.h>
#include <sys/ioctl.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <linux/can.h>
#include <linux/can/raw.h>
static int open_can(void) {
    int s = socket(PF_CAN, SOCK_RAW, CAN_RAW), on = 1;
    struct ifreq ifr;
    struct sockaddr_can a;
    memset(&ifr, 0, sizeof ifr);
    memset(&a, 0, sizeof a);
    strcpy(ifr.ifr_name, "vcan0");
    if (s < 0 || ioctl(s, SIOCGIFINDEX, &ifr) < 0) { perror("vcan0"); exit(1); }
    setsockopt(s, SOL_CAN_RAW, CAN_RAW_FD_FRAMES, &on, sizeof on);
    a.can_family = AF_CAN;
    a.can_ifindex = ifr.ifr_ifindex;
    if (bind(s, (struct sockaddr *)&a, sizeof a) < 0) { perror("bind"); exit(1); }
    return s;
}
static double now(void) { struct timespec t; clock_gettime(CLOCK_MONOTONIC, &t); return t.tv_sec + t.tv_nsec * 1e-9; }
int main(int argc, char **argv) {
    int n = argc > 1 ? atoi(argv[1]) : 2000, i, s = open_can();
    struct canfd_frame f;
    double t0 = now(), sc, ct, rt;
    pid_t p;
    for (i = 0; i < 2000; i++) getppid();
    sc = (now() - t0) / 2000 * 1e6;
    t0 = now();
    for (i = 0; i < 2000; i++) now();
    ct = (now() - t0) / 2000 * 1e6;
    p = fork();
    if (p == 0) {
        int c = open_can();
        for (i = 0; i < n + 1; i++) {
            if (read(c, &f, sizeof f) < 0) _exit(1);
            f.can_id = 0x100; f.len = 8;
            if (write(c, &f, CANFD_MTU) < 0) _exit(1);
        }
        _exit(0);
    }
    memset(&f, 0, sizeof f);
    usleep(200000);
    f.can_id = 0x110; f.len = 48;
    if (write(s, &f, CANFD_MTU) < 0 || read(s, &f, sizeof f) < 0) return 1;
    t0 = now();
    for (i = 0; i < n; i++) {
        f.can_id = 0x110; f.len = 48;
        if (write(s, &f, CANFD_MTU) < 0 || read(s, &f, sizeof f) < 0) return 1;
    }
    rt = (now() - t0) / n * 1e6;
    waitpid(p, 0, 0);
    printf("syscall_us %.3f clock_us %.3f round_trip_us %.3f\n", sc, ct, rt);
    return 0;
}
"""


def _summary(tm: dict) -> dict:
    keys = ("mode", "engine", "firmware", "firmware_impl", "plant_impl", "us_per_step", "real_time_factor",
            "whole_real_time_factor", "whole_wall_s", "cycle_jitter_us", "deadline_misses", "overruns",
            "command_latency_us", "steps", "wall_time_s")
    return {k: tm[k] for k in keys if k in tm}


def bench_realtime(gain: Path, duration: float) -> dict:
    cfg = load_config()
    sc = Scenario(controller=gain, road="random", duration=duration, delay=parse_delay("sine"), label="I")
    with tempfile.TemporaryDirectory() as d:
        r = run_scenario(sc, config=cfg, runs_dir=d, mode="realtime")
        lock = run_scenario(sc, config=cfg, runs_dir=d, mode="lockstep")
    out = _summary(r.metrics["timing"])
    out["rms_d2zc"] = r.metrics["ride"]["rms_d2zc"]
    out["rms_d2zc_lockstep"] = lock.metrics["ride"]["rms_d2zc"]
    return out


def bench_uml(gain: Path, duration: float, compiled_duration: float = 20.0) -> dict:
    try:
        discover()
    except UmlNotInstalled as exc:
        return {"skipped": str(exc)}
    py, c = ("python", "replica"), ("c", "c")
    cases = [("vcan_uml_lockstep", "socketcan:vcan0", "lockstep", *py),
             ("virtual_uml_lockstep", "virtual", "lockstep", *py),
             ("vcan_uml_lockstep_compiled", "socketcan:vcan0", "lockstep", *c),
             ("virtual_uml_lockstep_compiled", "virtual", "lockstep", *c),
             ("vcan_uml_realtime", "socketcan:vcan0", "realtime", *py)]
    build = Path(tempfile.mkdtemp(prefix="bench-floor-"))
    (build / "floor.c").write_text(_FLOOR_C, encoding="utf-8")
    subprocess.run(["gcc", "-O2", "-o", str(build / "floor"), str(build / "floor.c")], check=True)
    code = _INNER.format(root=str(ROOT), cases=cases, gain=str(gain), dur=duration, cdur=compiled_duration,
                         floor=str(build / "floor"))
    t = time.perf_counter()
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "uml-run"), "--fd", "--timeout", "600", "--",
                           "python", "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=900,
                          stdin=subprocess.DEVNULL)
    if proc.returncode != 0:
        raise SystemExit(f"UML run failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}")
    line = next(ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT "))
    res = json.loads(line[len("RESULT "):])
    floor = res.pop("pingpong_floor_us")
    c_floor = res.pop("c_floor")
    out = {k: {**_summary(v["timing"]), "rms_d2zc": v["rms_d2zc"]} for k, v in res.items()}
    out["pingpong_floor_us_per_round_trip"] = floor
    out["c_floor"] = c_floor
    out["uml_wall_s"] = time.perf_counter() - t
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--gain", type=Path, default=DEFAULT_GAIN)
    p.add_argument("--quick", action="store_true", help="shorter runs (4 s real time, 2 s in UML)")
    p.add_argument("--no-uml", action="store_true")
    p.add_argument("--out", type=Path, default=RESULTS)
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    res: dict = {"machine": {"python": platform.python_version(), "platform": platform.platform(),
                             "cpus": __import__("os").cpu_count()}}
    rt_dur, uml_dur = (4.0, 2.0) if args.quick else (20.0, 5.0)
    res["realtime_virtual"] = bench_realtime(args.gain, rt_dur)
    print("realtime_virtual:", json.dumps(res["realtime_virtual"]))
    if not args.no_uml:
        res["uml"] = bench_uml(args.gain, uml_dur, 4.0 if args.quick else 20.0)
        print("uml:", json.dumps(res["uml"]))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(res, indent=2, sort_keys=True) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
