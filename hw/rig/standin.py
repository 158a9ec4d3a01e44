"""The stand-in rig: the nonlinear plant at 500 Hz in real time, talking as the QUARC model does.

Each 2 ms tick the stand-in reads its "encoders" (the angles and the rig
block's filtered rates, exactly as :func:`hw.sim.run_loop` computes them),
adds the configured sensor noise, sends the measurement datagram, and waits
for the answer with the same sequence number until the end of the period.
An answer that came (by the kernel's receive stamp) within the period is
applied over the tick, as a blocking Stream receive in the QUARC model
does; otherwise the rig holds its last voltages and sets ``MISSED`` in the
next datagram; after ``watchdog_s`` without an answer (or on a STOP
answer) it holds its safe voltages and sets ``WATCHDOG``. The plant then
takes its RK4 step with the applied voltages.

The link can be made worse on purpose: a fixed latency and a uniform
jitter on each measurement datagram, losses, reorders (a datagram held
back and sent after the next one) and lost answers, all drawn from a seeded
generator and recorded, so tests compare the server's counters with what
was injected.
"""

from __future__ import annotations

import gc
import heapq
import select
import socket
import time
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field

import numpy as np

from hw import model
from hw.errors import ConfigError
from hw.imu import Imu
from hw.log import Log
from hw.params import RigParams
from hw.references import REF_NAMES, References
from hw.rig import net, stalls
from hw.rig import packet as pk
from hw.sim import (
    MEAS_NAMES,
    PLANT_DT,
    NativePlant,
    encoder_angles,
    filter_init,
    rate_filter_coeffs,
)
from hw.sim import _native_meas as native_meas  # the runner's sensor model, the same code

PERIOD_NS = int(round(PLANT_DT * 1e9))
REORDER_GAP_NS = 50_000  # a reordered datagram follows its successor by 50 us


@dataclass(frozen=True)
class Impairments:
    """What the stand-in does to the link (seconds, probabilities per datagram)."""

    latency_s: float = 0.0  # added to every measurement datagram
    jitter_s: float = 0.0  # plus uniform [0, jitter_s)
    loss: float = 0.0  # measurement datagrams dropped
    reorder: float = 0.0  # measurement datagrams sent after the next one
    answer_loss: float = 0.0  # answers dropped on arrival

    def __post_init__(self) -> None:
        for k in ("latency_s", "jitter_s"):
            v = getattr(self, k)
            if not 0.0 <= v < 1.0:
                raise ConfigError(f"{k} must be in [0, 1) s, got {v}")
        for k in ("loss", "reorder", "answer_loss"):
            v = getattr(self, k)
            if not 0.0 <= v < 1.0:
                raise ConfigError(f"{k} must be a probability in [0, 1), got {v}")
        if self.loss + self.reorder >= 1.0:
            raise ConfigError(f"loss + reorder must be < 1, got {self.loss + self.reorder}")


class SensorNoise:
    """White noise on the encoder angles (sd ``angle``, rad) and filtered rates (``rate``, rad/s).

    The stand-in adds it to what it sends, drawn from its own generator
    (``seed``), so an offline :func:`hw.sim.run` with this object as its
    estimator (``step`` returns the noisy measurement) sees the very same
    numbers and replays a stand-in flight.
    """

    dt = PLANT_DT

    def __init__(self, angle: float = 0.0, rate: float = 0.0, seed: int = 0):
        self.sd = np.array([angle, rate] * 3)
        self.seed = seed
        self.reset()

    def reset(self) -> None:
        self._rng = np.random.default_rng([self.seed, 1])

    def apply(self, meas: np.ndarray) -> np.ndarray:
        """meas (6,) plus this tick's noise, a new array."""
        if not self.sd.any():
            return np.array(meas, dtype=float)
        return meas + self.sd * self._rng.standard_normal(6)

    def step(self, t, u, meas, imu):
        return self.apply(meas)


