"""The FROG retrieval exports and dataset folders (issue 36.1): shared files and malformed ones."""

import json
import pathlib
import shutil

import numpy as np
import pytest

from temporl_jax.laser import measured as M

DATA = pathlib.Path(__file__).resolve().parents[2] / "shared" / "data" / "L1PumpData"
needs_data = pytest.mark.skipif(not (DATA / "configs.json").is_file(), reason="../shared/data/L1PumpData absent")

SPEC_HEADER = "Wavelength (nm);Pulsation (Prad);Spectral intensity (arb. u.);Spectral phase (rad);Phase fit (rad)"
TEMP_HEADER = "Time (fs);Temporal profile (arb. u.);FTL temporal profile (arb. u.);Temporal phase (rad)"


def _spectral_lines(n=16):
    lam = 1035.0 - 0.5 * np.arange(n)
    inten = np.exp(-0.5 * ((lam - 1031) / 1.0) ** 2)
    return [SPEC_HEADER] + [f"{l:.3f};{1.8:.5f};{i:.5f};{'' if i < 1e-3 else 0.1 * k};" for k, (l, i) in
                            enumerate(zip(lam, inten))]


def _temporal_lines(n=16):
    t = (np.arange(n) - n // 2) * 273.0
    inten = np.exp(-0.5 * (t / 700.0) ** 2)
    return [TEMP_HEADER] + [f"{a:.3f};{i:.5f};{i:.5f};{0.0 if i > 1e-2 else ''}" for a, i in zip(t, inten)]


def _write(tmp_path, name, lines):
    p = tmp_path / name
    p.write_text("\n".join(lines) + "\n")
    return p


@needs_data
def test_shared_dataset_loads_with_its_metrics():
    ds = M.load_dataset(DATA)
    assert ds.names == ["1", "2", "3", "4"]
    c1 = ds.configs[0]
    assert c1.beta_ps == (271.3334, -6.1122, 0.233, 0.3634)
    assert c1.temporal.time_fs.size == 128 and c1.spectral.wavelength_nm.size == 128
    assert np.isnan(c1.spectral.phase_rad[0]) and np.isfinite(c1.spectral.phase_rad).sum() > 20
    assert c1.temporal.intensity.max() == 1.0
    # the table, from the loaded files
    from temporl_jax.laser.frog_compare import fwhm_linear, x_ratio

    xs = [x_ratio(c.temporal.intensity, c.temporal.tl_intensity) for c in ds.configs]
    fw = [fwhm_linear(c.temporal.time_ps, c.temporal.intensity) for c in ds.configs]
    np.testing.assert_allclose(xs, [0.662, 0.401, 0.350, 0.283], atol=6e-4)
    np.testing.assert_allclose(fw, [1.59, 2.01, 2.09, 3.24], atol=6e-3)


def test_synthetic_pair_reads_blank_phases_as_nan(tmp_path):
    s = M.read_spectral_export(_write(tmp_path, "s.csv", _spectral_lines()))
    t = M.read_temporal_export(_write(tmp_path, "t.csv", _temporal_lines()))
    assert np.isnan(s.phase_rad[0]) and np.isfinite(s.phase_rad[8])
    assert s.intensity.max() == 1.0 and t.time_ps[1] - t.time_ps[0] == pytest.approx(0.273)
    assert np.isnan(t.phase_rad[0])


@pytest.mark.parametrize("edit, match", [
    (lambda L: ["Wavelength (nm);Intensity"] + L[1:], r"s\.csv:1: not a FROG spectral export.*lacks"),
    (lambda L: L[:5] + [L[5].replace(";", ";x", 1)] + L[6:], r"s\.csv:6: column 2 \(Pulsation \(Prad\)\) is not a "),
    (lambda L: L[:4] + ["1033.0;1.8;0.5"] + L[5:], r"s\.csv:5: expected 5 semicolon-separated columns"),
    (lambda L: L[:3] + [L[3].split(";")[0] + ";1.8;;0;"] + L[4:], r"s\.csv:4: column 3 .* is blank"),
    (lambda L: L[:3] + [L[3].split(";")[0] + ";1.8;-0.5;0;"] + L[4:], r"s\.csv:4: .* must be >= 0"),
    (lambda L: L[:3] + [L[2]] + L[4:], r"s\.csv:4: column 1 \(wavelength nm\) must be strictly monotonic"),
    (lambda L: L[:3] + [L[3].split(";")[0] + ";1.8;nan;0;"] + L[4:], r"s\.csv:4: column 3 .* not finite"),
    (lambda L: L[:4], r"s\.csv: 3 data rows"),
    (lambda L: [], r"s\.csv:1: empty file"),
])
def test_malformed_spectral_export_names_file_line_column(tmp_path, edit, match):
    with pytest.raises(M.FrogDataError, match=match):
        M.read_spectral_export(_write(tmp_path, "s.csv", edit(_spectral_lines())))


def test_malformed_temporal_export(tmp_path):
    lines = _temporal_lines()
    bad = lines[:5] + ["99999;0.1;0.1;0"] + lines[6:]
    with pytest.raises(M.FrogDataError, match=r"t\.csv:\d+: column 1 \(time fs\) must be"):
        M.read_temporal_export(_write(tmp_path, "t.csv", bad))
    with pytest.raises(M.FrogDataError, match="does not exist"):
        M.read_temporal_export(tmp_path / "none.csv")


def _folder(tmp_path, configs):
    _write(tmp_path, "config1_Retrieval_Spectral-Profile&Phase.csv", _spectral_lines())
    _write(tmp_path, "config1_Retrieval_Temporal-Profile&Phase.csv", _temporal_lines())
    (tmp_path / "configs.json").write_text(json.dumps({"configs": configs}))
    return tmp_path


def test_dataset_folder_errors(tmp_path):
    beta = {"beta2_ps2": 271.0, "beta3_ps3": -1.0, "beta4_ps4": 0.2}
    ds = M.load_dataset(_folder(tmp_path, {"1": {"beta": beta}}))
    assert ds.configs[0].beta_ps == (271.0, -1.0, 0.2, 0.0)  # beta5 optional
    with pytest.raises(M.FrogDataError, match=r"configs\.1\.beta\.beta3_ps3 must be a finite number"):
        M.load_dataset(_folder(tmp_path, {"1": {"beta": {**beta, "beta3_ps3": "x"}}}))
    with pytest.raises(M.FrogDataError, match=r"spectral_file must be a plain file name inside the folder"):
        M.load_dataset(_folder(tmp_path, {"1": {"beta": beta, "spectral_file": "../etc/passwd"}}))
    with pytest.raises(M.FrogDataError, match=r"config2_Retrieval_Spectral.* does not exist"):
        M.load_dataset(_folder(tmp_path, {"2": {"beta": beta}}))
    (tmp_path / "configs.json").write_text('{"configs": {"1": {"beta": }}')
    with pytest.raises(M.FrogDataError, match=r"configs\.json:1: column \d+: not valid JSON"):
        M.load_dataset(tmp_path)
    shutil.rmtree(tmp_path)
    with pytest.raises(M.FrogDataError, match="no configs.json"):
        M.load_dataset(tmp_path)
