"""The rig bridge end to end on loopback: ``heli-rig serve`` + ``heli-rig sim`` in real time.

Each flight is one serve process and one stand-in process, bounded in time
(``HELILAB_RIG_SECONDS``, default 60 s, for the two long flights) and
stopping by themselves (the server on 1 s of silence). The stand-in's
plant is the report's rig with the arm's centrifugal terms (k_cf = 1, the
physics the identification fits), the controllers are designed on it.
"""

from __future__ import annotations

import json
import os
import signal

import numpy as np
import pytest

from hw import params, sim
from hw.rig import packet as pk
from hw.rig import session as rig_session
from hw.rig import stalls
from hw.rig.server import LATE_NS
from hw.rig.standin import SensorNoise
from ident import cli as ident_cli
from ident.experiment import WARMUP_S
from mpc import baseline, rigcli
from mpc.controller import MpcController
from mpc.design import MpcConfig
from mpc.rigflight import fly
from mpc.simcli import SCENARIOS

pytestmark = pytest.mark.slow

SECONDS = float(os.environ.get("HELILAB_RIG_SECONDS", "60"))
PLANT = params.preset("report_2019").with_(k_cf=1.0, name="stand-in")
NOISE = (2e-4, 2e-3)  # rad, rad/s: about an encoder count of a 4096-line encoder
SEED = 3
LATE_SHARE = 0.001  # the bar: at most 0.1 % of the answers later than 2 ms
#: Above this share of a flight stalled on either CPU (the probes' record) the machine is
#: too loaded for its answers' timing to say anything of the bridge: the judge below was
#: checked up to 7 % (a 60 s LQR+I flight, every late answer explained); in a suite run
#: whose host stalled the CPUs for 45-55 % of the flights it could not tell them apart.
MAX_STALLED = 0.05


@pytest.fixture(scope="module")
def plant_toml(tmp_path_factory):
    path = tmp_path_factory.mktemp("rig") / "standin.toml"
    params.save(PLANT, path)
    return str(path)


def _flight(tmp_path_factory, plant_toml, controller, seconds, extra=(),
            serve_args_extra=(), **kw):
    folder = tmp_path_factory.mktemp(controller)
    sim_args = ["--params", plant_toml, "--rt", "--scenario", "joystick", "--seed", str(SEED),
                "--noise-angle", str(NOISE[0]), "--noise-rate", str(NOISE[1]), *extra]
    return fly(folder, controller, seconds, sim_args=sim_args,
               serve_args=["--params", plant_toml, "--rt", *serve_args_extra], **kw)


#: The long flights pin the stand-in and the server to CPUs of their own and run a
#: stall probe beside each (hw.rig.stalls, above their priority), when the machine
#: has two CPUs; else one unpinned probe.
PINNED = (os.cpu_count() or 1) >= 2


def _timed_flight(tmp_path_factory, plant_toml, controller):
    if PINNED:
        return _flight(tmp_path_factory, plant_toml, controller, SECONDS, extra=["--cpu", "0"],
                       serve_args_extra=["--cpu", "1"], probe_cpu=1, rig_probe_cpu=0)
    return _flight(tmp_path_factory, plant_toml, controller, SECONDS, probe_cpu=None)


@pytest.fixture(scope="module")
def lqri_flight(tmp_path_factory, plant_toml):
    return _timed_flight(tmp_path_factory, plant_toml, "lqri")


@pytest.fixture(scope="module")
def mpc_flight(tmp_path_factory, plant_toml):
    return _timed_flight(tmp_path_factory, plant_toml, "mpc")


def _judgeable(name, f):
    """The probes' records (server, stand-in) of a flight the machine let run.

    Skips, saying how much, when it stalled either CPU for more than MAX_STALLED
    of the flight: then nothing that depends on timing can be judged, not even that
    every tick was answered in order (a server stalled for longer than its socket's
    buffer lasts loses datagrams in the kernel).
    """
    srv_cpu = stalls.CpuRecord(f.probe)
    rig_cpu = stalls.CpuRecord(f.rig_probe) if f.rig_probe is not None else srv_cpu
    rx_ns = np.round(f.session["rx_unix_s"] * 1e9).astype(np.int64)
    flight = (int(rx_ns[0]), int(rx_ns[-1] + round(f.session["lat_us"][-1] * 1e3)))
    srv_stalled, rig_stalled = srv_cpu.covered(*flight), rig_cpu.covered(*flight)
    if max(srv_stalled, rig_stalled) > MAX_STALLED * (flight[1] - flight[0]):
        pytest.skip(f"{name}: the machine stalled the server's CPU {srv_stalled / 1e9:.1f} s "
                    f"and the stand-in's {rig_stalled / 1e9:.1f} s of the "
                    f"{(flight[1] - flight[0]) / 1e9:.0f} s flight ({f.serve['late']} answers "
                    f"late at the server, {f.serve['answered']} of {f.sim['ticks']} ticks "
                    f"answered): too loaded to judge the bridge's timing (at most "
                    f"{MAX_STALLED:.0%})")
    return srv_cpu, rig_cpu


