"""Log <-> pandas.DataFrame."""

import numpy as np
import pandas as pd
import pytest

from hw.errors import LogFormatError
from hw.log import Log


def test_round_trip_keeps_everything(rng):
    t = np.arange(100) * 0.002
    log = Log(t, {"p": rng.normal(size=100), "Vs": 7 + rng.normal(size=100)},
              {"Vs": "V"}, {"source": "x.mat", "rig": "heli_3_10"})
    df = log.to_pandas()
    assert list(df.columns) == ["p", "Vs"] and df.index.name == "t"
    assert df.attrs["units"] == {"Vs": "V", "p": "rad"}
    back = Log.from_pandas(df)
    np.testing.assert_array_equal(back.t, log.t)  # the same doubles, copied
    for k in log.signals:
        np.testing.assert_array_equal(back[k], log[k])
    assert back.units == log.units and back.meta == log.meta
    df.iloc[0, 0] = 99.0  # the frame owns its data
    assert log["p"][0] != 99.0


def test_from_a_plain_frame_with_a_time_column():
    df = pd.DataFrame({"t": [0.0, 0.002, 0.004], "e": [0.1, 0.2, 0.3], "Vd": [1, 2, 3]})
    log = Log.from_pandas(df)
    assert log.n == 3 and log.units == {"e": "rad", "Vd": "V"}
    np.testing.assert_allclose(log.dt, 0.002)  # median of two equal steps, rounding


def test_a_text_column_is_named():
    df = pd.DataFrame({"t": [0.0, 1.0], "note": ["a", "b"]})
    with pytest.raises(LogFormatError, match=r"column 'note' is not numeric"):
        Log.from_pandas(df)
