"""UDP sockets with kernel receive time stamps, and the tick clock of a 500 Hz loop.

The kernel stamps each datagram when it reaches the socket (``SO_TIMESTAMPNS``,
CLOCK_REALTIME), so a loop can tell the time a packet waited for it (the
process was preempted or busy) from the time it spent on the packet.
"""

from __future__ import annotations

import os
import select
import socket
import struct
import sys
import time

from hw.errors import ConfigError

_TS = struct.Struct("@qq")  # struct timespec: tv_sec, tv_nsec
_TIMEVAL = struct.Struct("@ll")  # struct timeval: tv_sec, tv_usec
#: Linux's SO_TIMESTAMPNS (= SCM_TIMESTAMPNS; asm-generic/socket.h), which the
#: socket module does not export; None elsewhere (no kernel stamps).
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35 if sys.platform == "linux" else None)
_ANC = socket.CMSG_SPACE(_TS.size)
#: Receive buffer: a few hundred samples, so a preempted reader loses nothing.
RCVBUF = 1 << 18


def open_udp(host: str = "127.0.0.1", port: int = 0, *, timeout: float | None = 0.05
             ) -> socket.socket:
    """A UDP socket bound to (host, port) with kernel time stamps on receive.

    port 0 picks a free port (read it from ``sock.getsockname()[1]``).
    ``timeout`` (s): a receive that waits longer raises BlockingIOError (the
    kernel's SO_RCVTIMEO on a blocking socket); None: receives block.
    Raises ConfigError when the address cannot be bound.
    """
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF)
        if SO_TIMESTAMPNS is not None:
            s.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        s.bind((host, port))
    except OSError as exc:
        s.close()
        raise ConfigError(f"cannot bind UDP {host}:{port} ({exc.strerror or exc})") from None
    if timeout is None:
        s.settimeout(None)
    else:
        # the receive timeout kept in the kernel (SO_RCVTIMEO) on a blocking socket: a
        # wait is then the one recvmsg call, not Python's poll() before each recvmsg;
        # a timed-out receive raises BlockingIOError (EAGAIN)
        sec = int(timeout)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO,
                     _TIMEVAL.pack(sec, int(round((timeout - sec) * 1e6))))
    return s


def recv_stamped(sock: socket.socket, size: int = 2048):
    """(data, addr, kernel arrival time in ns CLOCK_REALTIME or 0).

    Raises BlockingIOError when nothing arrived within the socket's timeout
    (:func:`open_udp`), or at once on a non-blocking socket.
    """
    return _stamped(*sock.recvmsg(size, _ANC))