def _check_late(name, f):
    """At most 0.1 % of the answers late for a reason of the bridge's own.

    The probes (hw.rig.stalls, above the loops' priority on their CPUs) record
    the stalls, when the CPU was given to nothing at the loops' priority, and
    the yardstick, how much slower than usual (its median in the flight) the CPU
    ran. The server's queue is replayed at the usual speed without the stalls
    (stalls.usual_latency: a stall delays the datagrams it held back after it
    is over); an answer late in the flight but on time in the replay is the
    machine's. At the rig the round trip splits at the server's arrival stamp
    into the stand-in's send path (its CPU, at its usual speed) and the server's
    replayed part. Both sides are counted and printed, with what is left. A flight
    the machine stalled for more than MAX_STALLED of its time is not judged (skipped,
    saying how much it was stalled).
    """
    s, r, ses = f.serve, f.sim, f.session
    srv_cpu, rig_cpu = _judgeable(name, f)
    lat_ns = np.round(ses["lat_us"] * 1e3).astype(np.int64)
    rx_ns = np.round(ses["rx_unix_s"] * 1e9).astype(np.int64)
    sent_ns = rx_ns + lat_ns
    usual = stalls.usual_latency(rx_ns, np.round(ses["ready_unix_s"] * 1e9),
                                 rx_ns + np.round(ses["queue_us"] * 1e3), sent_ns, srv_cpu,
                                 ses["cpu_ready_us"] * 1e3, ses["cpu_sent_us"] * 1e3)
    late = np.flatnonzero(lat_ns > LATE_NS)
    assert late.size == s["late"]  # the log holds every answer the counters count
    server_own = [(int(ses["seq"][i]), round(lat_ns[i] / 1e3), round(usual[i] / 1e3))
                  for i in late if usual[i] > LATE_NS]
    by_stalls = sum(1 for i in late  # kept 2 ms once its own stalled time is taken out
                    if lat_ns[i] - srv_cpu.covered(rx_ns[i], sent_ns[i]) <= LATE_NS)
    row = {int(q): i for i, q in enumerate(ses["seq"])}
    rig_own = []
    for seq, sent, arrival in r["late_trips"]:
        i = row[seq]
        if (rig_cpu.usual_case(sent, int(rx_ns[i])) + usual[i]
                + srv_cpu.usual_case(int(sent_ns[i]), arrival)) > LATE_NS:
            rig_own.append((seq, round((rx_ns[i] - sent) / 1e3), round(lat_ns[i] / 1e3),
                            round((arrival - sent_ns[i]) / 1e3)))
    unrecorded = r["late"] - len(r["late_trips"])  # beyond the first 1000: counted as own
    rig_unexplained = len(rig_own) + unrecorded
    print(f"  {name}: late answers at the server {s['late']} of {s['answered']} "
          f"({100 * s['late'] / s['answered']:.3f} %), {s['late'] - len(server_own)} of them "
          f"on time but for the machine ({by_stalls} by its stalls alone; the server's CPU: "
          f"{len(srv_cpu)} stalls, "
          f"{srv_cpu.total_ns / 1e6:.0f} ms in all, slowdown p99 "
          f"{srv_cpu.slowdown_quantile(0.99):.1f}), {len(server_own)} the bridge's own "
          f"({100 * len(server_own) / s['answered']:.3f} %); at the rig {r['late']} late, "
          f"{r['late'] - rig_unexplained} on time but for the machine (the stand-in's CPU: "
          f"{len(rig_cpu)} stalls, {rig_cpu.total_ns / 1e6:.0f} ms), {rig_unexplained} not "
          f"explained by it")
    if server_own:
        print(f"  the bridge's own [seq, us, us at the usual speed]: {server_own[:12]}")
    if rig_own:
        print(f"  unexplained at the rig [seq, send path us, server us, back us]: {rig_own[:12]}")
    assert len(server_own) <= LATE_SHARE * s["answered"]
    assert rig_unexplained <= LATE_SHARE * r["ticks"]


