"""A stall probe: when the machine did not run a real-time process, or ran it slowly.

On a shared or virtual machine even a process that does nothing but sleep
0.5 ms at a time under SCHED_FIFO is now and then not run for several
milliseconds (the host runs something else), and between those stalls the
CPU it does get may run several times slower than at other moments of the
same minute (on the 2-CPU virtual machine of the tests a fixed piece of
Python took 3-20x its usual CPU time in bursts of tens of ms, while the
kernel's steal counter did not move). The probe runs pinned beside the
server (and another beside the stand-in rig) at a priority above theirs
and records both: every wake-up more than 0.2 ms after its nap ended (a
stall), and at every wake-up the CPU time of a fixed yardstick (the
machine's speed). :class:`CpuRecord` holds one CPU's record and says what
an interval of a loop's time would have been had the machine run the loop
throughout, at the speed it usually showed in the record
(:meth:`CpuRecord.usual_case`). An answer late by the clock but on time by
that is the machine's; the rig-bridge tests count and print both.

    python -m hw.rig.stalls --seconds 60 --cpu 1 --rt > record.json
"""

from __future__ import annotations

import argparse
import bisect
import gc
import json
import os
import signal
import sys
import time

import numpy as np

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


#: The yardstick: a fixed piece of interpreted work, a few us of CPU on a quiet PC
#: (the probe's own cost is 1-3 % of its CPU at a wake-up every 0.5 ms).
YARD_N = 60


def _yardstick() -> int:
    """CPU ns of one fixed piece of Python work, on this thread."""
    c0 = time.thread_time_ns()
    s = 0
    for i in range(YARD_N):
        s += i * i
    return time.thread_time_ns() - c0


def watch(seconds: float, excess_s: float = 0.0002, nap_s: float = 0.0005) -> dict:
    """What the probe saw during ``seconds``: ``{"stalls": [(start, end)], "marks":
    [(t, yardstick CPU ns)]}``, times in ns CLOCK_REALTIME.

    Sleeps ``nap_s`` at a time; a wake-up more than ``excess_s`` after the nap
    was due is a stall, from the nap's due end to the wake-up. (A stall that
    began during the nap counts from the nap's end only: the record never
    holds more than the probe saw.) The default excess is about twice a
    SCHED_FIFO wake-up on a quiet virtual machine. After each wake-up it times
    :func:`_yardstick` (one mark).
    """
    gc.disable()
    stalls, marks = [], []
    end = net.realtime_ns() + int(seconds * 1e9)
    nap = int(nap_s * 1e9)
    thr = nap + int(excess_s * 1e9)
    last = net.realtime_ns()
    try:
        while last < end:
            time.sleep(nap_s)
            now = net.realtime_ns()
            if now - last > thr:
                stalls.append((last + nap, now))
            marks.append((now, _yardstick()))
            last = net.realtime_ns()
    except KeyboardInterrupt:
        pass  # stopped early (SIGINT/SIGTERM): what was seen so far
    gc.enable()
    return {"stalls": stalls, "marks": marks}


class CpuRecord:
    """One CPU's probe record (:func:`watch`), or several merged, for interval queries.

    ``CpuRecord(a, b, ...)``: each a :func:`watch` dict (or None: nothing
    seen). Overlapping stalls are merged, so two probes' records of the same
    stall count once. The machine's speed at a time is the yardstick's CPU
    time there over its median in the whole record (its usual speed; the 10th
    percentile is no baseline: a mark after the loop beside it filled the cache is
    slower than one after an idle spell, 1.9x at the median in an MPC flight).
    """

    def __init__(self, *records):
        records = [r for r in records if r]
        spans = sorted((int(a), int(b)) for r in records for a, b in r["stalls"] if b > a)
        self.starts: list[int] = []
        self.ends: list[int] = []
        for a, b in spans:
            if self.ends and a <= self.ends[-1]:
                self.ends[-1] = max(self.ends[-1], b)
            else:
                self.starts.append(a)
                self.ends.append(b)
        self._cum = [0]  # the merged intervals' lengths before each one, ns
        for a, b in zip(self.starts, self.ends, strict=True):
            self._cum.append(self._cum[-1] + b - a)
        marks = sorted((int(t), int(w)) for r in records for t, w in r.get("marks", ()))
        self.mark_t = [t for t, _ in marks]
        works = [w for _, w in marks]
        self.usual_ns = float(np.median(works)) if works else 0.0
        # one mark counts at most 20x: a yardstick the host stopped midway is a stall
        self._slow = (np.clip(np.asarray(works, float) / self.usual_ns, 1.0, 20.0)
                      if works else None)

    def __len__(self) -> int:
        return len(self.starts)

    @property
    def total_ns(self) -> int:
        """All the stalled time of the record, ns."""
        return self._cum[-1]

    def covered(self, t0: int, t1: int) -> int:
        """ns of [t0, t1] inside a stall (0 when none overlaps; ends touching do not)."""
        if t1 <= t0:
            return 0
        i = bisect.bisect_right(self.ends, t0)  # the first interval ending after t0
        j = bisect.bisect_left(self.starts, t1)  # intervals [0, j) start before t1
        if j <= i:
            return 0
        total = self._cum[j] - self._cum[i]
        return total - max(0, t0 - self.starts[i]) - max(0, self.ends[j - 1] - t1)

    def slowdown(self, t0: int, t1: int, reach_ns: int = 1_000_000) -> float:
        """How many times slower than usual the machine ran over [t0, t1]: the median
        of the marks in it, widened by ``reach_ns`` either side so that a short interval
        has several (1.0 without any). The median: one mark taken on a cache the loop
        beside it had just filled is slow for the loop's sake, not the machine's; the
        machine's slow spells last tens of ms, many marks."""
        if self._slow is None:
            return 1.0
        i = bisect.bisect_left(self.mark_t, t0 - reach_ns)
        j = bisect.bisect_right(self.mark_t, t1 + reach_ns)
        return float(np.median(self._slow[i:j])) if j > i else 1.0

    def slowdown_quantile(self, q: float) -> float:
        """The q-quantile of the marks' slowdown over the whole record (1.0 without any)."""
        return float(np.quantile(self._slow, q)) if self._slow is not None else 1.0

    def usual_case(self, t0: int, t1: int) -> float:
        """[t0, t1] (ns) had the machine run the loop throughout at its usual speed: the
        time less its stalls, over the slowdown of the rest (ns)."""
        return (t1 - t0 - self.covered(t0, t1)) / self.slowdown(t0, t1)


