"""The server side of the rig bridge: receive -> controller step -> answer, 500 times a second.

For each measurement datagram the loop checks it (:mod:`hw.rig.packet`;
bad ones are counted by cause and dropped, never acted on), tracks the
sequence numbers (gaps and reorders are counted; a packet older than the
newest one seen is stale and dropped; the order is serial-number arithmetic,
right across the u32 wrap: :class:`hw.rig.packet.SeqTracker`), clips the
references to the rig's envelope, runs the estimator (optional) and the
chain of controllers, clips the voltages to [v_min, v_max] and answers. A
controller that raises, returns None or a non-finite value hands over to the
next one of the chain (MPC -> LQR -> hover -> zero), counted per level. Every answered sample is
one row of the session log (:mod:`hw.rig.session`), with its timing.

Real-time code never raises: the loop catches everything a controller does,
and stops cleanly on SIGINT/SIGTERM, on a sample or time budget, or after
an idle time, answering with the safe voltages and closing the log.
"""

from __future__ import annotations

import gc
import math
import signal
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import numpy as np

from hw import model
from hw.errors import ConfigError
from hw.params import E_STOP, RigParams
from hw.references import REF_NAMES
from hw.rig import net, stalls
from hw.rig import packet as pk
from hw.rig.session import SessionWriter
from hw.sim import MEAS_NAMES

IMU_COLUMNS = ("imu_gx", "imu_gy", "imu_gz", "imu_ax", "imu_ay", "imu_az")
LATE_NS = 2_000_000  # an answer later than one 2 ms period is late
# A stage's dry run (Stage.rehearse) may take this share of a period (400 us at 500 Hz)
# before its next REHEARSAL_BACKOFF dry runs are skipped (about 0.1 s at 500 Hz): in a
# spell where the host slows the CPU 3-4x a long dry run outlasts its lead and holds the
# next datagram back. The Python MPC's takes 126-132 us (median, cold cache, quiet 2-CPU
# virtual machine). Measured there in 8 alternated 10 s loopback flights each, with and
# without the MPC's dry run (the server's path rehearsed in both): MPC step median 321
# vs 344 us, latency 487 vs 506 us, 219 vs 249 answers late; with a budget of 250 us and
# a 0.5 s pause, half the flight went unrehearsed (9-13 pauses a flight).
REHEARSAL_BUDGET = 0.2
REHEARSAL_BACKOFF = 50
# the flag and status bits as plain ints: IntFlag arithmetic costs microseconds a sample
_ARMED, _IMU_VALID, _WATCHDOG, _MISSED, _RESET = (
    int(f) for f in (pk.Flag.ARMED, pk.Flag.IMU_VALID, pk.Flag.WATCHDOG, pk.Flag.MISSED,
                     pk.Flag.RESET))
_LEVEL_MASK, _V_CLIPPED, _REF_CLIPPED, _GAP, _SAFE, _RESTARTED = (
    int(s) for s in (pk.Status.LEVEL_MASK, pk.Status.V_CLIPPED, pk.Status.REF_CLIPPED,
                     pk.Status.GAP, pk.Status.SAFE, pk.Status.RESTARTED))


# --- the rig's envelope ------------------------------------------------------------------

@dataclass(frozen=True)
class Envelope:
    """Bounds on the references the rig accepts (rad, rad/s); see :func:`envelope_of`."""

    p_max: float
    e_dot_max: float
    e_min: float
    e_max: float
    lambda_max: float

    def clip(self, r) -> tuple[list[float], bool]:
        """r (4,) [p_ref, e_dot_ref, lambda_ref, e_ref] clipped: (the 4 floats, True if any
        changed). Plain floats: the server calls it on every sample."""
        p, ed, lam, e = r
        c = [min(max(p, -self.p_max), self.p_max),
             min(max(ed, -self.e_dot_max), self.e_dot_max),
             min(max(lam, -self.lambda_max), self.lambda_max),
             min(max(e, self.e_min), self.e_max)]
        return c, (c[0] != p or c[1] != ed or c[2] != lam or c[3] != e)