def _offline(ctrl, seconds):
    """The same flight offline: hw.sim's Python loop, the stand-in's noise replayed."""
    cfg = sim.RunConfig(duration=seconds, references=SCENARIOS["joystick"](),
                        e0=-PLANT.e_offset)
    return sim.run(PLANT, ctrl, cfg, estimator=SensorNoise(*NOISE, seed=SEED))


def _report(name, f):
    s, r = f.serve, f.sim
    print(f"\n{name}: {s['answered']} answers, server late {s['late']} "
          f"({100 * s['late'] / s['answered']:.3f} %) causes {s['late_causes']}; rig late "
          f"{r['late']}, missed {r['missed']}, stand-in ticks late {r['ticks_late']} "
          f"(max {r['max_tick_late_us']:.0f} us, paused {r['pauses']} times, "
          f"{r['paused_ms']:.0f} ms); schedulers {s['scheduler']} / "
          f"{r['scheduler']}; latency median "
          f"{np.median(f.session['lat_us']):.0f} us, p99 "
          f"{np.percentile(f.session['lat_us'], 99):.0f} us; "
          f"{100 * np.mean(f.session['rehearsed']):.0f} % of the samples after a rehearsal "
          f"({s['early']} there before it was due)")
    if s["late_samples"]:
        print(f"  late answers [seq, us, cause, arrival ns]: {s['late_samples'][:12]}")


def _check_equal_to_offline(f, off, name):
    rig, ses = f.rig, f.session
    n = rig.n
    assert ses.n == n == off.n
    np.testing.assert_array_equal(ses["seq"], np.arange(n))  # every sample, in order
    missed = np.flatnonzero(rig["answered"] == 0)
    # a silence longer than the server's watchdog (the stand-in itself stalled) restarts
    # the controllers by design: from there on the flights differ too
    restart = np.flatnonzero(ses["status"].astype(int) & pk.Status.RESTARTED)
    assert restart[0] == 0
    ends = [n] + ([int(missed[0])] if missed.size else []) + [int(i) for i in restart[1:2]]
    k = min(ends)
    # up to the first missed answer the flights are one computation: the same
    # plant, noise, controller arithmetic (float64 on the wire)
    for sig in ("x_p", "x_e", "x_lambda"):
        np.testing.assert_allclose(rig[sig][:k], off[sig][:k], rtol=0, atol=1e-9,
                                   err_msg=f"{name} {sig} before the first missed answer")
    np.testing.assert_allclose(ses["Vf"][:k], off["Vf"][:k], rtol=0, atol=1e-9)
    # then each missed answer holds the previous voltages for 2 ms: a kick far below
    # the sensor noise's own effect (deviation vs the noise-free offline run, printed)
    close = int(restart[1]) if restart.size > 1 else n
    dev = {s: float(np.max(np.abs(rig[s][:close] - off[s][:close])))
           for s in ("x_p", "x_e", "x_e_dot")}
    print(f"  {name}: equal to the offline run up to sample {k} of {n} (first missed "
          f"answer {int(missed[0]) if missed.size else None}, restarts after link losses "
          f"{restart.size - 1}); max deviation up to sample {close}: {dev}")
    if missed.size > LATE_SHARE * n:
        # more missed answers than the bridge may cause (the late check says whose they
        # are): each kick is small, but hundreds of them move the flight off the offline
        # one (229 missed, 0.76 %, in a loaded 60 s MPC flight: 9.5e-3 rad in elevation);
        # equal up to the first miss is the test
        print(f"  {name}: {missed.size} missed answers: the deviation after them is not held")
        return
    assert dev["x_p"] < 2e-3 and dev["x_e"] < 2e-3, dev  # rad: 10 x the angle noise


def test_lqri_flight_equals_offline_and_answers_on_time(lqri_flight):
    f = lqri_flight
    _report("lqri", f)
    assert f.serve_rc == 0 and f.sim_rc == 0
    _judgeable("lqri", f)
    assert f.serve["levels"]["lqri"] == f.serve["answered"]  # no fallback needed
    assert f.serve["answered"] == f.sim["ticks"] == int(round(SECONDS / 0.002))
    _check_equal_to_offline(f, _offline(baseline.LQRI(PLANT), SECONDS), "lqri")
    _check_late("lqri", f)