def usual_latency(rx_ns, ready_ns, recv_ns, sent_ns, record: CpuRecord, cpu_ready_ns=None,
                  cpu_sent_ns=None) -> np.ndarray:
    """Each answer's latency had the machine run the server throughout at its usual speed
    and without its stalls (ns, shape (n,)), the server's queue replayed in order.

    Per answered datagram i (ns, each shape (n,), in the order served): ``rx``
    its kernel arrival, ``ready`` when the loop entered the receive that
    returned it, ``recv`` when that receive returned, ``sent`` when its answer
    left (CLOCK_REALTIME: the session's ``rx_unix_s``, ``ready_unix_s``, ``rx +
    queue_us``, ``rx + lat_us``); ``cpu_ready``, ``cpu_sent``: the loop
    thread's CPU time at ``ready`` and ``sent`` (``cpu_ready_us``,
    ``cpu_sent_us``), if logged. A datagram that arrives while the loop still
    works on an earlier one waits for it; after a stall the datagrams the
    stall held back wait for each other, so their latency is the stall's doing
    even where the stall itself is over. The replay keeps the arrivals as they
    were; the wake-up (from the later of the datagram and the free loop to
    the receive's return) takes its :meth:`CpuRecord.usual_case` time, and each
    piece of the loop's own work (ready to send, send to the next ready) the
    lesser of that and its thread CPU time over the slowdown there: the host
    also takes the CPU in slices too short for the probe to see (the step's
    wall time twice its CPU time), and the CPU clock does not count them. (Time
    the loop spent blocked in the kernel is not CPU time either: the loop
    blocks nowhere but in its receive.)
    """
    rx, ready, recv, sent = (np.asarray(a, dtype=np.int64) for a in (rx_ns, ready_ns, recv_ns,
                                                                       sent_ns))
    cpu = cpu_ready_ns is not None and cpu_sent_ns is not None
    if cpu:
        c_ready, c_sent = np.asarray(cpu_ready_ns, float), np.asarray(cpu_sent_ns, float)

    def work(t0, t1, c):
        # the wall time less its stalls, or the CPU time where less, over one slowdown
        run = t1 - t0 - record.covered(t0, t1)
        return (min(run, c) if cpu else run) / record.slowdown(t0, t1)

    out = np.empty(rx.size)
    free = -np.inf  # when the replayed loop is free for the next datagram
    for i in range(rx.size):
        wake = record.usual_case(max(int(rx[i]), int(ready[i])), int(recv[i]))
        start = max(float(rx[i]), free) + wake
        send = start + work(int(recv[i]), int(sent[i]),
                            c_sent[i] - c_ready[i] if cpu else 0.0)
        out[i] = send - rx[i]
        after = 0.0
        if i + 1 < rx.size and ready[i + 1] > sent[i]:
            after = work(int(sent[i]), int(ready[i + 1]),
                         c_ready[i + 1] - c_sent[i] if cpu else 0.0)
        free = send + after
    return out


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
    record = watch(a.seconds)
    # the watch is over: a SIGTERM now would cut the JSON short (it may be larger than
    # the pipe's buffer, so the write can wait for the reader)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    print(json.dumps({"scheduler": sched, "cpu": a.cpu, **record}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
