"""The rig bridge's receive-to-send latency: LQR+I and MPC servers beside a plain echo loop.

Targets (issue 10): with the LQR+I the server's latency (the kernel's arrival
stamp of the measurement datagram to the answer sent) has median <= 200 us
and p99 <= 1 ms; with the Python MPC median <= 400 us. The peer, in the same
run: a plain receive-and-echo loop on the same kind of socket (hw.rig.net),
fed by the same stand-in rig at 500 Hz, timed the same way. Each phase is a
real ``heli-rig`` process pair on loopback; all ask for SCHED_FIFO (``--rt``)
and, on a machine with two CPUs, the stand-in runs on CPU 0, the server (or
the echo loop) on CPU 1. The generated C controllers (``lqri-c``, ``mpc-c``)
are flown the same way and printed as extra lines, without targets.
Prints each figure, the echo's and their ratio, and the machine's load
average; exit 1 when a target is missed.

    .venv/bin/python benchmarks/bench_rig.py [SECONDS]
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from hw.rig import net, stalls
from hw.rig.server import ServerConfig
from mpc.rigflight import fly, free_port, run_sim

SECONDS = float(sys.argv[1]) if len(sys.argv) > 1 and sys.argv[1] != "--echo" else 10.0
TARGETS = {"lqri": (200.0, 1000.0), "mpc": (400.0, None)}  # us: median, p99
EXTRA = ("lqri-c", "mpc-c")  # printed beside, no target
PIN = (os.cpu_count() or 1) >= 2
SIM_CPU = ["--cpu", "0"] if PIN else []
SERVER_CPU = ["--cpu", "1"] if PIN else []


def echo_loop(port: int, idle_s: float = 1.0) -> None:
    """Receive and send each datagram back; print the latencies (us) as JSON at the end."""
    stalls.pin(1 if PIN else None)
    print(net.try_realtime(), file=sys.stderr, flush=True)
    sock = net.open_udp("127.0.0.1", port, timeout=0.05)
    # received as the server receives (its default poll window, ServerConfig.poll_s)
    cfg = ServerConfig()
    recv = net.PolledReceiver(sock, int(cfg.period_s * 1e9), int(cfg.poll_s * 1e9))
    print("serving echo", file=sys.stderr, flush=True)
    lat = []
    last = None
    while True:
        try:
            data, addr, k_ns = recv()
        except BlockingIOError:  # the socket's timeout
            if last is not None and time.monotonic() - last > idle_s:
                break
            continue
        sock.sendto(data, addr)
        lat.append((net.realtime_ns() - k_ns) / 1e3)
        last = time.monotonic()
    print(json.dumps(lat))


def echo_phase(folder: Path) -> np.ndarray:
    port = free_port()
    proc = subprocess.Popen([sys.executable, __file__, "--echo", str(port)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    while "serving" not in (line := proc.stderr.readline()):
        if not line:
            raise RuntimeError("the echo loop did not start")
    run_sim(folder, port, SECONDS, "--rt", *SIM_CPU)  # an echo is no answer: the rig holds
    out, _ = proc.communicate(timeout=60)
    return np.array(json.loads(out))


def _flight(folder: Path, ctrl: str):
    f = fly(folder, ctrl, SECONDS, sim_args=["--rt", *SIM_CPU], serve_args=["--rt", *SERVER_CPU])
    return f.session["lat_us"], f.serve


def main() -> int:
    load0 = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        echo = echo_phase(tmp / "echo")
        runs = {ctrl: _flight(tmp / ctrl, ctrl) for ctrl in TARGETS}
        extra = {}
        for ctrl in EXTRA:
            try:
                extra[ctrl] = _flight(tmp / ctrl, ctrl)
            except RuntimeError as exc:  # no C compiler, or the build failed
                extra[ctrl] = str(exc).splitlines()[0] if str(exc) else "did not start"
    load1 = os.getloadavg()
    e_med, e_p99 = np.median(echo), np.percentile(echo, 99)
    print(f"bench_rig: {SECONDS:.0f} s at 500 Hz per phase, loopback, stand-in rig as client; "
          f"load average {load0[0]:.2f} at the start, {load1[0]:.2f} at the end")
    print(f"  echo loop      : {echo.size} datagrams, median {e_med:6.0f} us, "
          f"p99 {e_p99:6.0f} us, max {echo.max():7.0f} us")

    def line(ctrl, lat, st):
        med, p99 = np.median(lat), np.percentile(lat, 99)
        return (med, p99, f"  server {ctrl:7s}: {lat.size} answers,   median {med:6.0f} us, "
                          f"p99 {p99:6.0f} us, max {lat.max():7.0f} us; {med / e_med:4.1f}x / "
                          f"{p99 / e_p99:4.1f}x the echo; late {st['late']} "
                          f"{st['late_causes']}")

    ok = True
    for ctrl, (lat, st) in runs.items():
        med, p99, text = line(ctrl, lat, st)
        t_med, t_p99 = TARGETS[ctrl]
        hit = med <= t_med and (t_p99 is None or p99 <= t_p99)
        ok &= bool(hit)
        goal = f"median <= {t_med:.0f}" + (f", p99 <= {t_p99:.0f}" if t_p99 else "")
        print(f"{text}; target {goal} us: {'met' if hit else 'MISSED'} ({st['scheduler']})")
    for ctrl, res in extra.items():
        if isinstance(res, str):
            print(f"  server {ctrl:7s}: not flown ({res})")
        else:
            print(f"{line(ctrl, *res)[2]}; no target (the C step)")
    return 0 if ok else 1


if __name__ == "__main__":
    if len(sys.argv) > 2 and sys.argv[1] == "--echo":
        echo_loop(int(sys.argv[2]))
        sys.exit(0)
    sys.exit(main())
