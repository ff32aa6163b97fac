"""Calibration by inference (issue 36.3): a synthetic dataset made by the model at a known laser,
with FROG-like noise, is calibrated back to it; the posterior; the laser file; predict end to end."""

import json
import pathlib
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from temporl_jax.laser import calibrate as CL
from temporl_jax.laser import laser_file as LF
from temporl_jax.laser import twin as T
from temporl_jax.physics.spectra import default_spectrum

ROOT = pathlib.Path(__file__).resolve().parents[1]
TRUE = T.TwinParams(b_integral=3.0, compressor_gdd_ps2=-270.5, compressor_tod_ps3=4.5, compressor_fod_ps4=-1.0)
BETAS = [(271.3, -6.1, 0.23), (271.2, -3.9, 2.5), (272.5, -1.4, -5.6)]


@pytest.fixture(scope="module")
def small():
    # a coarse model (1000 spectral samples): the data are made by the same model, so its
    # wrap-around of the stretched pulse is no error here
    return T.twin_model(default_spectrum(n=600), m=2400)


def _fit(model, ds, variant, **kw):
    data = CL.prepare(ds, model)
    return data, CL.fit(model, data, variant, range(len(ds.configs)), **kw)


def _check_recovered(small, data, variant, res, tol):
    got = {n: CL.PARAMS[n].base + CL.PARAMS[n].scale * t for n, t in zip(variant.free, res.theta)}
    true = {n: float(getattr(TRUE, n)) for n in CL.XI}
    for n, t in tol.items():
        assert abs(got[n] - true[n]) < t, (n, got, true)
    # the branch of the reversed configuration is found
    twin = CL.theta_to_twin(jnp.asarray(res.theta), variant)
    assert list(CL.branches(small, data, variant, res.theta)) == [0, 1, 0]


def test_synthetic_dataset_is_calibrated_back(small):
    """Fast: one start, 40 L-BFGS iterations. Tolerances: B 0.3 rad, compressor GDD 0.5 ps^2,
    TOD 1 ps^3 (FOD is barely seen by three settings of this coarse model: not checked here)."""
    ds = CL.synthetic_dataset(small, TRUE, BETAS, seed=1)
    assert [c.name for c in ds.configs] == ["1", "2", "3"]
    variant = CL.Variant("xi", CL.XI)
    data, res = _fit(small, ds, variant, starts=1, maxiter=40, refine_sigma=False)
    _check_recovered(small, data, variant, res, {"b_integral": 0.3, "compressor_gdd_ps2": 0.5,
                                                 "compressor_tod_ps3": 1.0})


@pytest.mark.slow  # multi-start, float64, ~1-2 min on a loaded 2-core machine
def test_synthetic_dataset_is_calibrated_back_with_a_posterior(x64):
    small = T.twin_model(default_spectrum(n=1000), m=4000)
    ds = CL.synthetic_dataset(small, TRUE, BETAS, seed=1)
    variant = CL.Variant("xi", CL.XI)
    data, res = _fit(small, ds, variant, starts=3, maxiter=120)
    _check_recovered(small, data, variant, res, {"b_integral": 0.3, "compressor_gdd_ps2": 0.4,
                                                 "compressor_tod_ps3": 0.6, "compressor_fod_ps4": 2.0})
    # the Laplace posterior covers the truth within 4 sigma, and is positive definite
    mean, cov = CL.laplace(small, data, variant, range(3), res)
    sd = np.sqrt(np.diag(cov))
    truth = np.array([(3.0 - 2.0) / 1.5, (-270.5 + 267.422) / 4, (4.5 - 2.384) / 4, (-1.0 + 0.0954893) / 4])
    assert np.all(np.linalg.eigvalsh(cov) > 0)
    assert np.all(np.abs(mean - truth) < 4 * sd + 0.05), (mean, truth, sd)


