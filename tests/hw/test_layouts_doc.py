"""docs/layouts.md: every TOML example on the page is a layout the real reader accepts and
reads a file of its shape with; the shipped families' examples are the shipped files."""

import csv
import math
import re
import tomllib

import numpy as np
import pytest
import scipy.io

from hw import logio
from tests.conftest import REPO

PAGE = REPO / "docs" / "layouts.md"
BLOCKS = re.findall(r"```toml\n(.*?)```", PAGE.read_text(), flags=re.S)
N = 400
T = np.arange(N) * 0.002


def _truth(name: str) -> np.ndarray:
    """A plausible signal per canonical name, SI units (Vs_tilde stands for its Vs)."""
    name = "Vs" if name == "Vs_tilde" else name
    k = sum(map(ord, name)) % 7 + 1
    if name == "t":
        return T
    if name in ("Vs", "Vs_tilde"):
        return 7.2 + 0.3 * np.sin(k * T)
    if name in ("Vf", "Vb"):  # consistent with Vs and Vd: Vs = Vf + Vb, Vd = Vb - Vf
        return (_truth("Vs") + (1 if name == "Vb" else -1) * _truth("Vd")) / 2
    return 0.1 * np.sin(k * T + 0.3)  # angles (rad), rates (rad/s), Vd (V)


def _raw(name: str, lay: logio.Layout) -> np.ndarray:
    """What the file holds for ``name`` under the layout (degrees, Vs_tilde, sign)."""
    v = _truth(name).copy()
    if lay.angle_unit == "deg" and (name in logio.ANGLE_SIGNALS or name in logio.RATE_SIGNALS):
        v = np.degrees(v)
    if name == "Vs_tilde" or (name == "Vs" and lay.sum_voltage == "Vs_tilde"):
        v = v - lay.vs0
    return v * lay.sign.get(name, 1.0)


def _write(path, lay: logio.Layout) -> None:
    sig = lay.signals
    if lay.format == "mat":
        m = np.zeros((max(sig.values()) + 1, N))
        for k, i in sig.items():
            m[i] = _raw(k, lay)
        scipy.io.savemat(path, {lay.variable or "data": m.T if lay.orientation == "columns"
                                else m})
    elif lay.format == "struct":
        vals = np.zeros((N, max(v for k, v in sig.items() if k != "t") + 1))
        for k, i in sig.items():
            if k != "t":
                vals[:, i] = _raw(k, lay)
        scipy.io.savemat(path, {lay.variable: {"time": T[:, None],
                                               "signals": {"values": vals}}})
    elif lay.format == "vars":
        scipy.io.savemat(path, {(ref if isinstance(ref, str) else k): _raw(k, lay)[:, None]
                                for k, ref in sig.items()})
    else:
        with open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            names = list(sig)
            w.writerow([sig[k] for k in names])
            for j in range(N):
                w.writerow([repr(float(_raw(k, lay)[j])) for k in names])


def test_the_page_has_an_example_for_every_shipped_family():
    names = {tomllib.loads(b).get("name") for b in BLOCKS}
    assert set(logio.shipped_layouts()) <= names
    assert len(BLOCKS) >= len(logio.shipped_layouts()) + 7  # plus variants, formats, a pair


def test_every_key_and_signal_is_documented():
    text = PAGE.read_text()
    for key in ("name", "description", "format", "variable", "orientation", "angle_unit",
                "sum_voltage", "vs0", "rig", "required", "voltage_limit", "gap_factor",
                "[signals]", "[sign]", "[[part]]"):
        assert f"| `{key}` |" in text, key
    for s in sorted(logio.ANGLE_SIGNALS | logio.RATE_SIGNALS | set(logio.VOLTAGE_SIGNALS)):
        assert f"`{s}`" in text, s


@pytest.mark.parametrize("block", BLOCKS, ids=[tomllib.loads(b).get("name", "?")
                                               for b in BLOCKS])
def test_each_example_reads_a_file_of_its_shape(block, tmp_path):
    f = tmp_path / "layout.toml"
    f.write_text(block)
    lay = logio.load_layout(f)  # the real parser: unknown keys and bad values raise
    data = tomllib.loads(block)
    if lay.name in logio.shipped_layouts():
        shipped = (REPO / "hw" / "layouts" / f"{lay.name}.toml").read_text()
        assert data == tomllib.loads(shipped), "the page's copy drifted from the shipped file"
    subs = lay.parts or (lay,)
    ext = ".csv" if lay.format == "csv" else ".mat"
    files = [tmp_path / f"part{i}{ext}" for i in range(len(subs))]
    for p, sub in zip(files, subs, strict=True):
        _write(p, sub)
    log = logio.read_log(files if lay.parts else files[0], f)
    np.testing.assert_allclose(log.t, T, rtol=0, atol=1e-15)  # repr round-trips doubles
    mapped = {k for sub in subs for k in sub.signals} - {"t"}
    for k in mapped:
        want = _truth(k)
        # degree conversion and the vs0 shift round by a few ulps
        np.testing.assert_allclose(log["Vs" if k == "Vs_tilde" else k], want, rtol=1e-12,
                                   atol=1e-12, err_msg=k)
    if mapped & set(logio.VOLTAGE_SIGNALS):
        # the sum-voltage variants all end in the four voltages
        np.testing.assert_allclose(log["Vf"] + log["Vb"], log["Vs"], atol=1e-12)
        np.testing.assert_allclose(log["Vb"] - log["Vf"], log["Vd"], atol=1e-12)
    assert math.isclose(log.dt, 0.002, rel_tol=1e-9)
