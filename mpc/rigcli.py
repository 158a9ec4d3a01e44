"""``heli-rig``: helilab's controllers in the loop with the rig's Simulink/QUARC model.

Examples::

    heli-rig serve --controller lqri --params fit.toml --port 18500 --log session.npz
    heli-rig serve --controller mpc --estimator kalman --params fit.toml --port 18500 \\
        --log session.npz --rt
    heli-rig sim --params fit.toml --port 18500 --scenario joystick --duration 60 \\
        --out rig.npz --jitter-ms 1 --loss 0.05
    heli-rig stats session.npz

``serve`` answers the rig's measurement datagrams (docs/rig-bridge.md) until
SIGINT/SIGTERM or a budget (--duration, --max-samples, --idle) and writes the
session log, which ``heli-ident fit session.npz`` reads. ``sim`` is the
stand-in rig on loopback. ``stats`` prints a session's timing and fault
counters.

Exit codes: 0 ok, 1 the job failed (the stand-in rig lost the link, an
incomplete session), 2 bad usage or input.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np

from hw import cli
from hw import log as hlog
from hw import params as hparams
from hw import references as R
from hw.errors import ConfigError, LogFormatError
from hw.rig import net, server, session, standin
from hw.rig import packet as pk
from mpc import baseline
from mpc.controller import MpcController, Source
from mpc.design import MpcConfig
from mpc.simcli import SCENARIOS

EXAMPLES = __doc__.split("Examples::")[1].split("``serve``")[0]


def _err(msg: str) -> None:
    print(f"heli-rig: error: {msg}", file=sys.stderr)


# --- the controllers the server can run ------------------------------------------------

def _linear(name: str, ctrl) -> server.Stage:
    return server.Stage(name, ctrl.step, ctrl.reset, rehearse=getattr(ctrl, "rehearse", None))


#: Steps a rig session's controllers keep in their own record (the last minute at
#: 500 Hz): the session log holds every sample, and a session may last hours.
KEEP_STEPS = 30_000


def _mpc(design: hparams.RigParams) -> server.Stage:
    ctrl = MpcController(design, MpcConfig(), keep_steps=KEEP_STEPS)

    def step(t, x_hat, r):
        u = ctrl.answer(t, x_hat, r)  # its integrators settle after the send
        # the MPC's own LQR/hover answers mean its QP and plan failed: the chain's
        # next stage takes over, and the server counts it
        return None if ctrl.last_source in (Source.LQR, Source.HOVER) else u

    # rehearsed short of its solve (MpcController.rehearse), within the server's budget
    # (hw.rig.server.REHEARSAL_BUDGET)
    return server.Stage("mpc", step, ctrl.reset, ctrl.settle, rehearse=ctrl.rehearse)


#: name -> the chain's controllers, best first (the server appends hover and zero).
CONTROLLERS = {
    "lqr": lambda d: [_linear("lqr", baseline.LQR(d))],
    "lqri": lambda d: [_linear("lqri", baseline.LQRI(d)), _linear("lqr", baseline.LQR(d))],
    "mpc": lambda d: [_mpc(d), _linear("lqr", baseline.LQR(d))],
    # the exported C controllers (mpc.cexport, built once per design): their own chain
    # (plan -> LQR -> hover) runs inside the C step; the Python LQR backs a failed call
    "mpc-c": lambda d: [_c_stage("mpc-c", d), _linear("lqr", baseline.LQR(d))],
    "lqri-c": lambda d: [_c_stage("lqri-c", d), _linear("lqr", baseline.LQR(d))],
}


def _c_stage(name: str, design: hparams.RigParams) -> server.Stage:
    from mpc.cexport.factory import c_controller

    return _linear(name, c_controller(name, design, keep_steps=KEEP_STEPS))
ESTIMATORS = ("encoders", "kalman")


def build_chain(name: str, design: hparams.RigParams) -> list[server.Stage]:
    """The fallback chain of ``name`` (:data:`CONTROLLERS`), then hover, then zero."""
    if name not in CONTROLLERS:
        raise ConfigError(f"unknown controller {name!r}; choose one of {sorted(CONTROLLERS)}")
    return CONTROLLERS[name](design) + server.last_resort(design)


def build_estimator(name: str, design: hparams.RigParams, seed: int):
    """(observe, reset) of the estimator, (None, None) for the encoders as they are."""
    if name == "encoders":
        return None, None
    from estimation.factory import make_estimator

    est, _imu = make_estimator(name, design, seed=seed)
    return est.step, est.reset


# --- references -------------------------------------------------------------------------

def references_from_csv(path: str) -> R.References:
    """References from a CSV with a header ``t`` and any of p_ref, e_dot_ref, lambda_ref,
    e_ref (s, rad, rad/s); linear between rows, held after the last."""
    p = Path(path)
    try:
        rows = list(csv.reader(ln for ln in p.read_text().splitlines()
                               if ln.strip() and not ln.startswith("#")))
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read the reference CSV ({exc.strerror})") from None
    if len(rows) < 2:
        raise ConfigError(f"{p}: reference CSV needs a header row and data rows")
    head = [h.strip() for h in rows[0]]
    known = {"t", "p_ref", "e_dot_ref", "lambda_ref", "e_ref"}
    if "t" not in head or set(head) - known:
        raise ConfigError(f"{p}: header must hold 't' and some of {sorted(known - {'t'})}, "
                          f"got {head}")
    try:
        data = np.array([[float(c) for c in r] for r in rows[1:]])
    except ValueError as exc:
        raise ConfigError(f"{p}: not a number in the data rows ({exc})") from None
    if data.ndim != 2 or data.shape[1] != len(head) or not np.isfinite(data).all():
        raise ConfigError(f"{p}: rows must be {len(head)} finite numbers each")
    t = data[:, head.index("t")]
    if np.any(np.diff(t) <= 0):
        raise ConfigError(f"{p}: column 't' must increase strictly")
    prof = {}
    for key, name in (("p", "p_ref"), ("e_dot", "e_dot_ref"), ("lam", "lambda_ref"),
                      ("e", "e_ref")):
        if name in head:
            prof[key] = R.Profile((("table", tuple(t), tuple(data[:, head.index(name)])),))
    return R.References(**prof)


def _references(a) -> R.References:
    if a.ref_csv:
        return references_from_csv(a.ref_csv)
    return SCENARIOS[a.scenario]()


# --- subcommands ------------------------------------------------------------------------

def _cmd_serve(a) -> int:
    design = hparams.resolve(a.params)
    chain = build_chain(a.controller, design)
    observe, reset = build_estimator(a.estimator, design, a.imu_seed)
    cfg = server.ServerConfig(host=a.host, port=a.port, v_min=design.v_min,
                              v_max=design.v_max, safe=(a.safe_voltage, a.safe_voltage),
                              watchdog_s=a.watchdog_ms / 1e3, max_samples=a.max_samples,
                              duration_s=a.duration, idle_s=a.idle, block_rows=a.block_rows,
                              realtime=a.rt, cpu=a.cpu, poll_s=a.poll_us / 1e6,
                              rehearse_s=a.rehearse_us / 1e6)
    meta = {"controller": a.controller, "estimator": a.estimator, "design": design.name,
            "rig": design.name, "command": "heli-rig serve"}
    srv = server.Server(cfg, chain, server.envelope_of(design), a.log, estimator=observe,
                        estimator_reset=reset, meta=meta)
    print(f"heli-rig: serving {a.controller} ({' -> '.join(s.name for s in chain)}) on "
          f"udp://{a.host}:{srv.port}" + (f", log {a.log}" if a.log else ""),
          file=sys.stderr, flush=True)
    st = srv.serve()
    summ = st.summary() | {"scheduler": srv.sched}
    if a.json or a.json_out:
        cli.emit_json(a, summ)
    else:
        print(f"heli-rig: stopped ({st.stop_reason}) after {st.answered} answers; "
              f"late {st.late}, lost {summ['lost']}, stale {st.stale}, rejected "
              f"{sum(st.rejected.values())}", file=sys.stderr)
    return 0


def _cmd_sim(a) -> int:
    a.params_given = a.params is not None
    plant = hparams.resolve(a.params or "report_2019")
    imp = standin.Impairments(latency_s=a.latency_ms / 1e3, jitter_s=a.jitter_ms / 1e3,
                              loss=a.loss, reorder=a.reorder, answer_loss=a.answer_loss)
    cfg = standin.RigConfig(host=a.host, port=a.port, duration_s=a.duration,
                            references=_references(a), seed=a.seed,
                            noise_angle=a.noise_angle, noise_rate=a.noise_rate, imu=a.imu,
                            watchdog_s=a.watchdog_ms / 1e3,
                            safe=(a.safe_voltage, a.safe_voltage), impair=imp, realtime=a.rt,
                            cpu=a.cpu, seq0=a.seq0, answer_poll_s=a.answer_poll_us / 1e6)
    if a.out and Path(a.out).exists():
        if not a.force:
            raise ConfigError(f"{a.out}: already exists (use --force to replace it)")
        try:
            hlog.load(a.out)
        except LogFormatError:
            raise ConfigError(f"{a.out}: exists and is not a helilab log; not replacing "
                              f"it") from None
    if a.fmu:
        with standin.fmu_stepper(a.fmu, plant if a.params_given else None) as (step, fp):
            log = standin.run(fp, cfg, step)
    else:
        log = standin.run(plant, cfg)
    st = log.meta["link"]
    if a.out:
        hlog.save(log, a.out)
    if a.json or a.json_out:
        cli.emit_json(a, st)
    else:
        print(f"heli-rig: stand-in rig {st['ticks']} ticks: answered {st['applied']}, missed "
              f"{st['missed']} (late {st['late']}), dropped {st['n_dropped']}, reordered "
              f"{st['n_reordered']}, watchdog events {st['watchdog_events']}"
              + (f"; wrote {a.out}" if a.out else ""), file=sys.stderr)
    if st["applied"] == 0:
        _err("no answer arrived from the server (is heli-rig serve running on "
             f"{a.host}:{a.port}?)")
        return 1
    return 0


def session_stats(log: hlog.Log) -> dict:
    """The timing and fault figures of a session log (rows and metadata)."""
    out: dict[str, object] = {"samples": log.n, "complete": bool(log.meta.get("complete"))}
    if log.n:
        out["duration_s"] = log.duration
        lat = log["lat_us"]
        out["latency_us"] = {"median": float(np.median(lat)),
                             "p99": float(np.percentile(lat, 99)), "max": float(lat.max())}
        step = log["step_us"]
        out["step_us"] = {"median": float(np.median(step)),
                          "p99": float(np.percentile(step, 99)), "max": float(step.max())}
        out["late_rows"] = int(np.sum(lat > server.LATE_NS / 1e3))
        out["levels"] = {int(k): int(np.sum(log["level"] == k))
                         for k in np.unique(log["level"])}
        # what heli-ident fits: the stretches between lost samples and restarts
        spans = [p.duration for p in session.stretches(log)]
        out["stretches"] = {"count": len(spans), "longest_s": max(spans)}
    out["link"] = log.meta.get("link")
    out["chain"] = log.meta.get("chain")
    return out


def _cmd_stats(a) -> int:
    log = hlog.load(a.session)
    if "lat_us" not in log:
        raise LogFormatError(f"{a.session}: not a heli-rig session log (no 'lat_us' column)")
    s = session_stats(log)
    if a.json or a.json_out:
        cli.emit_json(a, s)
    else:
        _print_stats(a.session, s)
    if not s["complete"]:
        _err(f"{a.session}: incomplete session (the server did not stop cleanly): the "
             f"link counters are missing, figures above are from the logged rows only")
        return 1
    return 0


def _print_stats(path: str, s: dict) -> None:
    print(f"session {path}: {s['samples']} samples"
          + (f", {s['duration_s']:.2f} s" if s["samples"] else ""))
    if s["samples"]:
        la, sp = s["latency_us"], s["step_us"]
        print(f"  receive-to-send latency: median {la['median']:.0f} us, p99 {la['p99']:.0f} "
              f"us, max {la['max']:.0f} us")
        print(f"  controller step:         median {sp['median']:.0f} us, p99 {sp['p99']:.0f} "
              f"us, max {sp['max']:.0f} us")
        chain = s.get("chain") or []
        lv = ", ".join(f"{chain[k] if k < len(chain) else 'safe'} {n}"
                       for k, n in s["levels"].items())
        print(f"  answers by stage: {lv}")
        sp = s["stretches"]
        print(f"  gap-free stretches: {sp['count']}, the longest {sp['longest_s']:.3f} s "
              f"(heli-ident fit fits those longer than 1 s)")
    st = s.get("link")
    if st:
        late = st["late"]
        causes = ", ".join(f"{k} {v}" for k, v in st["late_causes"].items() if v) or "none"
        print(f"  late (> 2 ms): {late} of {st['answered']} "
              f"({100 * late / max(st['answered'], 1):.3f} %); causes: {causes}")
        rej = ", ".join(f"{k} {v}" for k, v in st["rejected"].items() if v) or "none"
        print(f"  received {st['received']}, rejected {sum(st['rejected'].values())} ({rej})"
              + (f"; taken polling {st['polled']}, in a blocking receive {st['blocked']}"
                 if "polled" in st else "")
              + (f"; rehearsed {st['rehearsed']} (sample early {st['early']}, failed "
                 f"{st['rehearsal_failures']}, the controller's paused over budget "
                 f"{st.get('rehearsal_backoffs', 0)} times)" if "rehearsed" in st else ""))
        print(f"  sequence: {st['gaps']} gaps, {st['lost']} lost, {st['stale']} stale "
              f"({st['recovered']} reordered)")
        print(f"  clipped: references {st['ref_clipped']}, voltages {st['v_clipped']}; "
              f"stage failures {st['stage_failures']}; estimator failures "
              f"{st['estimator_failures']}")
        print(f"  rig: missed answers {st['rig_missed']}, watchdog events "
              f"{st['rig_watchdog']}; server link losses {st['link_lost']}, restarts "
              f"{st['restarts']}; stopped by {st['stop_reason']}")


# --- parser -----------------------------------------------------------------------------

def _port(text: str) -> int:
    try:
        return net.parse_port(text)
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _nonneg(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = float("nan")
    if not v >= 0:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
    return v


def _seq(text: str) -> int:
    try:
        v = int(text, 0)
    except ValueError:
        v = -1
    if not 0 <= v < pk.SEQ_MOD:
        raise argparse.ArgumentTypeError(f"expected a sequence number in [0, 2^32), got "
                                         f"{text!r}")
    return v


def _positive(text: str) -> float:
    v = _nonneg(text)
    if v == 0:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}")
    return v


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="heli-rig", description=__doc__.split("\n")[0],
                                 epilog="examples:" + EXAMPLES,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("serve", help="run a controller for the rig over UDP",
                       epilog="example:" + EXAMPLES,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    s.add_argument("--controller", choices=sorted(CONTROLLERS), default="lqri")
    s.add_argument("--estimator", choices=ESTIMATORS, default="encoders")
    s.add_argument("--imu-seed", type=int, default=0,
                   help="IMU unit the Kalman filter calibrates for (the stand-in's --seed)")
    s.add_argument("--params", default="report_2019",
                   help="parameters the controllers are designed on (preset or TOML); their "
                        "v_min/v_max are the voltage limits")
    s.add_argument("--host", default="127.0.0.1")
    s.add_argument("--port", type=_port, default=18500)
    s.add_argument("--log", help="session log to create (.npz)")
    s.add_argument("--watchdog-ms", type=_positive, default=50.0)
    s.add_argument("--safe-voltage", type=float, default=0.0,
                   help="V on each motor when not armed and at the stop")
    s.add_argument("--duration", type=_positive, help="stop after this many seconds")
    s.add_argument("--max-samples", type=int, help="stop after this many answers")
    s.add_argument("--idle", type=_positive, help="stop after this many seconds of silence")
    s.add_argument("--block-rows", type=int, default=500, help="log rows per block")
    s.add_argument("--rt", action="store_true", help="ask for SCHED_FIFO priority 10")
    s.add_argument("--cpu", type=int, help="pin the server to this CPU")
    s.add_argument("--poll-us", type=_nonneg, default=0.0,
                   help="poll the socket this long either side of the next sample's due "
                        "time instead of sleeping (no wake-up in the latency; for a PC of "
                        "its own, e.g. 300; default 0: never)")
    s.add_argument("--rehearse-us", type=_nonneg, default=server.ServerConfig.rehearse_s * 1e6,
                   help="a dry run of the last answer ends this long before the next sample "
                        "is due, so the answer finds its code in the cache (default "
                        "%(default).0f; 0: never)")
    s.set_defaults(func=_cmd_serve)
    m = sub.add_parser("sim", help="the stand-in rig on loopback")
    m.add_argument("--params", help="plant parameters (preset or TOML; default report_2019, "
                                    "or the FMU's own with --fmu)")
    m.add_argument("--fmu", help="a helilab plant FMU (heli-fmu export) as the plant")
    m.add_argument("--host", default="127.0.0.1")
    m.add_argument("--port", type=_port, default=18500)
    m.add_argument("--duration", type=_positive, default=20.0, help="seconds of real time")
    m.add_argument("--scenario", choices=sorted(SCENARIOS), default="joystick")
    m.add_argument("--ref-csv", help="references from a CSV (t, p_ref, e_dot_ref, ...)")
    m.add_argument("--seed", type=int, default=0)
    m.add_argument("--noise-angle", type=_nonneg, default=0.0, help="encoder noise sd, rad")
    m.add_argument("--noise-rate", type=_nonneg, default=0.0, help="rate noise sd, rad/s")
    m.add_argument("--imu", action="store_true", help="send the simulated IMU too")
    m.add_argument("--latency-ms", type=_nonneg, default=0.0)
    m.add_argument("--jitter-ms", type=_nonneg, default=0.0)
    m.add_argument("--loss", type=_nonneg, default=0.0, help="measurement loss probability")
    m.add_argument("--reorder", type=_nonneg, default=0.0, help="reorder probability")
    m.add_argument("--answer-loss", type=_nonneg, default=0.0)
    m.add_argument("--watchdog-ms", type=_positive, default=50.0)
    m.add_argument("--safe-voltage", type=float, default=0.0)
    m.add_argument("--out", help="rig-side log to write (.npz or .csv)")
    m.add_argument("--force", action="store_true", help="replace --out")
    m.add_argument("--rt", action="store_true", help="ask for SCHED_FIFO priority 10")
    m.add_argument("--cpu", type=int, help="pin the stand-in to this CPU")
    m.add_argument("--answer-poll-us", type=_nonneg, default=0.0,
                   help="poll for the answer this long after each send before sleeping "
                        "until it (0: sleep at once, as a blocking receive does)")
    m.add_argument("--seq0", type=_seq, default=0,
                   help="sequence number of the first sample (the u32 counter wraps)")
    m.set_defaults(func=_cmd_sim)
    t = sub.add_parser("stats", help="timing and fault counters of a session log")
    t.add_argument("session")
    t.set_defaults(func=_cmd_stats)
    return ap


def main(argv: list[str] | None = None) -> int:
    return cli.main("heli-rig", build_parser(), lambda a: a.func(a), argv)


if __name__ == "__main__":
    sys.exit(main())