@pytest.mark.slow  # a 600-step chain, float64
def test_metropolis_agrees_with_laplace_on_a_gaussian_like_posterior(x64):
    small = T.twin_model(default_spectrum(n=1000), m=4000)
    ds = CL.synthetic_dataset(small, TRUE, BETAS[:2], seed=2)
    variant = CL.Variant("b", ("b_integral", "compressor_gdd_ps2"))
    data, res = _fit(small, ds, variant, starts=1, maxiter=60)
    mean, cov = CL.laplace(small, data, variant, range(2), res)
    samples, acc = CL.metropolis(small, data, variant, range(2), res, cov, steps=600, seed=0)
    assert 0.1 < acc < 0.9
    burn = samples[150:]
    np.testing.assert_allclose(burn.std(0), np.sqrt(np.diag(cov)), rtol=0.5)
    assert np.all(np.abs(burn.mean(0) - mean) < 3 * np.sqrt(np.diag(cov)))


def _doc(**over):
    doc = LF.laser_document(T.TwinParams(b_integral=2.5, fifth_order=True, shape=(0.1,) * 7),
                            xi_std={"b_integral": 0.2}, covariance_names=["b_integral"], covariance=[[0.04]])
    doc.update(over)
    return doc


def test_laser_file_round_trip_and_errors(tmp_path):
    p = tmp_path / "laser.json"
    LF.save_laser(p, _doc())
    laser = LF.load_laser(p)
    assert float(laser.twin.b_integral) == 2.5 and laser.twin.fifth_order and laser.xi_std["b_integral"] == 0.2
    assert laser.env_overrides["compressor_gdd_ps2"] == -267.422
    cases = [
        (_doc(format="other"), "format: expected 'temporl-jax-laser'"),
        (_doc(version=7), "version: this temporl-jax reads version 1"),
        ({**_doc(), "xi": {**_doc()["xi"], "b_integral": {"value": -1}}}, r"xi\.b_integral\.value: expected a value"),
        ({**_doc(), "extra": {"shape": [0.0]}}, r"extra\.shape: expected a list of 7"),
        ({**_doc(), "extra": {"colour": 1}}, r"extra: unknown keys \['colour'\]"),
        (_doc(spectrum={"source": "files", "spectrum": "../x.csv", "gain": "g.txt"}), "inside the laser file's folder"),
        (_doc(covariance={"names": ["b_integral"], "matrix": [[-1.0]]}), "positive semi-definite"),
    ]
    for doc, match in cases:
        p.write_text(json.dumps(doc))
        with pytest.raises(LF.LaserFileError, match=match):
            LF.load_laser(p)
    p.write_text("{")
    with pytest.raises(LF.LaserFileError, match=r"laser\.json:1: column 2: not valid JSON"):
        LF.load_laser(p)


def test_make_takes_a_laser_file(tmp_path):
    import temporl_jax

    p = tmp_path / "laser.json"
    LF.save_laser(p, LF.laser_document(T.TwinParams(b_integral=1.5, compressor_gdd_ps2=-270.0)))
    env, params = temporl_jax.make("TempoRL-MDP2", laser=str(p))
    assert float(params.laser.b_integral) == 1.5 and float(params.laser.compressor_gdd_ps2) == -270.0
    with pytest.raises(ValueError, match="give them in the laser file"):
        temporl_jax.make("TempoRL-MDP2", laser=str(p), b_integral=2.0)
    LF.save_laser(p, LF.laser_document(T.TwinParams(compressor_ps5=1.0)))
    with pytest.raises(ValueError, match="compressor_ps5"):
        temporl_jax.make("TempoRL-MDP2", laser=str(p))


def test_predict_refuses_bad_arguments_in_one_line(tmp_path):
    from temporl_jax.cli import UsageError
    from temporl_jax.cli.laser_cli import predict_inputs

    p = tmp_path / "laser.json"
    LF.save_laser(p, _doc())
    with pytest.raises(UsageError, match="--beta takes 3 or 4 numbers"):
        predict_inputs(["--laser", str(p), "--beta", "268", "-2"])
    with pytest.raises(UsageError, match="cannot read the laser file"):
        predict_inputs(["--laser", str(tmp_path / "none.json"), "--beta", "268", "-2", "0.1"])
    args, laser, measured = predict_inputs(["--laser", str(p), "--beta", "268", "-2", "0.1"])
    assert args.beta == [268.0, -2.0, 0.1] and measured is None and laser.twin.fifth_order


