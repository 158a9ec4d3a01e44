"""MATLAB v7.3 (HDF5) .mat files, written here by h5py the way MATLAB lays them out."""

import h5py
import numpy as np
import pytest
import scipy.io

from hw import logio, mat73
from hw.errors import LogFormatError

HEADER = (b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: Mon Oct 19 10:00:00 2020 "
          b"HDF5 schema 1.00 .")


def _numeric(parent, name, arr, cls="double"):
    # MATLAB writes column-major: the HDF5 dataset is the MATLAB matrix transposed
    ds = parent.create_dataset(name, data=np.atleast_2d(arr).T)
    ds.attrs["MATLAB_class"] = np.bytes_(cls)
    return ds


def _fields_attr(grp, names):
    dt = h5py.vlen_dtype(np.dtype("S1"))
    grp.attrs.create("MATLAB_fields", [np.array(list(n), dtype="S1") for n in names], dtype=dt)


def write_v73(path, build):
    """An HDF5 file behind MATLAB's 512-byte text header; ``build(f)`` adds variables."""
    with h5py.File(path, "w", userblock_size=512) as f:
        build(f)
    with open(path, "r+b") as fh:
        fh.write(HEADER.ljust(116, b" ") + b"\x00" * 8 + b"\x00\x02IM")


@pytest.fixture
def rows(rng):
    n = 500
    t = np.arange(n) * 0.002
    m = np.vstack([t] + [rng.normal(size=n) * 0.1 for _ in range(9)])
    m[8] -= 0.5  # elevation near its resting value
    return m


def test_to_file_matrix_reads_like_the_v5_file(tmp_path, rows):
    write_v73(tmp_path / "v73.mat", lambda f: _numeric(f, "data", rows))
    scipy.io.savemat(tmp_path / "v5.mat", {"data": rows})
    assert mat73.is_hdf5(tmp_path / "v73.mat") and not mat73.is_hdf5(tmp_path / "v5.mat")
    raw = mat73.loadmat(tmp_path / "v73.mat")
    assert raw["data"].shape == (10, 500)  # MATLAB's orientation, not HDF5's
    a = logio.read_log(tmp_path / "v73.mat", "ksteinsland_part1")
    b = logio.read_log(tmp_path / "v5.mat", "ksteinsland_part1")
    assert sorted(a.signals) == sorted(b.signals)
    for k in a.signals:
        np.testing.assert_array_equal(a[k], b[k])  # the same doubles, bit for bit
    np.testing.assert_array_equal(a.t, rows[0])


def test_to_workspace_struct_with_a_signals_array(tmp_path, rng):
    n = 300
    t = np.arange(n) * 0.002
    v1, v2 = 0.1 * rng.normal(size=(n, 2)), 0.1 * rng.normal(size=(n, 3))

    def build(f):
        run = f.create_group("run")
        run.attrs["MATLAB_class"] = np.bytes_("struct")
        _fields_attr(run, ["time", "signals", "blockName"])
        _numeric(run, "time", t[:, None])
        name = run.create_dataset("blockName", data=np.frombuffer(b"h\0e\0l\0i\0", "<u2")[:, None])
        name.attrs["MATLAB_class"] = np.bytes_("char")
        refs = f.create_group("#refs#")
        sig = run.create_group("signals")
        sig.attrs["MATLAB_class"] = np.bytes_("struct")
        rr = [_numeric(refs, f"v{i}", v).ref for i, v in enumerate((v1, v2))]
        sig.create_dataset("values", data=np.array(rr, dtype=h5py.ref_dtype)[:, None])

    write_v73(tmp_path / "ws.mat", build)
    raw = mat73.loadmat(tmp_path / "ws.mat")
    assert list(raw) == ["run"] and raw["run"].dtype.names == ("time", "signals", "blockName")
    assert raw["run"][0, 0]["blockName"][0] == "heli"
    assert raw["run"][0, 0]["signals"].shape == (1, 2)
    lay = tmp_path / "ws.toml"
    lay.write_text('name = "ws"\nformat = "struct"\nvariable = "run"\n'
                   '[signals]\nt = 0\np = 0\ne = 2\nVf = 4\n')
    log = logio.read_log(tmp_path / "ws.mat", lay)
    np.testing.assert_array_equal(log.t, t)
    np.testing.assert_array_equal(log["p"], v1[:, 0])
    np.testing.assert_array_equal(log["e"], v2[:, 0])
    np.testing.assert_array_equal(log["Vf"], v2[:, 2])


def test_classes_logical_empty_complex_cell_and_int(tmp_path):
    def build(f):
        ds = _numeric(f, "flags", np.array([[1, 0, 1]], dtype=np.uint8), "logical")
        assert ds.shape == (3, 1)
        e = f.create_dataset("nothing", data=np.array([0, 0], dtype=np.uint64))
        e.attrs["MATLAB_class"] = np.bytes_("double")
        e.attrs["MATLAB_empty"] = np.uint8(1)
        z = np.zeros((2, 1), dtype=[("real", "<f8"), ("imag", "<f8")])
        z["real"], z["imag"] = [[1.0], [2.0]], [[-1.0], [0.5]]
        c = f.create_dataset("z", data=z)
        c.attrs["MATLAB_class"] = np.bytes_("double")
        refs = f.create_group("#refs#")
        r = [_numeric(refs, "a", np.array([[7.0]])).ref,
             _numeric(refs, "b", np.arange(3, dtype=np.int32)[None, :], "int32").ref]
        cell = f.create_dataset("cells", data=np.array(r, dtype=h5py.ref_dtype)[:, None])
        cell.attrs["MATLAB_class"] = np.bytes_("cell")

    write_v73(tmp_path / "c.mat", build)
    raw = mat73.loadmat(tmp_path / "c.mat")
    np.testing.assert_array_equal(raw["flags"], [[True, False, True]])
    assert raw["nothing"].shape == (0, 0)
    np.testing.assert_array_equal(raw["z"], [[1 - 1j, 2 + 0.5j]])
    assert raw["cells"].shape == (1, 2)
    assert raw["cells"][0, 0][0, 0] == 7.0
    assert raw["cells"][0, 1].dtype == np.int32
    np.testing.assert_array_equal(raw["cells"][0, 1], [[0, 1, 2]])


def test_an_hdf5_file_matlab_did_not_write(tmp_path):
    with h5py.File(tmp_path / "plain.mat", "w") as f:
        f.create_dataset("data", data=np.zeros((4, 10)))
    with pytest.raises(LogFormatError, match=r"plain.mat: variable 'data' has no MATLAB_class"):
        logio.read_log(tmp_path / "plain.mat", "ksteinsland_part1")
    (tmp_path / "trunc.mat").write_bytes(b"\0" * 512 + mat73.HDF5_SIGNATURE + b"\0" * 20)
    with pytest.raises(LogFormatError, match=r"trunc.mat: cannot read as a MATLAB v7.3"):
        logio.read_log(tmp_path / "trunc.mat", "ksteinsland_part1")