@dataclass(frozen=True)
class RigConfig:
    """The stand-in's run: server address, length, references, noise, safety.

    noise_angle / noise_rate: standard deviation of white noise added to the
    encoder angles (rad) and filtered rates (rad/s) sent. imu: also send the
    simulated IMU (:class:`hw.imu.Imu`). safe: [Vf, Vb] held on watchdog (V).
    e0: initial encoder elevation (default: hover, true elevation 0).
    seq0: sequence number of the first sample (a rig model may start anywhere;
    the counter wraps after 2^32 samples). spin_s: the clock is polled this
    long before each tick instead of sleeping to it; answer_poll_s: the socket
    is polled this long after each send before the stand-in sleeps until the
    answer or the deadline (an answer in that time wakes no process: on a
    virtual machine a wake-up alone is 50-150 us of the round trip); 0, the
    default, sleeps at once, as a blocking receive does.
    """

    host: str = "127.0.0.1"
    port: int = 18500
    duration_s: float = 10.0
    references: References = field(default_factory=References)
    seed: int = 0
    noise_angle: float = 0.0
    noise_rate: float = 0.0
    imu: bool = False
    watchdog_s: float = 0.05
    safe: tuple[float, float] = (0.0, 0.0)
    e0: float | None = None
    impair: Impairments = field(default_factory=Impairments)
    realtime: bool = False
    cpu: int | None = None
    spin_s: float = 0.0003
    answer_poll_s: float = 0.0
    seq0: int = 0

    def __post_init__(self) -> None:
        if not 0 <= self.seq0 < pk.SEQ_MOD:
            raise ConfigError(f"seq0 must be in [0, 2^32), got {self.seq0}")
        if not self.duration_s > 0:
            raise ConfigError(f"duration must be > 0 s, got {self.duration_s}")
        if self.noise_angle < 0 or self.noise_rate < 0:
            raise ConfigError("sensor noise must be >= 0")
        if not self.watchdog_s > 0:
            raise ConfigError(f"watchdog_s must be > 0 s, got {self.watchdog_s}")
        if not 0 <= self.answer_poll_s < PERIOD_NS * 1e-9:
            raise ConfigError(f"answer_poll_s must be in [0, {PERIOD_NS * 1e-9} s), got "
                              f"{self.answer_poll_s}")


@dataclass
class RigStats:
    """What the stand-in saw and did (the ``rig`` metadata of its log)."""

    ticks: int = 0
    sent: int = 0
    dropped: list = field(default_factory=list)  # seqs never sent
    reordered: list = field(default_factory=list)  # seqs sent after their successor
    answers_dropped: list = field(default_factory=list)
    applied: int = 0  # ticks with their own answer in time
    missed: int = 0  # ticks without one (held the last voltages or the safe ones)
    late: int = 0  # answers that came after their tick's period (not applied)
    late_seqs: list = field(default_factory=list)  # the first 1000 of them
    #: [seq, send ns, arrival ns] (CLOCK_REALTIME, the arrival the kernel's stamp) of
    #: the same late answers: their round trip, to hold against the stall probes
    late_trips: list = field(default_factory=list)
    bad_answers: int = 0
    watchdog_events: int = 0
    watchdog_ticks: int = 0
    stop_seen: bool = False
    ticks_late: int = 0  # ticks the stand-in itself sent more than 0.5 ms after schedule
    max_tick_late_us: float = 0.0
    #: ticks sent a whole period or more late (the stand-in was not run): the schedule
    #: restarts from there, so the plant pauses instead of racing to catch up
    pauses: int = 0
    paused_ms: float = 0.0
    scheduler: str = "SCHED_OTHER"

    def summary(self) -> dict:
        d = asdict(self)
        d["n_dropped"] = len(self.dropped)
        d["n_reordered"] = len(self.reordered)
        d["n_answers_dropped"] = len(self.answers_dropped)
        return d


