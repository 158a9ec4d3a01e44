"""Figures of ``heli-estimate``: the noise PSD and the Kalman filter against the encoders.

Both return a :class:`matplotlib.figure.Figure` built without pyplot, so they
never switch the caller's backend; save with :func:`hw.files.save_figure`.
"""

from __future__ import annotations

import numpy as np

#: Unit of each IMU signal of :data:`estimation.convert.Y_LOG_NAMES` and of each state.
UNITS = {"p_dot_gyro": "rad/s", "e_dot_gyro": "rad/s", "lambda_dot_gyro": "rad/s",
         "p_acc": "rad", "e_acc": "rad", "p": "rad", "p_dot": "rad/s", "e": "rad",
         "e_dot": "rad/s", "lambda": "rad", "lambda_dot": "rad/s"}


def psd(rep, title: str = ""):
    """Welch PSD of each signal of a :class:`estimation.noise.NoiseReport`, with the level
    of white noise of the same variance (one-sided: 2 R_ii / rate)."""
    from matplotlib.figure import Figure

    k = len(rep.names)
    fig = Figure(figsize=(8, 2.2 * k))
    axes = fig.subplots(k, 1, sharex=True, squeeze=False)[:, 0]
    for i, (ax, nm) in enumerate(zip(axes, rep.names, strict=True)):
        u = UNITS.get(nm, "")
        ax.semilogy(rep.freqs, rep.psd[i], lw=0.8, label=f"{nm} (Welch)")
        ax.axhline(2.0 * rep.R[i, i] / rep.rate_hz, color="tab:red", ls="--", lw=0.8,
                   label="white noise, same variance")
        ax.set_ylabel(f"PSD [({u})^2/Hz]" if "/" in u else f"PSD [{u}^2/Hz]")
        ax.grid(alpha=0.3, which="both")
        ax.legend(loc="upper right", fontsize=7)
    axes[-1].set_xlabel("frequency [Hz]")
    axes[0].set_title(title or "Welch PSD", fontsize=9)
    fig.tight_layout()
    return fig


def filter_run(t: np.ndarray, truth: np.ndarray, raw: np.ndarray, est: np.ndarray,
               names: tuple[str, ...], states=(0, 1, 2, 3), title: str = ""):
    """The encoders, the raw IMU and the Kalman estimate of each state in ``states``.

    t (N,) s; truth, raw, est (N, n) in the units of :data:`UNITS`.
    """
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8, 2.2 * len(states)))
    axes = fig.subplots(len(states), 1, sharex=True, squeeze=False)[:, 0]
    for ax, i in zip(axes, states, strict=True):
        ax.plot(t, truth[:, i], "k", lw=0.8, label="encoders")
        ax.plot(t, raw[:, i], color="0.7", lw=0.5, label="raw IMU")
        ax.plot(t, est[:, i], "C0", lw=0.9, label="Kalman")
        ax.set_ylabel(f"{names[i]} [{UNITS.get(names[i], '')}]")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=7)
    axes[-1].set_xlabel("t [s]")
    if title:
        axes[0].set_title(title, fontsize=9)
    fig.tight_layout()
    return fig