#: Elevation-rate references beyond this are not flown (rad/s): the report's
#: joystick steps stay within 0.3 rad/s.
E_DOT_REF_MAX = 0.5
#: Share of the stop-to-stop elevation range a reference may use.
E_MARGIN = 0.8
#: Travel references beyond two turns each way are operator mistakes, rad.
LAMBDA_REF_MAX = 4 * math.pi


def envelope_of(params: RigParams) -> Envelope:
    """The rig's reference envelope from its parameters.

    Pitch: the motors must still hold the helicopter up, Vs0 / cos(p) <= 2
    v_max (eq. 7a tilted by the pitch), with 20 % of that angle kept in
    reserve. Elevation (encoder): within 80 % of the stops +-E_STOP of the
    true elevation, shifted by e_offset. Elevation rate and travel: the
    fixed bounds :data:`E_DOT_REF_MAX` and :data:`LAMBDA_REF_MAX`.
    """
    ratio = min(1.0, params.Vs0 / (2.0 * params.v_max))
    p_max = 0.8 * math.acos(ratio)
    e_true = E_MARGIN * E_STOP
    return Envelope(p_max=p_max, e_dot_max=E_DOT_REF_MAX, e_min=-e_true - params.e_offset,
                    e_max=e_true - params.e_offset, lambda_max=LAMBDA_REF_MAX)


# --- the chain of controllers ------------------------------------------------------------

@dataclass(frozen=True)
class Stage:
    """One controller of the fallback chain.

    ``step(t, x_hat, r) -> [Vf, Vb]`` (V; None or non-finite = failed);
    x_hat (6,) in the encoder coordinates of :class:`hw.sim.Meas`, r (4,).
    ``reset()`` starts it from its initial state (a new run). ``settle()``,
    called after the answer is sent, does the part of the stage's step that
    the answer does not wait for (a step settles the previous one itself if
    it was not called). ``rehearse(t, x_hat, r)``: a dry run of ``step`` with no
    lasting effect, run just before the next sample is due to bring the step's
    code and data back into the cache (:class:`hw.rig.net.PolledReceiver`);
    None: the stage is not rehearsed.
    """

    name: str
    step: Callable[[float, np.ndarray, np.ndarray], object]
    reset: Callable[[], None] | None = None
    settle: Callable[[], None] | None = None
    rehearse: Callable[[float, np.ndarray, np.ndarray], None] | None = None


def last_resort(params: RigParams) -> list[Stage]:
    """The end of every chain: the hover voltages (eq. 7a), then zero volts."""
    hover = model.hover_input(params)
    zero = np.zeros(2)
    return [Stage("hover", lambda t, x, r: hover), Stage("zero", lambda t, x, r: zero)]


# --- configuration and counters ----------------------------------------------------------

