"""heli-estimate's figures: PSD with the white-noise level, Kalman against the encoders."""

import re

import matplotlib
import numpy as np
from matplotlib.figure import Figure

from estimation import noise, plots
from estimation.convert import Y_LOG_NAMES
from estimation.offline import STATE_NAMES


def _labelled(fig) -> None:
    assert isinstance(fig, Figure)
    for ax in fig.axes:
        assert re.search(r"\[.+\]", ax.get_ylabel()) and ax.get_legend() is not None
    assert re.search(r"\[.+\]", fig.axes[-1].get_xlabel())


def test_psd_of_white_noise_sits_on_its_level(rng):
    backend = matplotlib.get_backend()
    n, rate = 20000, 500.0
    sd = np.array([0.07, 0.09, 0.012, 0.07, 0.14])
    y = rng.standard_normal((n, 5)) * sd
    rep = noise.noise_report(np.arange(n) / rate, y, Y_LOG_NAMES)
    fig = plots.psd(rep, "white")
    assert matplotlib.get_backend() == backend
    _labelled(fig)
    assert fig.axes[0].get_ylabel() == "PSD [(rad/s)^2/Hz]"
    assert fig.axes[3].get_ylabel() == "PSD [rad^2/Hz]"
    for i, ax in enumerate(fig.axes):
        level = ax.get_lines()[1].get_ydata()[0]
        # one-sided density of white noise is 2 sigma^2 / rate; Welch's average of many
        # segments scatters by a few % around it (the median of chi^2-like bins is ~3 % low)
        np.testing.assert_allclose(np.median(rep.psd[i][1:-1]), level, rtol=0.1)
        np.testing.assert_allclose(level, 2 * sd[i] ** 2 / rate, rtol=0.05)  # sample variance


def test_filter_figure_has_units(rng):
    t = np.arange(100) * 0.002
    x = rng.standard_normal((100, 6))
    fig = plots.filter_run(t, x, x + 0.1, x - 0.1, STATE_NAMES, title="run")
    _labelled(fig)
    assert [ax.get_ylabel() for ax in fig.axes] == ["p [rad]", "p_dot [rad/s]", "e [rad]",
                                                    "e_dot [rad/s]"]
    assert [t.get_text() for t in fig.axes[0].get_legend().get_texts()] == [
        "encoders", "raw IMU", "Kalman"]
