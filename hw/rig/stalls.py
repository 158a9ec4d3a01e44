"""A stall probe: how long the operating system leaves a real-time process unscheduled.

On a shared or virtual machine even a process that does nothing but sleep
0.5 ms at a time under SCHED_FIFO is now and then not run for several
milliseconds (the host runs something else). A late answer of the server
that falls inside such a stall of the server's CPU was caused by the
machine, not by the bridge; the rig-bridge tests run this probe pinned
beside the server, and another beside the stand-in rig, to tell the two
apart, and report both.

    python -m hw.rig.stalls --seconds 60 --cpu 1 > stalls.json
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import signal
import sys
import time

from hw.rig import net

#: The probe's SCHED_FIFO priority: above the loops it watches (the server's and the
#: stand-in's --rt, 10), so it preempts them and a stall it sees is one of the CPU
#: itself; at their priority it would wait out their own polling and steps, and
#: excuse them.
PROBE_PRIORITY = 11


def pin(cpu: int | None) -> None:
    """Run the calling process on ``cpu`` only (no-op for None or where unsupported)."""
    if cpu is not None and hasattr(os, "sched_setaffinity"):
        try:
            os.sched_setaffinity(0, {cpu})
        except OSError:
            pass


def watch(seconds: float, threshold_s: float = 0.0015, nap_s: float = 0.0005
          ) -> list[tuple[int, int]]:
    """Stalls longer than ``threshold_s`` during ``seconds``: [(start, end)] in ns CLOCK_REALTIME.

    Sleeps ``nap_s`` at a time; a wake-up later than the threshold after the
    previous one is a stall.
    """
    gc.disable()
    stalls = []
    end = net.realtime_ns() + int(seconds * 1e9)
    thr = int(threshold_s * 1e9)
    last = net.realtime_ns()
    try:
        while last < end:
            time.sleep(nap_s)
            now = net.realtime_ns()
            if now - last > thr:
                stalls.append((last, now))
            last = now
    except KeyboardInterrupt:
        pass  # stopped early (SIGINT/SIGTERM): what was seen so far
    gc.enable()
    return stalls


def inside(t0_ns: int, t1_ns: int, stalls: list[tuple[int, int]], slack_ns: int = 0) -> bool:
    """True when [t0, t1] overlaps one of ``stalls`` (widened by ``slack_ns``)."""
    return any(a - slack_ns < t1_ns and t0_ns < b + slack_ns for a, b in stalls)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m hw.rig.stalls", description=__doc__)
    ap.add_argument("--seconds", type=float, required=True)
    ap.add_argument("--cpu", type=int)
    ap.add_argument("--rt", action="store_true",
                    help=f"SCHED_FIFO {PROBE_PRIORITY}, above the loops' --rt")
    a = ap.parse_args(argv)
    pin(a.cpu)
    signal.signal(signal.SIGTERM, signal.default_int_handler)  # SIGTERM ends the watch
    sched = net.try_realtime(PROBE_PRIORITY) if a.rt else "SCHED_OTHER"
    print("probing", file=sys.stderr, flush=True)
    stalls = watch(a.seconds)
    # the watch is over: a SIGTERM now would cut the JSON short (it may be larger than
    # the pipe's buffer, so the write can wait for the reader)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    print(json.dumps({"scheduler": sched, "cpu": a.cpu, "stalls": stalls}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
