"""A ``heli-rig serve`` + ``heli-rig sim`` process pair on loopback, flown to the end.

What the rig-bridge tests and ``benchmarks/bench_rig.py`` run: two real
processes talking UDP on 127.0.0.1, each bounded in time (the server stops
on 1 s of silence after the stand-in finishes).
"""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from hw import log as hlog

PY = sys.executable


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class Flight:
    session: hlog.Log | None
    rig: hlog.Log
    serve: dict | None
    sim: dict
    serve_rc: int | None
    sim_rc: int
    #: the probe's record beside the server (hw.rig.stalls.watch: stalls and yardstick
    #: marks, ns CLOCK_REALTIME), if probed
    probe: dict | None = None
    rig_probe: dict | None = None  # the same beside the stand-in rig


def start_probe(seconds: float, cpu: int | None) -> subprocess.Popen:
    """The stall probe (:mod:`hw.rig.stalls`) with SCHED_FIFO, pinned to ``cpu``."""
    args = [PY, "-m", "hw.rig.stalls", "--seconds", str(seconds), "--rt"]
    if cpu is not None:
        args += ["--cpu", str(cpu)]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    if "probing" not in proc.stderr.readline():
        proc.kill()
        raise RuntimeError("the stall probe did not start")
    return proc


def start_server(folder: Path, port: int, controller: str, *extra: str,
                 log: bool = True) -> subprocess.Popen:
    """``heli-rig serve`` in a child process; returns once it listens (or raises)."""
    args = [PY, "-m", "mpc.rigcli", "serve", "--controller", controller, "--port", str(port),
            "--json", *extra]
    if log:
        args += ["--log", str(folder / "session.npz")]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=folder)
    deadline = time.monotonic() + 120  # imports and the MPC build on a loaded machine
    line = ""
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        if "serving" in line or not line:
            break
    if "serving" not in line:
        proc.kill()
        raise RuntimeError(f"heli-rig serve did not start: {line}{proc.stderr.read()}")
    return proc


def run_sim(folder: Path, port: int, duration: float, *extra: str) -> tuple[dict, int]:
    folder.mkdir(parents=True, exist_ok=True)
    out = folder / "rig.npz"
    proc = subprocess.run([PY, "-m", "mpc.rigcli", "sim", "--port", str(port), "--duration",
                           str(duration), "--out", str(out), "--force", "--json", *extra],
                          capture_output=True, text=True, cwd=folder,
                          timeout=duration + 120)
    try:
        stats = json.loads(proc.stdout)
    except json.JSONDecodeError:
        raise RuntimeError(f"heli-rig sim failed ({proc.returncode}): {proc.stderr}") from None
    return stats, proc.returncode


def fly(folder: Path, controller: str, duration: float, sim_args=(), serve_args=(),
        kill_after: float | None = None, kill_signal=signal.SIGKILL,
        probe_cpu: int | None | bool = False, rig_probe_cpu: int | None | bool = False,
        pause_rig: tuple[float, float] | None = None) -> Flight:
    """Serve ``controller`` and fly the stand-in rig against it for ``duration`` s.

    ``kill_after``: send ``kill_signal`` to the server that many seconds into
    the flight (the stand-in keeps flying on its own). ``probe_cpu``: run the
    stall probe beside the server on that CPU (None: unpinned; False: none);
    ``rig_probe_cpu``: another beside the stand-in. ``pause_rig=(at, seconds)``: stop
    the stand-in's process (SIGSTOP) that many seconds into the flight, for ``seconds``:
    a machine that does not run it.
    """
    folder.mkdir(parents=True, exist_ok=True)
    port = free_port()
    srv = start_server(folder, port, controller, "--idle", "1", *serve_args)
    probes = {}
    try:
        for role, cpu in (("server", probe_cpu), ("rig", rig_probe_cpu)):
            if cpu is not False:
                probes[role] = start_probe(duration + 30.0, cpu)  # covers the stand-in's start
        if kill_after is None and pause_rig is None:
            sim_stats, sim_rc = run_sim(folder, port, duration, *sim_args)
        else:
            sim = subprocess.Popen([PY, "-m", "mpc.rigcli", "sim", "--port", str(port),
                                    "--duration", str(duration), "--out",
                                    str(folder / "rig.npz"), "--force", "--json", *sim_args],
                                   stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                   cwd=folder)
            # the stand-in starts flying seconds after launch (imports): wait until the
            # session log holds its first block (1 s of answers), then count from there
            t0 = time.monotonic()
            while time.monotonic() - t0 < 120 and _logged(folder) < 1:
                time.sleep(0.05)
            if pause_rig is not None:
                time.sleep(pause_rig[0])
                sim.send_signal(signal.SIGSTOP)
                time.sleep(pause_rig[1])
                sim.send_signal(signal.SIGCONT)
            if kill_after is not None:
                time.sleep(kill_after)
                srv.send_signal(kill_signal)
            out, err = sim.communicate(timeout=duration + 120)
            if not out.strip():
                raise RuntimeError(f"heli-rig sim failed ({sim.returncode}): {err}")
            sim_stats, sim_rc = json.loads(out), sim.returncode
        out, err = srv.communicate(timeout=30)
        records = {}
        for role, probe in probes.items():
            probe.terminate()  # it has seen the whole flight; its SIGTERM ends it early
            pout, _ = probe.communicate(timeout=30)
            records[role] = json.loads(pout) if pout.strip() else None
            if records[role] is not None:  # beside the logs, for a look afterwards
                (folder / f"probe-{role}.json").write_text(pout)
    finally:
        for p in (srv, *probes.values()):
            if p.poll() is None:
                p.kill()
                p.wait()
    serve_stats = json.loads(out) if out.strip() else None
    path = folder / "session.npz"
    session = hlog.load(path) if path.exists() else None
    return Flight(session, hlog.load(folder / "rig.npz"), serve_stats, sim_stats,
                  srv.returncode, sim_rc, records.get("server"), records.get("rig"))


def _logged(folder: Path) -> int:
    """Rows in the session log so far (it grows by a block of 500 once a second)."""
    p = folder / "session.npz"
    if not p.exists():
        return 0
    return hlog.load(p).n