@contextmanager
def fmu_stepper(path, params: RigParams | None = None):
    """A helilab plant FMU (``heli-fmu export``) as the stand-in's plant.

    Yields (stepper, the FMU's parameters); the FMU is closed afterwards.
    """
    from hw.fmuplant import FmuPlant, _FmuStepper  # fmpy only when asked for

    with FmuPlant(path, params) as fmu:
        yield _FmuStepper(fmu, path), fmu.params


def run(plant: RigParams, cfg: RigConfig, stepper=None) -> Log:
    """Fly the stand-in rig against a server for ``cfg.duration_s`` seconds of real time.

    ``stepper``: the plant, a :func:`hw.sim.run_loop` stepper (default: the
    compiled RK4 plant of ``plant``; :func:`fmu_stepper` for an FMU), whose
    sensors are read with ``plant``'s e_offset.

    Returns the rig-side Log at 500 Hz: true states ``x_*``, the measurement
    sent (canonical names), the voltages applied ``Vf, Vb``, ``answered``
    (1 when the tick's own answer was applied), ``watchdog`` (1 while
    holding the safe voltages), ``rtt_us`` (send to answer arrival, NaN
    without one) and the references; ``meta["rig"]`` holds :class:`RigStats`.
    """
    imp = cfg.impair
    rng = np.random.default_rng(cfg.seed)
    link_rng = np.random.default_rng([cfg.seed, 7])
    n = int(round(cfg.duration_s / PLANT_DT))
    t_grid = np.arange(n) * PLANT_DT
    refs = cfg.references.sample(t_grid)
    stepper = NativePlant(plant) if stepper is None else stepper
    e0 = -plant.e_offset if cfg.e0 is None else cfg.e0
    x0 = model.rest_state(plant, e_encoder=e0)
    stepper.start(x0)
    meas_fn = native_meas()
    mx, mzf, mth, ma, mwc = meas_fn.inputs
    mout, mzn = meas_fn.outputs
    c, wc = rate_filter_coeffs()
    mth[:], ma[0], mwc[0] = model.theta_of(plant), c, wc
    mzf[:] = filter_init(encoder_angles(x0, plant))
    imu = Imu(plant, seed=cfg.seed) if cfg.imu else None
    if imu is not None:
        imu.reset(rng)
    noise = SensorNoise(cfg.noise_angle, cfg.noise_rate, cfg.seed)
    safe = np.asarray(cfg.safe, dtype=float)
    st = RigStats()
    xs = np.empty((n, stepper.nx))
    sent_meas = np.empty((n, 6))
    us = np.empty((n, 2))
    answered = np.zeros(n)
    wd_log = np.zeros(n)
    rtt = np.full(n, np.nan)
    sent_rt = [0] * n  # CLOCK_REALTIME ns each tick's measurement left
    sent_ns = np.zeros(n)  # the same on the monotonic clock (perf_counter_ns), for the log
    sock = net.open_udp(cfg.host, 0, timeout=None)
    sock.setblocking(False)
    dest = (cfg.host, cfg.port)
    stalls.pin(cfg.cpu)
    if cfg.realtime:
        st.scheduler = net.try_realtime()
    pending: list[tuple[int, int, bytes]] = []  # (due ns, order, datagram)
    held: bytes | None = None
    held_k = -1  # tick of the held datagram
    u = safe.copy()
    last_answer_tick = -1
    missed_prev = False
    wd_active = False
    stop = False
    spin = int(cfg.spin_s * 1e9)
    poll = int(cfg.answer_poll_s * 1e9)
    order = 0
    gc.collect()
    gc.freeze()  # a full collection of the imported heap would stall a tick for ms
    gc.disable()
    t0 = time.perf_counter_ns() + 20 * PERIOD_NS
    for k in range(n):
        tick = t0 + k * PERIOD_NS
        net.wait_until(tick, spin)
        send_ns = time.perf_counter_ns()
        lateness = send_ns - tick
        if lateness > PERIOD_NS // 4:
            st.ticks_late += 1
        st.max_tick_late_us = max(st.max_tick_late_us, lateness / 1e3)
        if lateness >= PERIOD_NS:
            # the machine did not run the stand-in for a period or more: a real-time
            # simulation pauses its plant there (simulated time goes on from where it
            # stopped) rather than sending the missed ticks back to back, which would
            # fly the server faster than 500 Hz until caught up
            t0 += lateness
            st.pauses += 1
            st.paused_ms += lateness / 1e6
        xs[k] = stepper.state()
        mx[:] = stepper.sensed()
        meas_fn.call()
        mzf[:] = mzn
        y = noise.apply(mout)
        sent_meas[k] = y
        flags = pk.Flag.ARMED
        y_imu = np.zeros(6)
        if imu is not None:
            xdot = stepper.xdot(u, np.zeros(model.ND))
            sample = imu.sample(k * PLANT_DT, stepper.state().copy(), xdot, rng)
            if sample is not None and np.isfinite(sample).all():
                y_imu = sample
                flags |= pk.Flag.IMU_VALID
        if k == 0:
            flags |= pk.Flag.RESET
        if missed_prev:
            flags |= pk.Flag.MISSED
        if wd_active:
            flags |= pk.Flag.WATCHDOG
        seq = pk.seq_add(cfg.seq0, k)
        data = pk.pack_measurement(seq, flags, k * PLANT_DT, y, y_imu, refs[k])
        # the round trip and the answer's deadline count from here, the datagram ready:
        # the stand-in's own sensing and packing (Python, 0.1-0.3 ms) are not the link's
        out_ns = time.perf_counter_ns()
        sent_rt[k] = net.realtime_ns()
        sent_ns[k] = out_ns
        draw = link_rng.random()
        if draw < imp.loss:
            st.dropped.append(seq)
        elif draw < imp.loss + imp.reorder and held is None:
            held, held_k = data, k
        else:
            delay = imp.latency_s + (link_rng.random() * imp.jitter_s if imp.jitter_s else 0.0)
            due = out_ns + int(delay * 1e9)
            if delay > 0:
                heapq.heappush(pending, (due, order, data))
                order += 1
            else:
                _send(sock, data, dest, st)
            if held is not None and held_k < k:
                # the held datagram goes out just after its successor: a reorder
                heapq.heappush(pending, (due + REORDER_GAP_NS, order, held))
                order += 1
                st.reordered.append(pk.seq_add(cfg.seq0, held_k))
                held = None
        # the answer is judged against its own send time: when the stand-in itself
        # fell behind (preempted), that is its fault, counted in ticks_late
        deadline = out_ns + PERIOD_NS
        poll_end = out_ns + poll
        got = None
        while True:
            now = time.perf_counter_ns()
            while pending and pending[0][0] <= now:
                _send(sock, heapq.heappop(pending)[2], dest, st)
            got, stop = _drain(sock, k, seq, sent_rt, st, stop, link_rng, imp.answer_loss,
                               got, rtt)
            if got is not None or now >= deadline:
                break
            if now < poll_end:
                continue  # poll for the answer: no wake-up of this process in its time
            wake = deadline if not pending else min(deadline, pending[0][0])
            timeout = max(0.0, (wake - now) * 1e-9)
            if timeout > 0:
                select.select([sock], [], [], timeout)
        st.ticks += 1
        if stop:
            st.stop_seen = True
        if got is not None and not stop:
            u = np.array(got)
            last_answer_tick = k
            answered[k] = 1.0
            st.applied += 1
            missed_prev = False
            wd_active = False
        else:
            st.missed += 1
            missed_prev = True
            quiet = (k - last_answer_tick) * PLANT_DT
            if stop or quiet >= cfg.watchdog_s:
                if not wd_active:
                    st.watchdog_events += 1
                wd_active = True
                u = safe.copy()
        if wd_active:
            st.watchdog_ticks += 1
            wd_log[k] = 1.0
        us[k] = u
        stepper.step(u, np.zeros(model.ND))
    gc.enable()
    gc.unfreeze()
    sock.close()
    return _to_log(t_grid, xs, sent_meas, us, refs, answered, wd_log, rtt,
                   (sent_ns - sent_ns[0]) / 1e6, plant, cfg, st)


