"""Session logs: in blocks, a plain .npz after a clean stop, whole blocks after a crash."""

from __future__ import annotations

import numpy as np
import pytest

from hw import log as hlog
from hw.errors import ConfigError, LogFormatError
from hw.rig import session

COLS = ["t", "p", "Vf", "seq"]


def _write(path, n, block, close=True):
    w = session.SessionWriter(path, COLS, meta={"controller": "test"}, block_rows=block)
    for k in range(n):
        row = w.row()
        row[:] = (k * 0.002, np.sin(k / 50), 1.0 + k % 3, k)
        if w.commit():
            w.flush()
    if close:
        w.close({"link": {"late": 3}})
    else:
        w.abandon()
    return w


def test_clean_session_is_an_ordinary_npz_and_a_log(tmp_path):
    path = tmp_path / "s.npz"
    _write(path, 1234, 100)
    with np.load(path) as z:  # numpy's own reader: the central directory is there
        assert z["b000000"].shape == (100, 4)
        assert sorted(z.files)[:2] == ["_header", "_meta"]
    log = hlog.load(path)  # what heli-ident fit reads
    assert log.n == 1234
    np.testing.assert_array_equal(log["seq"], np.arange(1234))
    np.testing.assert_allclose(log.t, np.arange(1234) * 0.002, rtol=0, atol=0)
    assert log.meta["complete"] is True and log.meta["blocks"] == 13
    assert log.meta["link"] == {"late": 3} and log.meta["controller"] == "test"
    assert log.units["p"] == "rad"


def test_crash_loses_only_the_block_being_filled(tmp_path):
    path = tmp_path / "crash.npz"
    _write(path, 1234, 100, close=False)  # 12 whole blocks written, 34 rows in memory
    log = hlog.load(path)
    assert log.n == 1200 and log.meta["complete"] is False
    np.testing.assert_array_equal(log["seq"], np.arange(1200))


def test_torn_block_is_dropped(tmp_path):
    path = tmp_path / "torn.npz"
    _write(path, 1000, 100)
    data = path.read_bytes()
    # cut in the middle of the 8th block (a crash during its write)
    start = data.index(b"b000007.npy")
    path.write_bytes(data[:start + 500])
    log = hlog.load(path)
    assert log.n == 700 and log.meta["complete"] is False


def test_corrupt_block_stops_at_the_last_good_one(tmp_path):
    path = tmp_path / "bad.npz"
    _write(path, 500, 100)
    data = bytearray(path.read_bytes())
    i = data.index(b"b000003.npy") + 200
    data[i] ^= 0xFF  # a flipped byte: the CRC-32 of that member fails
    path.write_bytes(bytes(data))
    assert hlog.load(path).n == 300


def test_never_overwrites_and_checks_its_arguments(tmp_path):
    path = tmp_path / "s.npz"
    path.write_bytes(b"someone else's file")
    with pytest.raises(ConfigError, match="already exists"):
        session.SessionWriter(path, COLS)
    assert path.read_bytes() == b"someone else's file"
    with pytest.raises(ConfigError, match="must end in .npz"):
        session.SessionWriter(tmp_path / "s.csv", COLS)
    with pytest.raises(ConfigError, match="start with 't'"):
        session.SessionWriter(tmp_path / "x.npz", ["p", "t"])


def test_plain_npz_logs_still_load_and_foreign_files_are_named(tmp_path):
    plain = tmp_path / "plain.npz"
    hlog.save(hlog.Log(np.arange(3.0), {"p": np.zeros(3)}), plain)
    assert not session.is_session(plain)
    assert hlog.load(plain).n == 3
    with pytest.raises(LogFormatError, match="not a helilab rig session"):
        session.read(plain)