def test_mpc_flight_equals_offline_and_answers_on_time(mpc_flight):
    f = mpc_flight
    _report("mpc", f)
    assert f.serve_rc == 0 and f.sim_rc == 0
    _judgeable("mpc", f)
    assert f.serve["answered"] == f.sim["ticks"]
    fallbacks = f.serve["answered"] - f.serve["levels"]["mpc"]
    assert fallbacks == 0, f.serve["levels"]
    _check_equal_to_offline(f, _offline(MpcController(PLANT, MpcConfig()), SECONDS), "mpc")
    _check_late("mpc", f)


def _fit_recovers_the_stand_in(session_path, tmp_path, capsys):
    """``heli-ident fit`` of a session: the stand-in's parameters inside the 95 % intervals."""
    out = tmp_path / "fit.toml"
    # a small fit: the three parameters this flight excites best, geometry anchored;
    # the data alone (the prior is for real rigs, whose truth is not known)
    rc = ident_cli.main(["fit", str(session_path), "--rig", "report_2019", "--free",
                         "Kf,J_p,J_e", "--prior", "off", "--out", str(out), "--json"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    for name, e in summary["estimates"].items():
        truth = getattr(PLANT, name)
        print(f"  {name}: fit {e['value']:.5g}, 95 % CI [{e['ci95'][0]:.5g}, "
              f"{e['ci95'][1]:.5g}], stand-in {truth:.5g}")
        assert e["ci95"][0] <= truth <= e["ci95"][1], (name, e, truth)
    return summary


def test_session_log_fits_and_recovers_the_stand_in_parameters(lqri_flight, tmp_path, capsys):
    # the joystick flight sets the head on the stand-in's table twice (about 29.8 s and
    # 31.8 s): the fit, whose model has no stops, must leave those samples out
    ses = lqri_flight.session
    assert np.min(ses["e"]) + PLANT.e_offset < PLANT.e_stop_low
    summary = _fit_recovers_the_stand_in(ses.meta["source"], tmp_path, capsys)
    # no sample lost: one log, unless the machine stalled the link into a restart of the
    # controllers or the rig's watchdog (then the stretches between)
    parts = rig_session.stretches(ses, WARMUP_S)
    assert len(summary["sources"]) == len(parts)
    if len(parts) == 1:
        assert summary["sources"] == [ses.meta["source"]]


def test_a_session_with_lost_samples_fits_stretch_by_stretch(tmp_path_factory, plant_toml,
                                                             tmp_path, capsys):
    # a lab link that loses a datagram now and then (0.05 %: about 8 in 30 s)
    f = _flight(tmp_path_factory, plant_toml, "lqri", 30.0, extra=["--loss", "0.0005"])
    assert f.serve_rc == 0 and f.sim["n_dropped"] >= 2
    summary = _fit_recovers_the_stand_in(f.session.meta["source"], tmp_path, capsys)
    # each gap-free stretch longer than the 1 s warm-up is a log of its own
    print(f"  {f.sim['n_dropped']} samples lost: {len(summary['sources'])} stretches fitted")
    assert len(summary["sources"]) == len(rig_session.stretches(f.session, WARMUP_S)) >= 2
    # heli-rig stats shows the same split: one stretch more than the rows after a gap
    with capsys.disabled():  # the lines above, kept in the output
        print(capsys.readouterr().out, end="")
    assert rigcli.main(["stats", f.session.meta["source"], "--json"]) == 0
    stretches = json.loads(capsys.readouterr().out)["stretches"]
    # every gap splits (as may the machine's restarts and the rig's watchdog)
    assert stretches["count"] == len(rig_session.stretches(f.session))
    assert stretches["count"] >= 1 + np.count_nonzero(f.session["gap"])
    assert stretches["count"] >= len(summary["sources"])


def test_stats_command_reads_the_session(lqri_flight, capsys):
    rc = rigcli.main(["stats", lqri_flight.session.meta["source"], "--json"])
    assert rc == 0
    s = json.loads(capsys.readouterr().out)
    assert s["samples"] == lqri_flight.serve["answered"] and s["complete"]
    assert s["link"]["late"] == lqri_flight.serve["late"]
    # every datagram was taken one way or the other (the default never polls)
    link = s["link"]
    assert link["polled"] + link["blocked"] == link["received"] and link["polled"] == 0


def test_loss_and_jitter_keep_the_loop_stable_and_are_counted(tmp_path_factory, plant_toml,
                                                              capsys):
    f = _flight(tmp_path_factory, plant_toml, "lqri", 20.0,
                extra=["--loss", "0.05", "--jitter-ms", "1", "--reorder", "0.01",
                       "--answer-loss", "0.01"])
    s, r = f.serve, f.sim
    _report("lqri, 5 % loss, 1 ms jitter", f)
    assert f.serve_rc == 0 and f.sim_rc == 0
    print(f"  injected: {r['n_dropped']} dropped, {r['n_reordered']} reordered, "
          f"{r['n_answers_dropped']} answers dropped; server: lost {s['lost']}, stale "
          f"{s['stale']} (reordered {s['recovered']}), gaps {s['gaps']}, MISSED flags "
          f"{s['rig_missed']}; rig missed {r['missed']}")
    # what the stand-in injected is what the server counted
    assert s["lost"] == r["n_dropped"] > 0.03 * r["ticks"]
    assert s["recovered"] == s["stale"] == r["n_reordered"] > 0
    assert s["answered"] == r["ticks"] - r["n_dropped"] - r["n_reordered"]
    # the rig's MISSED flag rides on the next datagram: the server sees it when that
    # one arrives in order
    rig = f.rig
    gone = set(r["dropped"]) | set(r["reordered"])
    missed = np.flatnonzero(rig["answered"] == 0)
    expected = sum(1 for k in missed if k + 1 < rig.n and k + 1 not in gone)
    assert s["rig_missed"] == expected
    assert r["missed"] >= r["n_dropped"] + r["n_reordered"] + r["n_answers_dropped"]
    assert r["watchdog_events"] == 0  # a single lost sample is held, not a link loss
    # stable: it tracks as the clean offline flight does
    off = sim.run(PLANT, baseline.LQRI(PLANT), sim.RunConfig(
        duration=20.0, references=SCENARIOS["joystick"](), e0=-PLANT.e_offset))
    for x, ref in (("x_p", "p_ref"), ("x_e_dot", "e_dot_ref")):
        rms = [float(np.sqrt(np.mean((lg[x] - lg[ref]) ** 2))) for lg in (rig, off)]
        print(f"  RMS {ref} tracking error: impaired {rms[0]:.4f}, clean offline {rms[1]:.4f}")
        # 10 % of the missed samples' effect allowed; a destabilized loop is far beyond
        assert rms[0] < 1.1 * rms[1], (x, rms)
    assert np.max(np.abs(rig["x_e"])) < 0.8  # rad: far from the stops at +-1 rad
    # 5 % loss leaves no gap-free stretch a fit can use: one line naming the file, exit 2
    with capsys.disabled():  # the flight's report above, kept in the output
        print(capsys.readouterr().out, end="")
    rc = ident_cli.main(["fit", f.session.meta["source"], "--rig", "report_2019", "--free",
                         "Kf", "--out", str(f.session.meta["source"]) + ".toml"])
    err = capsys.readouterr().err.strip()
    print(f"  heli-ident fit: {err}")
    assert rc == 2 and "\n" not in err and "Traceback" not in err
    assert f"session.npz: {s['lost'] + s['stale']} lost samples split the session" in err


def test_sequence_numbers_wrap_with_loss_and_reorders_counted_right(tmp_path_factory,
                                                                    plant_toml):
    # the rig model starts its run 1000 samples before the u32 counter wraps (2 s)
    seq0 = pk.SEQ_MOD - 1000
    f = _flight(tmp_path_factory, plant_toml, "lqri", 4.0,
                extra=["--seq0", str(seq0), "--loss", "0.05", "--reorder", "0.02"])
    s, r, ses, rig = f.serve, f.sim, f.session, f.rig
    assert f.serve_rc == 0 and f.sim_rc == 0
    print(f"\nwrap at sample 1000: injected {r['n_dropped']} dropped, {r['n_reordered']} "
          f"reordered; server lost {s['lost']}, stale {s['stale']} (reordered "
          f"{s['recovered']}), restarts {s['restarts']}; rig applied {r['applied']} of "
          f"{r['ticks']}, bad answers {r['bad_answers']}")
    assert s["lost"] == r["n_dropped"] > 0 and s["stale"] == s["recovered"] == r["n_reordered"]
    assert s["answered"] == r["ticks"] - r["n_dropped"] - r["n_reordered"]
    # no new run mid-flight (the one link loss is the silence after the stand-in's end)
    assert s["restarts"] == 0 and s["link_lost"] == 1 and r["bad_answers"] == 0
    # the session holds every seq the server got in order, in serial order across the wrap
    sent = {pk.seq_add(seq0, k) for k in range(r["ticks"])}
    seqs = ses["seq"].astype(np.int64)
    assert set(seqs.tolist()) == sent - set(r["dropped"]) - set(r["reordered"])
    step = np.diff(seqs) % pk.SEQ_MOD  # each row newer than the one before (RFC 1982)
    assert ((step >= 1) & (step < 2**31)).all()
    assert (seqs >= seq0).sum() > 900 and (seqs < 1000).sum() > 900  # both sides of the wrap
    # the stand-in matches its answers on both sides of the wrap: every sample that was
    # neither lost nor reordered on the way got its own answer back, applied in its tick
    # or counted late (the timed flights judge the lateness; the last ticks' answers may
    # come after the stand-in's end)
    gone = np.zeros(rig.n, bool)
    gone[[(q - seq0) % pk.SEQ_MOD for q in r["dropped"] + r["reordered"]]] = True
    late = np.zeros(rig.n, bool)
    assert len(r["late_seqs"]) == r["late"]  # all recorded (fewer than 1000)
    late[[(q - seq0) % pk.SEQ_MOD for q in r["late_seqs"]]] = True
    back = rig["answered"].astype(bool) | late
    for part in (slice(0, 1000), slice(1000, rig.n - 5)):
        kept = ~gone[part]
        print(f"  ticks {part.start}-{part.stop}: {kept.sum()} answers due, "
              f"{int(rig['answered'][part][kept].sum())} applied, {int(late[part][kept].sum())} "
              f"late")
        assert back[part][kept].all(), part
        assert rig["answered"][part][kept].mean() > 0.5, part


def test_killed_server_makes_the_rig_hold_safe_voltages(tmp_path_factory, plant_toml):
    watchdog = 0.05
    f = _flight(tmp_path_factory, plant_toml, "lqri", 6.0,
                extra=["--safe-voltage", "0.5", "--watchdog-ms", str(watchdog * 1e3)],
                kill_after=1.0, kill_signal=signal.SIGKILL)
    rig = f.rig
    assert f.serve_rc == -signal.SIGKILL
    last = int(np.flatnonzero(rig["answered"])[-1])
    assert last < rig.n - 100  # the server died mid-flight
    limit = last + int(round(watchdog / 0.002)) + 1  # within the watchdog time of the rig
    np.testing.assert_array_equal(rig["Vf"][limit:], 0.5)
    np.testing.assert_array_equal(rig["Vb"][limit:], 0.5)
    assert rig["watchdog"][limit:].all() and f.sim["watchdog_events"] == 1
    # the session log of the killed server reads up to its last whole block
    ses = f.session
    assert ses.meta["complete"] is False
    assert 500 <= ses.n <= last + 1 and ses.n % 500 == 0
    print(f"\nkilled server: last answer at sample {last}, safe voltages from sample "
          f"{int(np.flatnonzero(rig['watchdog'])[0])}; session kept {ses.n} samples")


def test_a_stalled_stand_in_pauses_its_plant_instead_of_racing(tmp_path_factory, plant_toml):
    # the machine stops the stand-in for 0.3 s (SIGSTOP): its schedule restarts from
    # there, so it neither sends the 150 missed ticks back to back nor counts them late
    f = _flight(tmp_path_factory, plant_toml, "lqri", 4.0, pause_rig=(0.5, 0.3))
    r, s = f.sim, f.serve
    assert f.serve_rc == 0 and f.sim_rc == 0
    assert r["ticks"] == 2000 and r["pauses"] >= 1 and r["paused_ms"] >= 250, r
    # the schedule only moves later: racing through the 150 missed ticks would send
    # them back to back, 150 gaps in a row under half a period. On schedule such a gap
    # follows only a send the machine delayed after its tick (the next one is on
    # time), so they come alone: 3 in a row is the bar
    short = np.diff(f.rig["sent_ms"]) < 1.0
    run = longest = 0
    for is_short in short:
        run = run + 1 if is_short else 0
        longest = max(longest, run)
    assert longest <= 3, (longest, int(short.sum()))
    # the server saw the silence (longer than its 50 ms watchdog) and the flight go on
    assert s["link_lost"] >= 1 and s["answered"] == 2000


def test_sigterm_stops_cleanly_with_safe_voltages(tmp_path_factory, plant_toml):
    f = _flight(tmp_path_factory, plant_toml, "lqri", 4.0, extra=["--safe-voltage", "0.5"],
                kill_after=1.0, kill_signal=signal.SIGTERM)
    assert f.serve_rc == 0 and f.serve["stop_reason"] == "SIGTERM"
    assert f.serve["stop_answer_sent"] and f.sim["stop_seen"]
    rig = f.rig
    last = int(np.flatnonzero(rig["answered"])[-1])
    np.testing.assert_array_equal(rig["Vf"][last + 2:], 0.5)  # STOP: safe at once
    ses = f.session
    assert ses.meta["complete"] and ses.n == f.serve["answered"]
    assert ses.meta["link"]["stop_reason"] == "SIGTERM"
    assert int(ses["status"][-1]) & pk.Status.LEVEL_MASK == 0


def test_kalman_filter_in_the_loop_on_the_rig_imu(tmp_path_factory, plant_toml):
    f = _flight(tmp_path_factory, plant_toml, "lqri", 8.0,
                extra=["--imu"],
                serve_args_extra=["--estimator", "kalman", "--imu-seed", str(SEED)])
    s, ses, rig = f.serve, f.session, f.rig
    assert f.serve_rc == 0 and s["estimator_failures"] == 0
    imu_rows = np.isfinite(ses["imu_gx"]).mean()
    assert 0.6 < imu_rows < 0.95  # the simulated IMU's own ~390 Hz clock against 500 Hz
    err = ses["p_hat"] - rig["x_p"][:ses.n]
    rms = float(np.sqrt(np.mean(err[ses.t > 1.0] ** 2)))
    # the same filter offline (hw.sim with the simulated IMU, no link, no noise)
    from estimation.factory import make_estimator

    est, imu = make_estimator("kalman", PLANT, seed=SEED)
    off = sim.run(PLANT, baseline.LQRI(PLANT), sim.RunConfig(
        duration=8.0, references=SCENARIOS["joystick"](), e0=-PLANT.e_offset, seed=SEED),
        estimator=est, imu=imu)
    off_err = off["p_hat"] - off["x_p"]
    off_rms = float(np.sqrt(np.mean(off_err[off.t > 1.0] ** 2)))
    print(f"\nkalman in the loop: IMU in {100 * imu_rows:.0f} % of the samples, pitch "
          f"estimate RMS error {rms:.2e} rad (offline {off_rms:.2e} rad)")
    # on the bridge the filter estimates as well as offline: the encoder noise the
    # stand-in adds (2e-4 rad) may add to its error, a broken IMU path would not be close
    assert rms < 1.5 * off_rms + NOISE[0], (rms, off_rms)


def test_stand_in_flies_a_plant_fmu(tmp_path_factory, plant_toml):
    from hw.fmu import export_fmu
    from hw.fmuplant import run as fmu_run

    fmu = export_fmu(PLANT, tmp_path_factory.mktemp("fmu") / "heli.fmu").path
    f = _flight(tmp_path_factory, plant_toml, "lqri", 4.0, extra=["--fmu", str(fmu)])
    assert f.serve_rc == 0 and f.sim_rc == 0
    # the same flight offline on the same FMU, the stand-in's noise replayed
    off = fmu_run(fmu, baseline.LQRI(PLANT), sim.RunConfig(
        duration=4.0, references=SCENARIOS["joystick"](), e0=-PLANT.e_offset),
        params=PLANT, estimator=SensorNoise(*NOISE, seed=SEED))
    rig = f.rig
    missed = np.flatnonzero(rig["answered"] == 0)
    k = int(missed[0]) if missed.size else rig.n
    print(f"\nFMU plant: {rig.n} ticks, equal to the offline FMU run up to sample {k}")
    np.testing.assert_allclose(rig["x_p"][:k], off["x_p"][:k], rtol=0, atol=1e-9)
    np.testing.assert_allclose(rig["x_e"][:k], off["x_e"][:k], rtol=0, atol=1e-9)
