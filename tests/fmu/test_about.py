"""The FMU says what it is: license, version, author, a documentation page, parameter ranges."""

import tomllib
import xml.etree.ElementTree as ET
import zipfile

import pytest
from fmpy.validation import validate_fmu

from hw import model
from hw.fmu import layout
from hw.params import FIELD_INFO, preset
from tests.conftest import REPO


@pytest.fixture(scope="module")
def md(heli_fmu):
    with zipfile.ZipFile(heli_fmu) as z:
        return ET.fromstring(z.read("modelDescription.xml")), z.namelist(), \
            z.read("documentation/index.html").decode()


def test_license_version_author_match_the_project(md):
    root, _, _ = md
    proj = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    assert root.get("version") == proj["version"]
    assert root.get("author") == proj["authors"][0]["name"]
    assert root.get("license").startswith(proj["license"]["text"])
    assert proj["authors"][0]["name"] in root.get("copyright")
    assert "MIT License" in (REPO / "LICENSE").read_text()
    assert proj["authors"][0]["name"] in (REPO / "LICENSE").read_text()


def test_documentation_page_lists_every_interface_variable(md):
    _, names, page = md
    assert "documentation/index.html" in names
    rig = preset("report_2019")  # what heli_fmu is exported from
    for v in layout.variables(model.theta_of(rig), model.rest_state(rig)):
        if v.causality != "local":
            assert f"<td>{v.name}</td><td>{v.vr}</td>" in page
    assert "MIT" in page


def test_parameters_carry_their_range(md, heli_fmu):
    root, _, _ = md
    seen = 0
    for sv in root.iter("ScalarVariable"):
        if sv.get("causality") != "parameter" or sv.get("name") == "h_max":
            continue
        real = sv.find("Real")
        rule = FIELD_INFO[sv.get("name")][2]
        lo, hi = layout.RULE_RANGE[rule]
        assert (real.get("min") is None) == (lo is None) and (real.get("max") is None) == (
            hi is None), sv.get("name")
        start = float(real.get("start"))
        if lo is not None:
            assert float(real.get("min")) <= start
        if hi is not None:
            assert start <= float(real.get("max"))
        seen += 1
    # every model parameter, but tau_m: a constant in an FMU exported without the lag
    assert seen == len(model.THETA_FIELDS) - 1
    assert root.find(".//ScalarVariable[@name='Kf']/Real").get("min") is not None
    # fmpy's own check of the description (ranges, starts within them) finds nothing
    assert validate_fmu(str(heli_fmu)) == []