def _lossy(path, lost=(), restart=None, n=3000):
    """A session of ticks 0..n-1 at 2 ms without the rows of ``lost`` (the server's gap
    column counts them) and with the controllers restarted at tick ``restart``."""
    from hw.rig.packet import Status

    w = session.SessionWriter(path, ["t", "p", "Vf", "seq", "gap", "status"], block_rows=700)
    gap = 0
    for k in range(n):
        if k in lost:
            gap += 1
            continue
        row = w.row()
        row[:] = (k * 0.002, np.sin(k / 50), 1.0, k, gap,
                  Status.RESTARTED if k in (0, restart) else 0)
        gap = 0
        if w.commit():
            w.flush()
    w.close({})
    return hlog.load(path)


def test_stretches_split_a_session_at_its_lost_samples_and_restarts(tmp_path):
    log = _lossy(tmp_path / "s.npz", lost={1000, 1001, 2500}, restart=1800)
    parts = session.stretches(log)
    # ticks [0, 1000), [1002, 1800), [1800, 2500), [2501, 3000)
    assert [(p["seq"][0], p["seq"][-1]) for p in parts] == [
        (0, 999), (1002, 1799), (1800, 2499), (2501, 2999)]
    for p in parts:
        np.testing.assert_allclose(np.diff(p.t), 0.002, rtol=0, atol=1e-12)  # uniform
        assert p.meta["stretch"] == [p.t[0], p.t[-1]] and p.meta["source"] == str(
            tmp_path / "s.npz")
    # spans 1.998, 1.594, 1.398 and 0.996 s: longer than 1.45 s are the first two
    assert [p["seq"][0] for p in session.stretches(log, 1.45)] == [0, 1002]
    with pytest.raises(LogFormatError, match=r"s\.npz: 3 lost samples split the session "
                       r"into 4 gap-free stretches, none longer than 3 s \(the longest "
                       r"1\.998 s from t 0\.000 s\)"):
        session.stretches(log, 3.0)


def test_stretches_of_a_session_without_gaps_or_of_another_log_are_the_log(tmp_path):
    whole = _lossy(tmp_path / "s.npz")
    assert session.stretches(whole) == [whole]
    plain = hlog.Log(np.arange(10) * 0.004, {"p": np.zeros(10)})
    assert session.stretches(plain, 100.0) == [plain]


def test_a_session_fits_the_voltages_the_rig_applied(tmp_path):
    """A late answer (MISSED on the next datagram): the rig held its voltages, the fit
    uses those; under the rig's watchdog (WATCHDOG too) the session cannot tell them."""
    from hw.rig.packet import Flag, Status

    w = session.SessionWriter(tmp_path / "s.npz", ["t", "seq", "flags", "gap", "status", "Vf",
                                                    "Vb", "Vs", "Vd"], block_rows=500)
    flags = {11: Flag.MISSED, 12: Flag.MISSED, 31: Flag.MISSED | Flag.WATCHDOG}
    for k in range(60):
        vf, vb = 1.0 + k, 2.0 + k
        w.append((k * 0.002, k, int(Flag.ARMED | flags.get(k, 0)), 0,
                  int(Status.RESTARTED) if k == 0 else 0, vf, vb, vf + vb, vb - vf))
    w.close({})
    log = hlog.load(tmp_path / "s.npz")
    applied, unknown = session.as_applied(log)
    # ticks 10 and 11 were answered late: the rig held tick 9's voltages over both
    np.testing.assert_array_equal(applied["Vf"][9:13], [10.0, 10.0, 10.0, 13.0])
    np.testing.assert_array_equal(applied["Vs"][9:13], [21.0, 21.0, 21.0, 27.0])
    np.testing.assert_array_equal(np.flatnonzero(applied["held"]), [10, 11])
    np.testing.assert_array_equal(np.flatnonzero(unknown), [30])
    assert log["Vf"][10] == 11.0  # the loaded log itself is left as it was
    # the fit's stretches: the unknown row is left out, the rest split around it
    parts = session.stretches(log)
    assert [(p["seq"][0], p["seq"][-1]) for p in parts] == [(0, 29), (31, 59)]
    assert parts[0]["Vf"][10] == 10.0