def _send(sock: socket.socket, data: bytes, dest, st: RigStats) -> None:
    try:
        sock.sendto(data, dest)
        st.sent += 1
    except OSError:
        pass  # nobody listens (ICMP refused): the watchdog handles the silence


def _drain(sock, k, seq_k, sent_rt, st: RigStats, stop, link_rng, answer_loss, got, rtt):
    """Read every answer waiting; returns (the answer for tick k, seq ``seq_k``, or None,
    stop seen). ``sent_rt[i]``: CLOCK_REALTIME ns tick i's measurement was sent."""
    while True:
        try:
            data, _addr, k_ns = net.recv_stamped(sock, 256)
        except (BlockingIOError, InterruptedError):
            return got, stop
        except OSError:
            return got, stop  # ICMP port unreachable from a dead server
        ans = pk.unpack_answer(data)
        if ans is None:
            st.bad_answers += 1
            continue
        seq, status, vf, vb = ans
        if status & pk.Status.STOP:
            stop = True
            continue
        if answer_loss and link_rng.random() < answer_loss:
            st.answers_dropped.append(seq)
            continue
        ahead = pk.seq_diff(seq, seq_k)  # serial-number order: across the wrap too
        if ahead > 0:
            st.bad_answers += 1  # an answer to a seq not sent yet: never applied
            continue
        arrival = k_ns or net.realtime_ns()
        if ahead < 0:
            # the answer to an earlier tick: it came after that tick's period
            _late(st, seq, sent_rt[k + ahead] if k + ahead >= 0 else 0, arrival)
            continue
        rtt_ns = arrival - sent_rt[k]
        rtt[k] = rtt_ns / 1e3
        if rtt_ns > PERIOD_NS:
            _late(st, seq, sent_rt[k], arrival)
            continue
        got = (vf, vb)


