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
The machine's speed changes from minute to minute when it is shared, so the
phases are flown in rounds (echo, lqri, mpc, lqri-c, mpc-c, then again) and
the figures judged are the medians of the rounds' figures. Each round prints
its phases with the split of the answer's time from the session log: the
datagram queued in the socket, the controller step (wall and CPU), the rest
(checks, packing, the send) and the share of answers whose sample came after
a rehearsal (heli-rig serve --rehearse-us, on by default; the echo loop wakes
as early before each due time, with nothing to rehearse). Prints the
machine's load average; exit 1 when a target is missed.

    .venv/bin/python benchmarks/bench_rig.py [SECONDS] [--repeats N] [--poll-us U]
                                             [--rehearse-us U]
"""

from __future__ import annotations

import argparse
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

TARGETS = {"lqri": (200.0, 1000.0), "mpc": (400.0, None)}  # us: median, p99
EXTRA = ("lqri-c", "mpc-c")  # printed beside, no target
PIN = (os.cpu_count() or 1) >= 2
SIM_CPU = ["--cpu", "0"] if PIN else []
SERVER_CPU = ["--cpu", "1"] if PIN else []


def echo_loop(port: int, poll_us: float, rehearse_us: float, idle_s: float = 1.0) -> None:
    """Receive and send each datagram back; print the latencies (us) as JSON at the end."""
    stalls.pin(1 if PIN else None)
    print(net.try_realtime(), file=sys.stderr, flush=True)
    sock = net.open_udp("127.0.0.1", port, timeout=0.05)
    # received as the server receives: its poll window (heli-rig serve --poll-us) and its
    # wake-up before each due time (--rehearse-us), with nothing to rehearse
    recv = net.PolledReceiver(sock, int(ServerConfig().period_s * 1e9), int(poll_us * 1e3),
                              rehearse=lambda: None, lead_ns=int(rehearse_us * 1e3))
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


def echo_phase(folder: Path, seconds: float, poll_us: float, rehearse_us: float
               ) -> np.ndarray:
    port = free_port()
    proc = subprocess.Popen([sys.executable, __file__, "--echo", str(port), str(poll_us),
                             str(rehearse_us)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    while "serving" not in (line := proc.stderr.readline()):
        if not line:
            raise RuntimeError("the echo loop did not start")
    # an echo is no answer: the rig holds its voltages
    run_sim(folder, port, seconds, "--rt", *SIM_CPU, *_sim_poll(poll_us))
    out, _ = proc.communicate(timeout=60)
    return np.array(json.loads(out))


def _sim_poll(poll_us: float) -> list[str]:
    # the stand-in polls for the answer over twice the server's window: the answer
    # comes after the measurement's own window and the step
    return ["--answer-poll-us", str(2 * poll_us)]


def _flight(folder: Path, ctrl: str, seconds: float, poll_us: float, rehearse_us: float):
    f = fly(folder, ctrl, seconds, sim_args=["--rt", *SIM_CPU, *_sim_poll(poll_us)],
            serve_args=["--rt", *SERVER_CPU, "--poll-us", str(poll_us),
                        "--rehearse-us", str(rehearse_us)])
    return f.session, f.serve


def _phase_line(name: str, lat: np.ndarray, echo: tuple[float, float], extra: str = "") -> str:
    med, p99 = np.median(lat), np.percentile(lat, 99)
    return (f"    {name:7s}: {lat.size} answers, median {med:6.0f} us, p99 {p99:6.0f} us, max "
            f"{lat.max():7.0f} us; {med / echo[0]:4.1f}x / {p99 / echo[1]:4.1f}x the echo{extra}")


def _split(session) -> str:
    """Where an answer's time went (session-log medians): the datagram waiting in the
    socket, the controller step (and its CPU time), the rest (checks, packing, send)."""
    q, st, cpu = (np.median(session[c]) for c in ("queue_us", "step_us", "step_cpu_us"))
    rest = np.median(session["lat_us"] - session["queue_us"] - session["step_us"])
    fresh = 100 * float(np.mean(session["rehearsed"])) if "rehearsed" in session else 0.0
    return (f"; split: queued {q:.0f}, step {st:.0f} (CPU {cpu:.0f}), rest {rest:.0f} us; "
            f"{fresh:.0f} % after a rehearsal")


def _of_rounds(rounds: list[tuple[float, float]]) -> tuple[float, float]:
    """(median, p99) of a phase: the medians over the rounds of each round's figure."""
    med, p99 = np.median(np.asarray(rounds), axis=0)
    return float(med), float(p99)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("seconds", nargs="?", type=float, default=10.0, help="seconds per phase")
    ap.add_argument("--repeats", type=int, default=3,
                    help="rounds of all phases, interleaved (the figures: medians of rounds)")
    ap.add_argument("--poll-us", type=float, default=0.0,
                    help="the server's and the echo's poll window (heli-rig serve --poll-us; "
                         "the stand-in polls for the answer twice as long); default 0: none")
    ap.add_argument("--rehearse-us", type=float, default=ServerConfig().rehearse_s * 1e6,
                    help="the server's rehearsal lead (heli-rig serve --rehearse-us; the echo "
                         "wakes as early and rehearses nothing); default the server's, 0: none")
    a = ap.parse_args(argv)
    if a.repeats < 1 or not a.seconds > 0 or not 0 <= a.poll_us < 1000 \
            or not 0 <= a.rehearse_us < 1000:
        ap.error("--repeats must be >= 1, seconds > 0, --poll-us and --rehearse-us in "
                 "[0, 1000)")
    load0 = os.getloadavg()
    print(f"bench_rig: {a.seconds:.0f} s at 500 Hz per phase, {a.repeats} rounds of the "
          f"phases in turn, loopback, stand-in rig as client, poll window {a.poll_us:.0f} us, "
          f"rehearsal lead {a.rehearse_us:.0f} us; "
          f"load average {load0[0]:.2f}")
    per: dict[str, list[tuple[float, float]]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(a.repeats):
            tmp_k = Path(tmp, str(k))
            echo = echo_phase(tmp_k / "echo", a.seconds, a.poll_us, a.rehearse_us)
            e = (float(np.median(echo)), float(np.percentile(echo, 99)))
            per.setdefault("echo", []).append(e)
            print(f"  round {k + 1}: echo loop: {echo.size} datagrams, median {e[0]:6.0f} us, "
                  f"p99 {e[1]:6.0f} us, max {echo.max():7.0f} us")
            for ctrl in (*TARGETS, *EXTRA):
                try:
                    session, st = _flight(tmp_k / ctrl, ctrl, a.seconds, a.poll_us,
                                          a.rehearse_us)
                except RuntimeError as exc:  # no C compiler, or the build failed
                    print(f"    {ctrl:7s}: not flown ({str(exc).splitlines()[0]})")
                    continue
                lat = session["lat_us"]
                per.setdefault(ctrl, []).append((float(np.median(lat)),
                                                 float(np.percentile(lat, 99))))
                print(_phase_line(ctrl, lat, e, f"; late {st['late']} {st['late_causes']}"
                                  + _split(session) + f" ({st['scheduler']})"))
    load1 = os.getloadavg()
    e_med, e_p99 = _of_rounds(per["echo"])
    print(f"medians of the {a.repeats} rounds (load average {load1[0]:.2f} at the end): "
          f"echo loop median {e_med:.0f} us, p99 {e_p99:.0f} us")
    ok = True
    for ctrl in (*TARGETS, *EXTRA):
        if ctrl not in per:
            continue
        med, p99 = _of_rounds(per[ctrl])
        rng = f"[{min(m for m, _ in per[ctrl]):.0f}, {max(m for m, _ in per[ctrl]):.0f}]"
        text = (f"  server {ctrl:7s}: median {med:6.0f} us {rng}, p99 {p99:6.0f} us; "
                f"{med / e_med:4.1f}x / {p99 / e_p99:4.1f}x the echo")
        if ctrl in TARGETS:
            t_med, t_p99 = TARGETS[ctrl]
            hit = med <= t_med and (t_p99 is None or p99 <= t_p99)
            ok &= bool(hit)
            goal = f"median <= {t_med:.0f}" + (f", p99 <= {t_p99:.0f}" if t_p99 else "")
            print(f"{text}; target {goal} us: {'met' if hit else 'MISSED'}")
        else:
            print(f"{text}; no target (the C step)")
    return 0 if ok else 1


if __name__ == "__main__":
    if len(sys.argv) > 4 and sys.argv[1] == "--echo":
        echo_loop(int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4]))
        sys.exit(0)
    sys.exit(main())
