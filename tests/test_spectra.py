"""Loading measured spectra: preprocessing and clear errors on bad input."""

import numpy as np
import pytest

from temporl_jax.physics import pulse as P
from temporl_jax.physics.spectra import SpectrumError, default_spectrum, load_spectrum, preprocess


def _write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.fixture
def good_gain(tmp_path):
    wl = np.arange(1020, 1045, 0.5)
    g = np.exp(-0.5 * ((wl - 1031) / 4) ** 2)
    body = "\n".join(f" {w:.2f}  {v:.4E}" for w, v in zip(wl, g))
    return _write(tmp_path, "gain.txt", '" header 1\n" header 2\n' + body + "\n")


@pytest.fixture
def good_spectrum(tmp_path):
    wl = np.arange(1026, 1036, 0.05)
    s = 1000 * np.exp(-0.5 * ((wl - 1030.75) / 0.6) ** 2) - 5
    return _write(tmp_path, "spec.csv", "\n".join(f"{w:.2f},{v:.1f}" for w, v in zip(wl, s)) + "\n")


def test_synthetic_files_load(good_spectrum, good_gain):
    s = load_spectrum(good_spectrum, good_gain)
    # the interpolating spline may undershoot zero slightly (as the reference's does)
    assert s.n == 5000 and np.all(np.asarray(s.field) >= -1e-3)
    assert 289.95 <= s.f0_thz <= 291.91
    m = P.build_pulse_model(s)
    assert 0.5 < float(m.tl_fwhm_ps) < 5


def test_correct_mode_evaluates_gain_on_spectrum_grid(measured_paths):
    par = load_spectrum(*measured_paths, parity=True)
    cor = load_spectrum(*measured_paths, parity=False)
    assert not cor.parity
    assert np.all(np.isfinite(np.asarray(cor.gain_field)))
    # same physics to within the grid mismatch the parity mode carries
    d = np.max(np.abs(np.asarray(cor.amplitude) - np.asarray(par.amplitude)))
    assert 0 < d < 0.2


@pytest.mark.parametrize(
    "text, msg",
    [
        ("1030.0,5\n1030.1\n", r"spec.csv:2: expected 2 columns"),
        ("1030.0,5\n1030.1,abc\n", r"spec.csv:2: column 2 \(intensity\) is not a number: 'abc'"),
        ("wavelength,intensity\n1030.1,3\n", r"spec.csv:1: column 1 \(wavelength nm\) is not a number"),
        ("1030.0,nan\n", r"spec.csv:1: non-finite value"),
        ("", r"no data rows"),
    ],
)
def test_malformed_spectrum_file(tmp_path, good_gain, text, msg):
    p = _write(tmp_path, "spec.csv", text)
    with pytest.raises(SpectrumError, match=msg):
        load_spectrum(p, good_gain)


def test_all_zero_or_negative_intensity(tmp_path, good_gain):
    wl = np.arange(1026, 1036, 0.05)
    p = _write(tmp_path, "spec.csv", "\n".join(f"{w:.2f},-3" for w in wl))
    with pytest.raises(SpectrumError, match="zero or negative everywhere"):
        load_spectrum(p, good_gain)


def test_window_outside_data(tmp_path, good_gain):
    wl = np.arange(800, 810, 0.05)  # ~ 370 THz: nothing inside 289.95-291.91 THz
    p = _write(tmp_path, "spec.csv", "\n".join(f"{w:.2f},{100 * np.exp(-((w - 805) ** 2)):.3f}" for w in wl))
    with pytest.raises(SpectrumError, match=r"only 0 samples inside the window 289.9500-291.9100 THz"):
        load_spectrum(p, good_gain)


def test_too_few_samples(tmp_path, good_gain):
    p = _write(tmp_path, "spec.csv", "1030.0,1\n1030.5,2\n1031.0,1\n")
    with pytest.raises(SpectrumError, match="need at least 8"):
        load_spectrum(p, good_gain)


def test_missing_files_and_gain_errors(tmp_path, good_spectrum):
    with pytest.raises(SpectrumError, match="does not exist"):
        load_spectrum(tmp_path / "nope.csv", tmp_path / "nope.txt")
    bad_gain = _write(tmp_path, "gain.txt", "h1\nh2\n1030.0  x\n")
    with pytest.raises(SpectrumError, match=r"gain.txt:3: column 2 \(intensity\) is not a number"):
        load_spectrum(good_spectrum, bad_gain)
    far_gain = _write(tmp_path, "gain2.txt", "h1\nh2\n" + "\n".join(f"{w}  1.0" for w in range(600, 700)))
    with pytest.raises(SpectrumError, match=r"gain2.txt: the gain covers 600.00-699.00 nm"):
        load_spectrum(good_spectrum, far_gain)