@dataclass(frozen=True)
class ServerConfig:
    """What the loop listens on, its limits and when it stops.

    watchdog_s: no measurement for this long -> the server reports a link
    loss (and resets the controllers when samples resume). safe: [Vf, Vb]
    answered when not armed and at the stop (V). Stops on the first of
    max_samples (answered samples), duration_s (wall time from the first
    sample) and idle_s (no datagram for that long after the first); None =
    no limit. block_rows: session-log rows per block. realtime: ask for
    SCHED_FIFO; cpu: pin the loop to that CPU. period_s: the rig's sample
    period; poll_s: the receive polls the socket this long either side of the
    next sample's due time instead of sleeping through it
    (:class:`hw.rig.net.PolledReceiver`: no kernel wake-up in the latency, for
    up to 2 poll_s / period_s of a CPU); 0 (the default) never polls: on a
    shared virtual machine the host may take the CPU time a poll burns from
    the machine's share (docs/rig-bridge.md has the figures). rehearse_s: the
    loop runs a dry run of the last sample's answer (unpack, reference clip,
    the answering stage's rehearsal, pack; nothing sent, nothing counted) to
    end this long before the next sample is due, so that the real answer finds
    its code and data in the cache; 0 never rehearses.
    """

    host: str = "127.0.0.1"
    port: int = 18500
    v_min: float = -5.0
    v_max: float = 5.0
    safe: tuple[float, float] = (0.0, 0.0)
    watchdog_s: float = 0.05
    max_samples: int | None = None
    duration_s: float | None = None
    idle_s: float | None = None
    block_rows: int = 500
    realtime: bool = False
    cpu: int | None = None
    period_s: float = 0.002
    poll_s: float = 0.0
    rehearse_s: float = 0.0001

    def __post_init__(self) -> None:
        if not self.v_min < self.v_max:
            raise ConfigError(f"v_min must be < v_max, got {self.v_min} >= {self.v_max}")
        for s in self.safe:
            if not self.v_min <= s <= self.v_max:
                raise ConfigError(f"safe voltage {s} V is outside [{self.v_min}, "
                                  f"{self.v_max}] V")
        if not self.watchdog_s > 0:
            raise ConfigError(f"watchdog_s must be > 0 s, got {self.watchdog_s}")
        if not self.period_s > 0:
            raise ConfigError(f"period_s must be > 0 s, got {self.period_s}")
        if not 0 <= self.poll_s < self.period_s / 2:
            raise ConfigError(f"poll_s must be in [0, period_s / 2 = {self.period_s / 2} s), "
                              f"got {self.poll_s}")
        if not 0 <= self.rehearse_s < self.period_s / 2:
            raise ConfigError(f"rehearse_s must be in [0, period_s / 2 = {self.period_s / 2} "
                              f"s), got {self.rehearse_s}")


@dataclass
class LinkStats:
    """Counters of one session (the session log's metadata ``link``)."""

    received: int = 0
    answered: int = 0
    rejected: dict[str, int] = field(default_factory=lambda: {r.name.lower(): 0
                                                              for r in pk.Reject})
    gaps: int = 0  # events: a sequence number jumped ahead
    missing: int = 0  # sequence numbers skipped by those jumps
    stale: int = 0  # arrived after a newer one: dropped (reordered or duplicate)
    recovered: int = 0  # stale ones that had been counted missing (reordered, not lost)
    late: int = 0  # answered more than 2 ms after the datagram reached the socket
    late_causes: dict[str, int] = field(default_factory=lambda: {
        "queued": 0, "controller": 0, "preempted_in_step": 0, "send": 0})
    #: [seq, latency us, cause, kernel arrival ns CLOCK_REALTIME] of the first 1000
    late_samples: list = field(default_factory=list)
    levels: dict[str, int] = field(default_factory=dict)  # answers per chain stage
    stage_failures: dict[str, int] = field(default_factory=dict)
    estimator_failures: int = 0
    v_clipped: int = 0
    ref_clipped: int = 0
    not_armed: int = 0
    rig_watchdog: int = 0  # WATCHDOG flag rising edges reported by the rig
    rig_missed: int = 0  # MISSED flags: the rig did not get an answer in time
    link_lost: int = 0  # server-side watchdog: silence longer than watchdog_s
    restarts: int = 0  # RESET flags after a silence: a new run of the rig model
    polled: int = 0  # datagrams the receive took while polling (net.PolledReceiver)
    blocked: int = 0  # datagrams it waited for in a blocking receive
    rehearsed: int = 0  # dry runs of the answer before a sample was due
    early: int = 0  # samples already there when their rehearsal was due (none run)
    rehearsal_failures: int = 0  # dry runs that raised (the real answer is unaffected)
    rehearsal_backoffs: int = 0  # stage dry runs over budget, each pausing them a while
    stop_reason: str = ""
    stop_answer_sent: bool = False

    def summary(self) -> dict:
        d = asdict(self)
        d["lost"] = self.missing - self.recovered
        return d


# --- the loop ----------------------------------------------------------------------------