def _late(st: RigStats, seq: int, sent: int, arrival: int) -> None:
    st.late += 1
    if len(st.late_seqs) < 1000:
        st.late_seqs.append(seq)
        st.late_trips.append([seq, sent, arrival])


def _to_log(t, xs, meas, us, refs, answered, wd, rtt, sent_ms, plant, cfg, st) -> Log:
    sig = {nm: meas[:, i] for i, nm in enumerate(MEAS_NAMES)}
    units = {}
    for i in range(xs.shape[1]):
        nm = f"x_{model.STATE_NAMES[i]}"
        sig[nm] = xs[:, i]
        units[nm] = model.STATE_UNITS[i]
    sig["Vf"], sig["Vb"] = us[:, 0], us[:, 1]
    sig["Vs"], sig["Vd"] = model.vf_vb_to_vs_vd(us[:, 0], us[:, 1])
    for i, nm in enumerate(REF_NAMES):
        sig[nm] = refs[:, i]
    sig["answered"], sig["watchdog"], sig["rtt_us"] = answered, wd, rtt
    # the wall-clock time each tick was sent (ms from the first): t is the plant's time
    sig["sent_ms"] = sent_ms
    units.update({"answered": "1", "watchdog": "1", "rtt_us": "us", "sent_ms": "ms"})
    meta = {"source": "stand-in rig", "rig": plant.name, "plant_dt": PLANT_DT,
            "seed": cfg.seed, "config": {k: v for k, v in asdict(cfg).items()
                                         if k != "references"},
            "link": st.summary(),
            # a datagram without an answer has no round-trip time (hw.logcheck)
            "nan_means_missing": ["rtt_us"]}
    return Log(t, sig, units, meta)
