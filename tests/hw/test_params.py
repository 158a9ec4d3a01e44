"""RigParams: the report's Table 1 numbers, presets, TOML and validation."""

import math

import numpy as np
import pytest

from hw import params
from hw.errors import ConfigError


def test_table1_constants(report):
    # Table 1 prints four decimals of values computed from its own rounded entries
    assert report.K1 == pytest.approx(0.5640, abs=2e-4)
    assert report.K2 == pytest.approx(0.0908, abs=2e-4)
    assert report.K3 == pytest.approx(0.6117, abs=2e-4)
    # eq. (7a): Table 1 lists 7.028 V, from Kf rounded to 0.1421 N/V
    assert report.Vs0 == pytest.approx(7.028, abs=2e-3)


def test_point_mass_inertias_reproduce_table1(report):
    j_p, j_e, j_l = params.point_mass_inertias(report.l_c, report.l_h, report.l_p,
                                               report.m_p, report.m_c)
    # Table 1 gives J to 4 decimals
    np.testing.assert_allclose([j_p, j_e, j_l], [0.0441, 1.0335, 1.0776], atol=1e-4)


def test_kf_from_hover_inverts_vs0(report):
    # eq. (7b) is the inverse of eq. (7a): exact up to rounding
    kf = params.kf_from_hover(report.Vs0, l_c=report.l_c, l_h=report.l_h, m_p=report.m_p,
                              m_c=report.m_c)
    assert kf == pytest.approx(report.Kf, rel=1e-12)
    # the report's own numbers: Vs0 = 7.028 V gives Kf = 0.1421 N/V (Table 1, 4 digits)
    assert params.kf_from_hover(7.028, l_c=0.46, l_h=0.66, m_p=0.72, m_c=1.92) == \
        pytest.approx(0.1421, abs=1e-4)


@pytest.mark.parametrize("name, l_c, m_p, vs0", [("heli_3_10", 0.46, 0.72, 8.0),
                                                 ("heli_1_2", 0.40, 0.65, 6.0)])
def test_rig_presets(name, l_c, m_p, vs0):
    p = params.preset(name)
    assert (p.l_c, p.m_p, p.l_h, p.l_p, p.m_c) == (l_c, m_p, 0.66, 0.175, 1.92)
    assert p.Vs0 == pytest.approx(vs0, rel=1e-12)  # Kf chosen by eq. (7b) for this hover Vs
    assert p.J_p == pytest.approx(2 * m_p * 0.175**2, rel=1e-12)


def test_toml_round_trip(tmp_path, report):
    p = report.with_(d_p=0.01, tau_m=0.12, k_pitch=0.03, c_e=0.02, name="roundtrip")
    f = tmp_path / "p.toml"
    params.save(p, f, extra={"provenance": {"tool": "test", "n_logs": 2}})
    q = params.load(f)
    assert q == p
    text = f.read_text()
    for key in params.TOML_KEYS:
        assert f"\n{key} = " in text


def test_resolve_preset_or_file(tmp_path, report):
    assert params.resolve("report_2019") == report
    f = tmp_path / "x.toml"
    params.save(report, f)
    assert params.resolve(str(f)) == report


@pytest.mark.parametrize("field, value, match", [
    ("m_p", -0.1, r"m_p must be > 0"),
    ("J_e", float("nan"), r"J_e must be finite"),
    ("d_e", -1.0, r"d_e must be >= 0"),
    ("e_offset", 2.0, r"e_offset must lie in"),
    ("v_min", 6.0, r"v_min must be < v_max"),
])
def test_invalid_values_name_the_field(report, field, value, match):
    with pytest.raises(ConfigError, match=match):
        report.with_(**{field: value})


def test_bad_files(tmp_path, report):
    f = tmp_path / "bad.toml"
    f.write_text("Kf = 0.1\nbogus = 3\n")
    with pytest.raises(ConfigError, match=r"bad.toml: unknown parameter key 'bogus'"):
        params.load(f)
    f.write_text("Kf = 0.1\n")
    with pytest.raises(ConfigError, match=r"missing parameter key"):
        params.load(f)
    f.write_text("Kf = [\n")
    with pytest.raises(ConfigError, match=r"not valid TOML"):
        params.load(f)
    f.write_text(params.to_toml(report).replace("J_p = 0.0441", "J_p = -0.0441"))
    with pytest.raises(ConfigError, match=r"bad.toml: RigParams.J_p must be > 0"):
        params.load(f)
    with pytest.raises(ConfigError, match=r"not found"):
        params.load(tmp_path / "none.toml")
    with pytest.raises(ConfigError, match="unknown rig preset"):
        params.preset("heli_99")


def test_hover_vs_follows_cos_of_true_elevation(report):
    # eq. (2b) at rest: Vs = Vs0 cos(e_true), e_true = e_enc + e_offset
    assert report.hover_vs(-report.e_offset) == pytest.approx(report.Vs0)
    assert report.hover_vs(0.0) == pytest.approx(report.Vs0 * math.cos(report.e_offset))


def test_hover_vs_solves_the_thrust_curve(report):
    # eq. (2b) at rest with F(V) = Kf V + Kf2 V|V| and a restoring torque k_elev sin(e)
    p = report.with_(Kf2=0.01, k_elev=0.2, e_offset=0.1)
    e_enc, pitch = np.array([-0.3, 0.0, 0.4]), np.array([0.0, 0.2, -0.1])
    vs = p.hover_vs(e_enc, pitch)
    v = vs / 2
    e = e_enc + p.e_offset
    torque = (p.gravity_torque * np.cos(e) + 2 * (p.Kf * v + p.Kf2 * v * v) * p.l_h
              * np.cos(pitch) - p.k_elev * np.sin(e))
    np.testing.assert_allclose(torque, 0.0, atol=1e-12)
    assert report.with_(Kf2=1e-12).Vs0 == pytest.approx(report.Vs0, rel=1e-9)