@pytest.mark.slow  # a subprocess compiling the full 35000-sample model in float64, with posterior draws
def test_predict_end_to_end(tmp_path):
    p = tmp_path / "laser.json"
    LF.save_laser(p, _doc())
    meas = tmp_path / "t.csv"
    t = (np.arange(128) - 64) * 273.0
    i = np.exp(-0.5 * (t / 900.0) ** 2)
    meas.write_text("Time (fs);Temporal profile (arb. u.);FTL temporal profile (arb. u.);Temporal phase (rad)\n"
                    + "\n".join(f"{a};{b:.6f};{b:.6f};0" for a, b in zip(t, i)) + "\n")
    cmd = [sys.executable, "-m", "temporl_jax", "predict", "--laser", str(p), "--beta", "268", "-2", "0.1", "-0.4",
           "--json", "--measured", str(meas), "--draws", "3", "--plot", str(tmp_path / "p.png")]
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert max(out["intensity"]) == 1.0 and len(out["time_fs"]) == len(out["intensity"])
    assert out["fwhm_ps"] > 1.0 and 0 < out["x"] <= 1.0 and len(out["x_interval_90"]) == 2
    assert out["measured"]["branch"] in ("direct", "reversed") and 0 <= out["measured"]["l1"] <= 2
    assert (tmp_path / "p.png").stat().st_size > 1000
    bad = subprocess.run(cmd[:7] + ["268", "-2"], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert bad.returncode == 2 and "--beta takes 3 or 4 numbers" in bad.stderr


def test_phase_curvature_ignores_constant_and_linear_phase():
    w = np.linspace(-3, 3, 61)
    inten = np.exp(-w**2)
    window = np.ones_like(w)
    a, wa = CL._phase_curvature(0.7 + 5.0 * w + 1.5 * w**2, inten, window)
    b, wb = CL._phase_curvature(1.5 * w**2, inten, window)
    np.testing.assert_allclose(a, b, atol=1e-12)
    assert np.array_equal(wa, wb) and wa[0] == 0 and wa[30] == 1.0
    np.testing.assert_allclose(a[wa > 0], 2 * 1.5 * (w[1] - w[0]) ** 2 / 2 * 2, rtol=1e-9)
    nan = np.where(np.abs(w) > 2, np.nan, 1.5 * w**2)
    c, wc = CL._phase_curvature(nan, inten, window)
    assert np.all(wc[np.abs(w) > 1.95] == 0) and np.all(np.isfinite(c))


@pytest.mark.slow  # the device-setting search on the full 35000-sample model (a few thousand pulses)
def test_optimum_of_the_paper_laser_file_is_the_papers_optimum(tmp_path, capsys, x64):
    from temporl_jax.laser.calibration import Predictor, twin_optimum
    from temporl_jax.cli.laser_cli import laser_optimum

    p = tmp_path / "laser.json"
    LF.save_laser(p, LF.laser_document(T.TwinParams()))
    laser = LF.load_laser(p)
    # inside the paper's FOD range the paper's optimum: x* = 0.8697 at GDD 268.2 ps^2, TOD -2.97 ps^3
    # (PHYSICS.md 12, FOD nearly flat)
    cube = twin_optimum(Predictor(laser.model()), laser.twin, box=((266.0, 270.0), (-6.0, 1.0), (0.0477, 0.1432)))
    assert cube["x"] == pytest.approx(0.8697, abs=0.01)
    assert cube["beta_ps"][0] == pytest.approx(268.19, abs=0.3) and cube["beta_ps"][1] == pytest.approx(-2.97, abs=1.0)
    # the device's own range (FOD +-10 ps^4) reaches further: never below the cube's optimum
    out = laser_optimum(str(p), beta5=0.0, as_json=True)
    assert out["x"] >= cube["x"] - 1e-3
    assert json.loads(capsys.readouterr().out)["results"][0]["x"] == out["x"]


def test_the_device_wl_offset_variant_reads_its_shift_from_the_dataset():
    """A variant with the device's stated WL offset takes the frequency shift c * offset / lambda0^2 from
    configs.json (readback, else setpoint), one for every configuration; without one it does not apply,
    and configurations stating different offsets are refused by name."""
    import dataclasses

    model = T.twin_model(default_spectrum(n=600), m=2400)
    ds = CL.synthetic_dataset(model, TRUE, BETAS, seed=1)
    with_offset = lambda offsets: dataclasses.replace(ds, configs=tuple(  # noqa: E731
        dataclasses.replace(c, meta={"setpoints": {"WL_offset": 9.0}, "readback": {"WL_offset": o}})
        for c, o in zip(ds.configs, offsets)))
    f0 = float(model.f0_thz)
    variant = CL.Variant("wl", CL.XI, fixed=(("stretcher_shift_thz", CL.DEVICE_WL_OFFSET),))
    got = CL.resolve_variant(variant, with_offset([0.4] * 3), f0)
    lam0 = 299792.458 / f0
    assert got.fixed == (("stretcher_shift_thz", pytest.approx(299792.458 * 0.4 / lam0**2, rel=1e-12)),)
    assert 0.1 < got.fixed[0][1] < 0.13  # 0.4 nm near 1030 nm: about 0.113 THz
    twin = CL.theta_to_twin(jnp.zeros(len(CL.XI)), got)
    assert float(twin.stretcher_shift_thz) == pytest.approx(got.fixed[0][1], rel=1e-6)  # float32 here
    assert "stretcher_shift_thz = 0.11" in got.describe() and "WL_offset" in variant.describe()
    assert CL.resolve_variant(variant, ds, f0) is None  # no offset stated: the variant does not apply
    assert CL.resolve_variant(CL.VARIANTS[0], ds, f0) is CL.VARIANTS[0]
    with pytest.raises(ValueError, match="take one offset"):
        CL.resolve_variant(variant, with_offset([0.4, 0.4, 0.5]), f0)


def test_setpoint_input_takes_the_devices_setpoints_and_is_scored_not_chosen():
    """The setpoint-input variants replace the device's beta by REF + (D2, D3, D4) (readback, else
    setpoint), so that the per-order scale is the setpoint's gain; a dataset without setpoints skips
    them by name; they are never the laser file's variant (its stretcher is the device's beta)."""
    import dataclasses

    from temporl_jax.laser import calibration as CA

    model = T.twin_model(default_spectrum(n=600), m=2400)
    ds = CL.synthetic_dataset(model, TRUE, BETAS, seed=2)
    meta = [{"setpoints": {"D2": 2.0, "D3": -5.0, "D4": 0.0}, "readback": {"D2": 2.5}},
            {"setpoints": {"D2": 4.0, "D3": 0.0, "D4": 5.0}}, {"setpoints": {"D2": 0.0, "D3": 5.0, "D4": -10.0}}]
    with_sp = dataclasses.replace(ds, configs=tuple(dataclasses.replace(c, meta=m) for c, m in zip(ds.configs, meta)))
    sp = CL.setpoint_dataset(with_sp)
    ref = np.asarray(T.REF_STRETCHER_PS[:3])
    np.testing.assert_allclose([c.beta_ps for c in sp.configs],
                               [[*(ref + [2.5, -5.0, 0.0]), 0], [*(ref + [4, 0, 5]), 0], [*(ref + [0, 5, -10]), 0]])
    gains = T.TwinParams(stretcher_scale=(0.4, 0.5, 0.6, 1.0))
    np.testing.assert_allclose(np.asarray(T.effective_stretcher(jnp.asarray(sp.configs[0].beta_ps[:3]), gains)),
                               ref + [0.4 * 2.5, 0.5 * -5.0, 0.0], rtol=1e-6)  # the gains times the setpoints
    with pytest.raises(ValueError, match="configs.1 states no setpoint D2"):
        CL.setpoint_dataset(ds)
    candidates = [CL.VARIANTS[0], CL.Variant("sp", CL.XI + ("scale2", "scale3", "scale4"), stretcher_input="setpoints")]
    logged = []
    got, inputs = CA._candidates(candidates, ds, None, model, logged.append)
    assert got == [CL.VARIANTS[0]] and "sp: skipped" in logged[0] and "no setpoint" in logged[0]
    got, inputs = CA._candidates(candidates, with_sp, None, model, logged.append)
    assert [v.name for v in got] == ["paper", "sp"] and inputs["setpoints"][0].configs[1].beta_ps[0] == ref[0] + 4
    with pytest.raises(ValueError, match="no candidate variant on the device's beta"):
        CA._candidates(candidates[1:], with_sp, None, model, logged.append)
