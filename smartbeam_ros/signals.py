"""What a control engineer reads off a run, derived from its arrays (no ROS import).

- Deflection w(x, t) = sum_i phi_i(x) q_i(t) at chosen points, from the plant's
  own model (the modal coordinates q are in its mass-normalised or classical
  shapes, whatever the stored plant parameters say). Default points: the patch
  centres and mid-span.
- Power spectral densities (``scipy.signal.welch``, Hann window, segments of
  about 1 s, one-sided density). Real-time recordings are on log time, which
  is not uniform: they are first interpolated onto a uniform grid at the
  run's sample rate.
- Frequency responses from the disturbance h to the deflection at x: the
  open loop of the continuous model (``BeamModel.frf_load_deflection``) and
  the sampled closed loop of each controller's linear part
  (``controllers.linear_loop``, the loop the stability guard checks),
  H(e^{j w T}) = C (e^{j w T} I - A)^-1 B, up to the Nyquist frequency.
"""
from __future__ import annotations

import numpy as np

# Welch segments of about this long: 1 Hz resolution, several averages in a 3 s run.
PSD_SEGMENT_S = 1.0


def default_points(model) -> list[float]:
    """The patch centres and mid-span (m), sorted, each once."""
    centres = [0.5 * (p.x1 + p.x2) for p in model.patches]
    return sorted({round(x, 12) for x in centres + [0.5 * model.length]})


def check_points(points, length: float) -> list[float]:
    """``points`` as floats, each in [0, length]; ValueError naming the first one that is not."""
    out = []
    for x in points:
        x = float(x)
        if not (np.isfinite(x) and 0.0 <= x <= length):
            raise ValueError(f'deflection point x = {x!r} m is invalid; allowed: 0 .. {length:g} m')
        out.append(x)
    return out


def deflection(model, q, points) -> np.ndarray:
    """w(x_j, t_k) = sum_i phi_i(x_j) q_i(t_k) in m, shape (K, len(points)); q is (K, N)
    in the model's own modal coordinates."""
    q = np.asarray(q, dtype=float)
    q = q.reshape(len(q), -1)
    if q.shape[1] != model.n_modes:
        raise ValueError(f'{q.shape[1]} modal coordinates, the plant model has {model.n_modes} modes')
    return q @ model.mode_shape(points)


def uniform(t, y, rate: float | None = None) -> tuple[np.ndarray, np.ndarray, float]:
    """(t_u, y_u, fs): ``y`` (K, n) on a uniform grid. Sample-indexed runs already are;
    log-time runs are interpolated linearly at ``rate`` (or 1 / the median step)."""
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float).reshape(len(t), -1)
    if len(t) < 2:
        return t, y, float(rate or 1.0)
    dt = np.diff(t)
    step = 1.0 / rate if rate else float(np.median(dt))
    if np.allclose(dt, step, rtol=1e-6, atol=1e-9):
        return t, y, 1.0 / step
    grid = t[0] + step * np.arange(int(np.floor((t[-1] - t[0]) / step)) + 1)
    out = np.column_stack([np.interp(grid, t, y[:, j]) for j in range(y.shape[1])])
    return grid, out, 1.0 / step


def psd(t, y, rate: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(f in Hz, one-sided PSD (F, n) in unit^2/Hz) of every column of ``y``: Welch, Hann
    window, segments of about PSD_SEGMENT_S (the whole record when shorter), half overlap,
    mean removed."""
    from scipy.signal import welch
    _, yu, fs = uniform(t, y, rate)
    nperseg = int(min(len(yu), max(16, round(PSD_SEGMENT_S * fs))))
    f, P = welch(yu, fs=fs, window='hann', nperseg=nperseg, detrend='constant',
                 scaling='density', axis=0)
    return f, P


def response_grid(model, f_max: float, points: int = 3000) -> np.ndarray:
    """Frequencies (Hz) from a tenth of the first mode to ``f_max``, log spaced, with every
    resonance inside included exactly (lightly damped peaks are narrower than any grid)."""
    f_n = model.frequencies_hz
    f_min = max(f_n[0] / 10.0, 1e-3)
    grid = np.geomspace(f_min, f_max, points)
    return np.unique(np.concatenate([grid, f_n[(f_n >= f_min) & (f_n <= f_max)]]))


def open_loop_response(model, x: float, f_hz) -> np.ndarray:
    """W/H(x, j 2 pi f) of the continuous model, open loop (m/N), complex."""
    return model.frf_load_deflection(x, 2.0 * np.pi * np.asarray(f_hz, dtype=float))


def closed_loop_response(plant, ctrl_model, params, rate: float, x: float, f_hz):
    """H(e^{j 2 pi f T}) from h(k) to w(x, k) of the sampled closed loop with the linear part of
    the configured law (None for off), and the loop (controllers.SampledLoop)."""
    from .controllers import linear_loop
    loop = linear_loop(plant, ctrl_model, params, 1.0 / rate)
    if loop is None:
        return None, None
    C = loop.deflection_output(plant.mode_shape(x)[:, 0])
    return loop.frequency_response(C, f_hz), loop