COLUMNS_BASE = (("t", "seq", "flags") + MEAS_NAMES + IMU_COLUMNS + REF_NAMES
                + ("Vf", "Vb", "Vs", "Vd", "Vf_ctrl", "Vb_ctrl", "level", "status", "gap",
                   "lat_us", "queue_us", "step_us", "step_cpu_us", "rx_unix_s",
                   "ready_unix_s", "cpu_ready_us", "cpu_sent_us", "rehearsed"))
HAT_COLUMNS = tuple(f"{n}_hat" for n in MEAS_NAMES)
UNITS = {"seq": "1", "flags": "1", "level": "1", "status": "1", "gap": "1", "Vf_ctrl": "V",
         "Vb_ctrl": "V", "lat_us": "us", "queue_us": "us", "step_us": "us",
         "step_cpu_us": "us", "rx_unix_s": "s", "ready_unix_s": "s",
         "cpu_ready_us": "us", "cpu_sent_us": "us", "rehearsed": "1", "imu_gx": "rad/s",
         "imu_gy": "rad/s", "imu_gz": "rad/s", "imu_ax": "m/s^2", "imu_ay": "m/s^2",
         "imu_az": "m/s^2"}


class Server:
    """The 500 Hz loop of one session (see the module docstring).

    Parameters
    ----------
    config : ServerConfig.
    chain : the controllers, best first, usually ending in :func:`last_resort`.
    envelope : the reference bounds (:func:`envelope_of`).
    log_path : the session ``.npz`` to create, or None for no log.
    estimator : ``observe(t, u_prev (2,), meas (6,), imu (6,) or None) -> x_hat (6,)``;
        None feeds the encoder measurement to the controllers as it is.
    meta : provenance for the session log's header.
    """

    def __init__(self, config: ServerConfig, chain: list[Stage], envelope: Envelope,
                 log_path=None, estimator: Callable | None = None,
                 estimator_reset: Callable[[], None] | None = None, meta: dict | None = None):
        if not chain:
            raise ConfigError("the controller chain is empty")
        self.cfg = config
        self.chain = list(chain)
        self.envelope = envelope
        self.estimator = estimator
        self.estimator_reset = estimator_reset
        self.stats = LinkStats(levels={s.name: 0 for s in self.chain} | {"safe": 0},
                               stage_failures={s.name: 0 for s in self.chain})
        self.columns = list(COLUMNS_BASE) + (list(HAT_COLUMNS) if estimator else [])
        self._col = {c: i for i, c in enumerate(self.columns)}
        self.sock = net.open_udp(config.host, config.port, timeout=0.02)
        self.port = self.sock.getsockname()[1]
        self.meta = dict(meta or {}) | {"server": {"host": config.host, "port": self.port},
                                        "chain": [s.name for s in self.chain],
                                        "envelope": asdict(envelope), "config": asdict(config)}
        try:
            self.log = (SessionWriter(log_path, self.columns, units=UNITS, meta=self.meta,
                                      block_rows=config.block_rows) if log_path else None)
        except BaseException:
            self.sock.close()
            raise
        self._stop = threading.Event()
        self.sched = "SCHED_OTHER"

    def request_stop(self, reason: str = "requested") -> None:
        if not self._stop.is_set():
            self.stats.stop_reason = reason
        self._stop.set()

    def _reset_all(self) -> None:
        for s in self.chain:
            if s.reset is not None:
                try:
                    s.reset()
                except Exception:  # noqa: BLE001 - a failing reset must not stop the loop
                    self.stats.stage_failures[s.name] += 1
        if self.estimator_reset is not None:
            try:
                self.estimator_reset()
            except Exception:  # noqa: BLE001
                self.stats.estimator_failures += 1

    def _control(self, t: float, x_hat: np.ndarray, r: np.ndarray
                 ) -> tuple[float, float, int]:
        """(Vf, Vb, level) of the first chain stage that answers with two finite numbers."""
        for level, s in enumerate(self.chain):
            try:
                u = s.step(t, x_hat, r)
                if u is not None:
                    u = np.asarray(u, dtype=float)
                    if u.shape == (2,):
                        vf, vb = u.tolist()
                        if math.isfinite(vf) and math.isfinite(vb):
                            return vf, vb, level
            except Exception:  # noqa: BLE001 - real-time code never raises: fall back
                pass
            self.stats.stage_failures[s.name] += 1
        return (*self.cfg.safe, pk.SAFE_LEVEL)

    def serve(self, ready: Callable[[int], None] | None = None) -> LinkStats:
        """Run until a stop condition; returns the counters (also in the log's metadata).

        ``ready(port)`` is called once the socket listens.
        """
        cfg, st = self.cfg, self.stats
        handlers = {}
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                handlers[sig] = signal.signal(
                    sig, lambda s, f: self.request_stop(signal.Signals(s).name))
        stalls.pin(cfg.cpu)
        if cfg.realtime:
            self.sched = net.try_realtime()
        gc.collect()
        gc.freeze()  # what exists now is never scanned again: collections stay short
        gc.disable()
        if ready:
            ready(self.port)
        try:
            self._loop()
        finally:
            gc.enable()
            gc.unfreeze()
            self._finish()
            for sig, h in handlers.items():
                signal.signal(sig, h)
        return st

    def _loop(self) -> None:
        # The path from the datagram to its answer is kept to what decides the answer
        # (checks, sequence order, reference clip, controller, voltage clip): plain
        # Python on the fields' tuple, int flags, one clock read on either side of the
        # controller. Counting, timing and the log row follow the send, in the slack of
        # the 2 ms period: the latency stops at the send.
        cfg, st, env = self.cfg, self.stats, self.envelope
        u_prev = np.asarray(cfg.safe, dtype=float)
        vmin, vmax = cfg.v_min, cfg.v_max
        safe_f, safe_b = cfg.safe
        wd_ns = int(cfg.watchdog_s * 1e9)
        seqs = pk.SeqTracker()
        observe = seqs.observe
        last_rx = 0
        first_rx = 0
        silent = False
        rig_wd = False
        self._addr = None
        self._last_seq = 0
        sock = self.sock
        self._last = None  # (datagram, chain level) of the last answer: the rehearsal's
        self._backoff = 0  # the stage's dry runs still skipped after one over budget
        self._budget_ns = int(REHEARSAL_BUDGET * cfg.period_s * 1e9)
        recv = self.receiver = net.PolledReceiver(sock, int(cfg.period_s * 1e9),
                                                  int(cfg.poll_s * 1e9),
                                                  rehearse=self._rehearse,
                                                  lead_ns=int(cfg.rehearse_s * 1e9))
        unpack, control = pk.unpack_measurement, self._control
        send, pack = sock.sendto, pk.pack_answer
        estimator = self.estimator
        perf = time.perf_counter_ns
        thread_ns = time.thread_time_ns
        rt = net.realtime_ns
        names = [s.name for s in self.chain]
        settles = [s.settle for s in self.chain]
        log = self.log
        no_imu = (math.nan,) * 6
        c_start = thread_ns()
        while not self._stop.is_set():
            rt_ready = rt()  # the loop is free for the next datagram (before the latency)
            c_ready = thread_ns()
            try:
                data, addr, k_ns = recv()
            except BlockingIOError:  # the socket's timeout: nothing arrived
                now = perf()
                if first_rx and not silent and now - last_rx > wd_ns:
                    silent = True
                    st.link_lost += 1
                    print(f"heli-rig: no measurement for {cfg.watchdog_s * 1e3:.0f} ms "
                          f"(link lost after seq {seqs.newest})", file=sys.stderr,
                          flush=True)
                self._check_budget(now, first_rx, last_rx)
                continue
            except InterruptedError:
                continue
            except OSError:
                continue
            rt_ret = rt()
            st.received += 1
            v = unpack(data)
            if v.__class__ is not tuple:
                st.rejected[pk.Reject(v).name.lower()] += 1
                continue
            seq = v[pk.F_SEQ]
            flags = v[pk.F_FLAGS]
            if flags & _RESET and silent:
                # a new run of the rig model: it restarts its sequence after a silence
                st.restarts += 1
                seqs.reset()
            gap = observe(seq)  # serial-number order: correct across the wrap
            if gap < 0:
                st.stale += 1
                st.recovered += gap == pk.SeqTracker.REORDERED
                continue
            restarted = flags & _RESET or silent
            if restarted:
                # a new run, or samples resuming after a link loss: the rig has held its
                # safe voltages meanwhile, so integrators and plans start afresh
                self._reset_all()
                status = _RESTARTED
            else:
                status = 0
            silent = False
            t = v[pk.F_T]
            rc, ref_clipped = env.clip(v[pk.F_REF])
            if ref_clipped:
                status |= _REF_CLIPPED
            if gap:
                status |= _GAP
            # fresh arrays each sample: a controller may keep what it is given
            x_hat = np.array(v[pk.F_MEAS])
            r = np.array(rc)
            s0 = perf()
            c0 = thread_ns()
            if not flags & _ARMED:
                uf, ub, level = safe_f, safe_b, pk.SAFE_LEVEL
                status |= _SAFE
            else:
                if estimator is not None:
                    imu = np.array(v[pk.F_IMU]) if flags & _IMU_VALID else None
                    try:
                        xh = np.asarray(estimator(t, u_prev, x_hat.copy(), imu), dtype=float)
                        if xh.shape == (6,) and np.isfinite(xh).all():
                            x_hat = xh
                        else:
                            st.estimator_failures += 1
                    except Exception:  # noqa: BLE001 - fall back to the encoders
                        st.estimator_failures += 1
                uf, ub, level = control(t, x_hat, r)
            c1 = thread_ns()
            s1 = perf()
            vf = min(max(uf, vmin), vmax)
            vb = min(max(ub, vmin), vmax)
            v_clipped = vf != uf or vb != ub
            if v_clipped:
                status |= _V_CLIPPED
            status |= level & _LEVEL_MASK
            try:
                send(pack(seq, status, vf, vb), addr)
            except OSError:
                pass
            rt_sent = rt()
            c_sent = thread_ns()
            # --- after the answer: counters, timing, the log row ---
            t_sent = perf()
            st.answered += 1
            st.v_clipped += v_clipped
            st.ref_clipped += ref_clipped
            if gap:
                st.gaps += 1
                st.missing += gap
            if level == pk.SAFE_LEVEL:
                st.levels["safe"] += 1
                st.not_armed += not flags & _ARMED
            else:
                st.levels[names[level]] += 1
                if settles[level] is not None:
                    try:
                        settles[level]()
                    except Exception:  # noqa: BLE001 - real-time code never raises
                        st.stage_failures[names[level]] += 1
            if flags & _MISSED:
                st.rig_missed += 1
            wd = flags & _WATCHDOG
            if wd and not rig_wd:
                st.rig_watchdog += 1
            rig_wd = wd
            self._addr = addr
            self._last_seq = seq
            self._last = (data, level)
            if not first_rx:
                first_rx = t_sent
            last_rx = t_sent
            u_prev = np.array([vf, vb])
            if not k_ns:  # no kernel stamp: the datagram counts from the receive's return
                k_ns = rt_ret
            lat_ns = rt_sent - k_ns
            queue_ns = rt_ret - k_ns
            if lat_ns > LATE_NS:
                cause = self._late_cause(lat_ns, queue_ns, s1 - s0, c1 - c0)
                st.late += 1
                st.late_causes[cause] += 1
                if len(st.late_samples) < 1000:
                    st.late_samples.append([seq, round(lat_ns / 1e3, 1), cause, k_ns])
            if log is not None:
                row = (t, seq, flags, *v[pk.F_MEAS],
                       *(v[pk.F_IMU] if flags & _IMU_VALID else no_imu), *rc,
                       vf, vb, vf + vb, vb - vf, uf, ub, level, status, gap,
                       lat_ns / 1e3, queue_ns / 1e3, (s1 - s0) / 1e3, (c1 - c0) / 1e3,
                       k_ns / 1e9, rt_ready / 1e9, (c_ready - c_start) / 1e3,
                       (c_sent - c_start) / 1e3, recv.fresh)
                if estimator is not None:
                    row += tuple(x_hat.tolist())
                if log.append(row):
                    # in the slack of the period: one write per second
                    log.flush()
                    gc.collect(0)
            self._check_budget(t_sent, first_rx, last_rx)

    def _rehearse(self) -> None:
        """A dry run of the last answer's path (see ServerConfig.rehearse_s).

        The calls of the loop's answer path on the last datagram, from the
        unpack to the pack, with the answering stage's rehearsal in place of its
        step; the estimator is not run (it has no dry run). Nothing is sent,
        counted or logged. A stage's dry run that takes longer than
        REHEARSAL_BUDGET of a period pauses the stage's dry runs for the next
        REHEARSAL_BACKOFF rehearsals (the server's own path is still rehearsed).
        Never raises.
        """
        last = self._last
        if last is None:
            return
        data, level = last
        try:
            v = pk.unpack_measurement(data)
            rc, _ = self.envelope.clip(v[pk.F_REF])
            x_hat, r = np.array(v[pk.F_MEAS]), np.array(rc)
            dry = self.chain[level].rehearse if level < len(self.chain) else None
            if dry is not None and self._backoff:
                self._backoff -= 1
            elif dry is not None:
                s0 = time.perf_counter_ns()
                dry(v[pk.F_T], x_hat, r)
                if time.perf_counter_ns() - s0 > self._budget_ns:
                    # a machine this slow (or one that preempted it) makes the dry run
                    # outlast its lead and hold the next datagram back: pause them
                    self._backoff = REHEARSAL_BACKOFF
                    self.stats.rehearsal_backoffs += 1
            pk.pack_answer(v[pk.F_SEQ], 0, *self.cfg.safe)
        except Exception:  # noqa: BLE001 - real-time code never raises
            self.stats.rehearsal_failures += 1

    @staticmethod
    def _late_cause(lat_ns: int, queue_ns: int, step_ns: int, cpu_ns: int) -> str:
        """Why an answer was late: the part of its latency that was largest."""
        if queue_ns >= max(step_ns, lat_ns - queue_ns - step_ns):
            return "queued"  # the datagram waited: the process was not running or was busy
        if step_ns >= lat_ns - queue_ns - step_ns:
            return "controller" if cpu_ns > step_ns / 2 else "preempted_in_step"
        return "send"

    def _check_budget(self, now: int, first_rx: int, last_rx: int) -> None:
        cfg, st = self.cfg, self.stats
        if cfg.max_samples is not None and st.answered >= cfg.max_samples:
            self.request_stop("max_samples")
        elif first_rx and cfg.duration_s is not None and now - first_rx > cfg.duration_s * 1e9:
            self.request_stop("duration")
        elif first_rx and cfg.idle_s is not None and now - last_rx > cfg.idle_s * 1e9:
            self.request_stop("idle")

    def _finish(self) -> None:
        """Answer with the safe voltages (STOP), write the statistics, close."""
        st = self.stats
        if not st.stop_reason:
            st.stop_reason = "error"
        rx = getattr(self, "receiver", None)
        if rx is not None:
            st.polled, st.blocked = rx.polled, rx.blocked
            st.rehearsed, st.early = rx.rehearsed, rx.early
        if getattr(self, "_addr", None) is not None:
            status = pk.Status.STOP | pk.Status.SAFE | pk.SAFE_LEVEL
            try:
                self.sock.sendto(pk.pack_answer(self._last_seq, status, *self.cfg.safe),
                                 self._addr)
                st.stop_answer_sent = True
            except OSError:
                pass
        self.sock.close()
        if self.log is not None:
            self.log.close({"link": st.summary(), "scheduler": self.sched})
