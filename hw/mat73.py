"""MATLAB v7.3 ``.mat`` files (HDF5), the default of ``save`` in newer MATLAB releases.

A v7.3 file is an HDF5 file behind a 512-byte text header. Each variable is
a dataset or group carrying a ``MATLAB_class`` attribute (``double``,
``single``, ``int*``, ``uint*``, ``logical``, ``char``, ``struct``,
``cell``); MATLAB writes arrays column-major, so HDF5 holds every matrix
transposed (a 11 x N MATLAB matrix is an (N, 11) dataset). Structure arrays
and cells hold object references into the ``#refs#`` group.

:func:`loadmat` returns the variables in the form ``scipy.io.loadmat(path,
squeeze_me=False, struct_as_record=True)`` gives for older files: numeric
arrays at least 2-D in MATLAB's orientation, a structure as a structured
array of shape (rows, cols) with object fields, a cell as an object array,
text as a 1-element string array. So :mod:`hw.logio` reads both the same way.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from hw.errors import LogFormatError

#: The HDF5 signature, found at offset 0, 512, 1024... (MATLAB puts it at 512).
HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"
NUMERIC = {"double": np.float64, "single": np.float32, "int8": np.int8, "uint8": np.uint8,
           "int16": np.int16, "uint16": np.uint16, "int32": np.int32, "uint32": np.uint32,
           "int64": np.int64, "uint64": np.uint64}


def is_hdf5(path: str | os.PathLike) -> bool:
    """True when the file carries the HDF5 signature at offset 0 or 512 (a v7.3 .mat)."""
    try:
        with open(path, "rb") as f:
            head = f.read(520)
    except OSError:
        return False
    return head[:8] == HDF5_SIGNATURE or head[512:520] == HDF5_SIGNATURE


def _class(obj) -> str:
    c = obj.attrs.get("MATLAB_class")
    if c is None:
        return ""
    return c.decode() if isinstance(c, bytes) else str(c)


def _value(f, obj, where: str):
    """One MATLAB value (dataset or group) in scipy.io.loadmat's form."""
    import h5py

    cls = _class(obj)
    if isinstance(obj, h5py.Group):
        if cls not in ("struct", ""):
            raise LogFormatError(f"{where}: unsupported MATLAB class {cls!r} (a group)")
        return _struct(f, obj, where)
    if obj.attrs.get("MATLAB_empty", 0):
        # an empty array stores its MATLAB dimensions as the data
        dims = tuple(int(d) for d in np.asarray(obj[()]).reshape(-1)) or (0, 0)
        return np.zeros(dims, dtype=NUMERIC.get(cls, np.float64))
    data = obj[()]
    if cls == "cell" or (data.dtype.kind == "O" and cls == ""):
        refs = np.asarray(data).T
        out = np.empty(refs.shape, dtype=object)
        for idx in np.ndindex(refs.shape):
            out[idx] = _value(f, f[refs[idx]], f"{where}{{{idx}}}")
        return out
    arr = np.asarray(data)
    if arr.dtype.names and {"real", "imag"} <= set(arr.dtype.names):
        arr = arr["real"] + 1j * arr["imag"]
    arr = arr.T  # HDF5 holds MATLAB's column-major array transposed
    if cls == "char":
        text = "".join(chr(c) for c in arr.reshape(-1, order="F"))
        return np.array([text])
    if cls == "logical":
        return np.atleast_2d(arr.astype(bool))
    if cls in NUMERIC or cls == "":
        if arr.dtype.kind not in "fiucb":
            raise LogFormatError(f"{where}: unsupported data type {arr.dtype} "
                                 f"(MATLAB class {cls or 'none'})")
        return np.atleast_2d(arr)
    raise LogFormatError(f"{where}: unsupported MATLAB class {cls!r}")


def _struct(f, grp, where: str) -> np.ndarray:
    """A structure (array) as a structured ndarray of object fields, shape (rows, cols)."""
    import h5py

    names = [k for k in grp.keys() if not k.startswith("#")]
    # MATLAB keeps the field order in an attribute; fall back to the group's order
    order = grp.attrs.get("MATLAB_fields")
    if order is not None:
        want = ["".join(c.decode() if isinstance(c, bytes) else str(c) for c in np.ravel(n))
                for n in order]
        names = [n for n in want if n in grp] + [n for n in names if n not in want]
    # a structure array: every field is a dataset of references of the array's shape
    first = grp[names[0]] if names else None
    is_array = (isinstance(first, h5py.Dataset) and first.dtype.kind == "O"
                and _class(first) == "")
    shape = np.asarray(first[()]).T.shape if is_array else (1, 1)
    out = np.empty(shape, dtype=[(n, object) for n in names])
    for n in names:
        if is_array:
            refs = np.asarray(grp[n][()]).T
            for idx in np.ndindex(shape):
                out[idx][n] = _value(f, f[refs[idx]], f"{where}({idx}).{n}")
        else:
            out[0, 0][n] = _value(f, grp[n], f"{where}.{n}")
    return out


def loadmat(path: str | os.PathLike) -> dict:
    """Every variable of a v7.3 ``.mat`` file, in scipy.io.loadmat's form (module doc).

    Raises LogFormatError when the file is not HDF5 or holds something MATLAB did not write.
    """
    import h5py

    path = Path(path)
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise LogFormatError(f"{path}: cannot read as a MATLAB v7.3 (HDF5) .mat file "
                             f"({exc})") from None
    with f:
        out: dict = {}
        for name, obj in f.items():
            if name.startswith("#"):  # #refs#, #subsystem#: MATLAB's own bookkeeping
                continue
            if not _class(obj):
                raise LogFormatError(f"{path}: variable {name!r} has no MATLAB_class "
                                     f"attribute: an HDF5 file, but not one MATLAB saved")
            out[name] = _value(f, obj, f"{path}: variable {name!r}")
        return out