def test_duplicate_wavelengths(tmp_path, good_gain):
    """The error names the file, both lines and the value (#14: it named none)."""
    wl = list(np.arange(1026, 1036, 0.05)) + [1030.0]
    p = _write(tmp_path, "spec.csv", "\n".join(f"{w:.2f},{np.exp(-((w - 1030.7) ** 2)):.4f}" for w in wl))
    with pytest.raises(SpectrumError, match=r"spec.csv:201: wavelength 1030.00 nm given twice \(first on line 81\)"):
        load_spectrum(p, good_gain)
    gain = good_gain.read_text().splitlines()
    dup = _write(tmp_path, "gain_dup.txt", "\n".join(gain + [gain[5]]) + "\n")
    with pytest.raises(SpectrumError, match=r"gain_dup.txt:\d+: wavelength 1021.50 nm given twice \(first on line 6\)"):
        load_spectrum(good_spectrum_path(tmp_path), dup)
    arrays = np.asarray([[1030.0, 1.0], [1031.0, 2.0], [1030.0, 3.0]])
    with pytest.raises(SpectrumError, match="1030 nm is given twice"):
        preprocess(arrays, arrays)


def good_spectrum_path(tmp_path):
    wl = np.arange(1026, 1036, 0.05)
    s = 1000 * np.exp(-0.5 * ((wl - 1030.75) / 0.6) ** 2)
    return _write(tmp_path, "spec_ok.csv", "\n".join(f"{w:.2f},{v:.1f}" for w, v in zip(wl, s)) + "\n")


@pytest.mark.parametrize("parity", [True, False])
@pytest.mark.parametrize("keep", ["below 1030 nm", "above 1030 nm"])
def test_gain_covering_part_of_the_spectrum_is_refused(tmp_path, good_spectrum, parity, keep):
    """#14.1: a gain file that stops inside the spectrum used to load (parity:
    stretched over the whole grid, TL FWHM 0.764 ps instead of 1.418 on the
    measured files; correct mode: extrapolated). Both ranges are named."""
    wl = np.arange(1020, 1045, 0.5)
    wl = wl[wl < 1030] if keep == "below 1030 nm" else wl[wl > 1030]
    g = np.exp(-0.5 * ((wl - 1031) / 4) ** 2)
    p = _write(tmp_path, "part.txt", "h1\nh2\n" + "\n".join(f"{w:.2f}  {v:.4E}" for w, v in zip(wl, g)) + "\n")
    lo, hi = (1020.0, 1029.5) if keep == "below 1030 nm" else (1030.5, 1044.5)
    with pytest.raises(SpectrumError, match=rf"part.txt: the gain covers {lo:.2f}-{hi:.2f} nm .* but the spectrum "
                                            r"grid spans 1027.05-1033.90 nm \(289.9627-291.8967 THz\)"):
        load_spectrum(good_spectrum, p, parity=parity)


def test_gain_ending_within_one_sample_of_the_grid_loads(tmp_path, good_spectrum):
    """The stated tolerance: the gain may stop short of an end of the grid by
    less than its own sample spacing there (as the measured files do)."""
    wl = np.arange(1020, 1032.75, 0.5)  # last sample 1032.5 nm (+1 nm shift: 0.11 THz short of the grid end, 1033.90 nm)
    g = np.exp(-0.5 * ((wl - 1031) / 4) ** 2)
    p = _write(tmp_path, "edge.txt", "h1\nh2\n" + "\n".join(f"{w:.2f}  {v:.4E}" for w, v in zip(wl, g)) + "\n")
    assert load_spectrum(good_spectrum, p).n == 5000


def test_measured_gain_cut_below_1030_nm_is_refused(measured_paths, tmp_path):
    spec, gain = measured_paths
    lines = gain.read_text(encoding="utf-8", errors="replace").splitlines()
    kept = lines[:2] + [ln for ln in lines[2:] if ln.split() and float(ln.split()[0]) < 1030]
    cut = _write(tmp_path, "cut_gain.txt", "\n".join(kept) + "\n")
    with pytest.raises(SpectrumError, match=r"cut_gain.txt: the gain covers 486.00-1029.50 nm"):
        load_spectrum(spec, cut)
    assert float(P.build_pulse_model(load_spectrum(spec, gain)).tl_fwhm_ps) == pytest.approx(1.418, abs=1e-3)


def test_default_is_data_not_files():
    s = default_spectrum()
    assert s.source == "default" and s.n == 5000
    assert abs(s.f0_thz - 290.8476772321536) < 1e-9