class PolledReceiver:
    """Receive datagrams that come once a period, polling when the next one is due.

    A process blocked in a receive is woken by the kernel when the datagram
    arrives; on a virtual machine that wake-up of an idle CPU alone takes 50 to
    150 us. A rig sends once a period, so the next datagram's arrival is known
    to within its jitter: this receiver waits (``select``, which still returns
    at once for an early datagram) until ``window_ns`` before it is due, then
    polls the socket without blocking until it arrives or ``window_ns`` after it
    was due, and only then blocks in an ordinary receive. The poll costs at most
    2 x window_ns of CPU per period (30 % at 500 Hz and 300 us); a datagram
    that misses the window (a lost or late one) is received as without polling.

    Parameters
    ----------
    sock : a socket from :func:`open_udp`; its timeout bounds the blocking receive.
    period_ns : the sender's period (ns). The next datagram is due one period
        after the last one's due time, the sender's schedule: a datagram that
        came in early moves the schedule to it, one later by less than half a
        period (jitter on its way) moves it by an eighth of its lateness, one
        later than that (a lost one, a sender that paused or restarted) starts
        the schedule afresh from it. A due time one period after each arrival
        would take every delayed datagram's delay into the next due time, and
        the next datagram, on time, would come before its rehearsal.
    window_ns : the poll window either side of the due time (ns); 0 never polls.

    rehearse : called once a period so that it ends ``lead_ns`` before the next datagram
        is due (it starts the recent rehearsals' longest duration earlier: a maximum
        that forgets a sixteenth of itself a period, so one slow rehearsal makes the
        next start early, and a rehearsal that became longer does not overrun its lead
        twice), unless the datagram is already there (then it is received at once) or
        its due time has passed. A shared CPU evicts a waiting process's cache within a
        millisecond (measured on a 2-CPU virtual machine: the LQR+I step took 26 us back
        to back and 225 us after 2 ms of sleep or of spinning; 50-100 us after a dry run
        of it, 49-77 us), so a dry run of the answer's path just before the datagram is
        due brings its code and data back. It must not raise; a datagram that arrives
        during it waits for its end.
    lead_ns : the margin between the rehearsal's end and the due time (ns); 0
        never rehearses.

    Calling it returns ``(data, addr, kernel arrival ns CLOCK_REALTIME or 0)``, as
    :func:`recv_stamped`, and raises BlockingIOError when nothing arrived within
    the socket's timeout. ``polled`` and ``blocked`` count the receives each way;
    ``rehearsed`` the rehearsals, ``early`` the periods whose datagram was
    there before its rehearsal was due (none was run); ``fresh`` is True when the
    datagram just returned came after a rehearsal.
    """

    def __init__(self, sock: socket.socket, period_ns: int, window_ns: int,
                 size: int = 2048, rehearse=None, lead_ns: int = 0):
        if period_ns <= 0 or window_ns < 0 or lead_ns < 0:
            raise ConfigError(f"poll period must be > 0 and window, lead >= 0 ns, got "
                              f"{period_ns}, {window_ns} and {lead_ns}")
        self.sock, self.period, self.window, self.size = sock, period_ns, window_ns, size
        self.rehearse, self.lead = (rehearse, lead_ns) if rehearse is not None and lead_ns \
            else (None, 0)
        self.due = 0  # CLOCK_REALTIME ns the next datagram is expected; 0: unknown
        self.polled = 0
        self.blocked = 0
        self.rehearsed = 0
        self.early = 0
        # the recent rehearsals' longest planned start to end (the wake-up's lateness and
        # the duration): the next starts that much before its end is due; a first guess
        self.rehearsal_ns = period_ns // 10
        self.fresh = False  # the last datagram received came after a rehearsal

    def __call__(self):
        sock, due, window = self.sock, self.due, self.window
        got = None
        self.fresh = False
        if self.lead and due:
            start = due - self.lead - self.rehearsal_ns
            now = realtime_ns()
            if select.select((sock,), (), (), max(start - now, 0) * 1e-9)[0]:
                self.early += 1  # the datagram is there: answer it at once
            elif realtime_ns() < due:  # past its due time a late one is not kept waiting
                self.rehearse()
                self.rehearsed += 1
                self.fresh = True
                # from its planned start (the wake-up's lateness counts), capped: a
                # preempted one is not taken for the cost of the next
                self.rehearsal_ns = rehearsal_estimate(realtime_ns() - max(start, now),
                                                       self.rehearsal_ns, self.period)
            elif start > now:  # the wake-up itself came past the due time: start earlier
                self.rehearsal_ns = min(2 * self.rehearsal_ns, self.period // 4)
        if window and due:
            now = realtime_ns()
            if due - window > now:
                select.select((sock,), (), (), (due - window - now) * 1e-9)
            end = due + window
            recvmsg, dontwait = sock.recvmsg, socket.MSG_DONTWAIT
            while True:
                try:
                    got = _stamped(*recvmsg(self.size, _ANC, dontwait))
                    self.polled += 1
                    break
                except BlockingIOError:  # (an EINTR is retried inside recvmsg: PEP 475)
                    if realtime_ns() > end:
                        break
        if got is None:
            got = recv_stamped(sock, self.size)  # may raise BlockingIOError: the timeout
            self.blocked += 1
        self.due = next_due(due, got[2] or realtime_ns(), self.period)
        return got


def rehearsal_estimate(took: int, est: int, period: int) -> int:
    """How long before its end the next rehearsal starts (ns), after one that took
    ``took`` from its planned start (``est`` the estimate it started on).

    The recent rehearsals' longest: a maximum that forgets a sixteenth of itself
    a period, capped at a quarter period (a preempted rehearsal is not taken for
    the cost of the next).
    """
    return min(max(took, est - est // 16), period // 4)


def next_due(due: int, arrival: int, period: int) -> int:
    """When the datagram after one that arrived at ``arrival`` is due (ns).

    ``due`` is when that one was due (0: unknown). The sender's schedule, as
    :class:`PolledReceiver` describes it: an early or unknown arrival sets it,
    a delay under half a period moves it by an eighth of the delay, a longer
    one (a loss, a pause, a restart) sets it afresh.
    """
    late = arrival - due
    if due and 0 < late < period // 2:
        arrival = due + late // 8
    return arrival + period


def _stamped(data, anc, _flags, addr):
    for level, kind, raw in anc:
        if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
            sec, nsec = _TS.unpack(raw[:_TS.size])
            return data, addr, sec * 1_000_000_000 + nsec
    return data, addr, 0


def realtime_ns() -> int:
    """CLOCK_REALTIME in ns: the clock of the kernel's receive stamps."""
    return time.clock_gettime_ns(time.CLOCK_REALTIME)


def wait_until(deadline_ns: int, spin_ns: int = 300_000) -> None:
    """Sleep until ``spin_ns`` before ``deadline_ns`` (perf_counter_ns), then spin.

    Sleeping alone wakes up to a scheduler tick late on a loaded machine;
    the last fraction of a millisecond is spent polling the clock instead.
    """
    now = time.perf_counter_ns()
    if deadline_ns - now > spin_ns:
        time.sleep((deadline_ns - now - spin_ns) * 1e-9)
    while time.perf_counter_ns() < deadline_ns:
        pass


def try_realtime(priority: int = 10) -> str:
    """Ask for SCHED_FIFO at ``priority``; returns what the process got (never raises).

    Only worth it for loops that block most of the time (the server) or spin
    a small fraction of each period (the stand-in rig).
    """
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return f"SCHED_FIFO {priority}"
    except (OSError, AttributeError) as exc:
        return f"SCHED_OTHER (SCHED_FIFO refused: {exc})"


def parse_port(text: str | int) -> int:
    try:
        port = int(text)
    except (TypeError, ValueError):
        port = -1
    if not 0 < port < 65536:
        raise ConfigError(f"port must be an integer in 1..65535, got {text!r}")
    return port
