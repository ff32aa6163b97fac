"""Property-based tests (hypothesis) of the input parsers and validators.

What a user hands the project (spectrum and gain files, environment
parameters) either loads as exactly what was written or is refused with the
project's own error naming the problem: never another exception, never a
silently different value. docs/bad-input.md lists the single cases.
"""

import math

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from temporl_jax.envs import LaserEnvParams, make_params, ood_params  # noqa: E402
from temporl_jax.envs.params import PARAM_LIMITS  # noqa: E402
from temporl_jax.physics.spectra import SpectrumError, preprocess, read_gain_file, read_spectrum_file  # noqa: E402

# Reproducible in CI (the same examples every run) and no .hypothesis/ folder in the checkout.
settings.register_profile("temporl", derandomize=True, database=None, deadline=None)
settings.load_profile("temporl")
SETTINGS = settings(max_examples=60, suppress_health_check=[HealthCheck.function_scoped_fixture])

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
positive = st.floats(min_value=1e-3, max_value=1e5, allow_nan=False)


def _rows(min_size=1, max_size=40):
    return st.lists(st.tuples(positive, finite), min_size=min_size, max_size=max_size,
                    unique_by=lambda r: r[0])


# ------------------------------------------------------------ spectrum files


@SETTINGS
@given(rows=_rows(), sep=st.sampled_from([",", ", ", " ,"]))
def test_spectrum_file_reads_back_what_was_written(tmp_path, rows, sep):
    path = tmp_path / "s.csv"
    path.write_text("\n".join(f"{w!r}{sep}{v!r}" for w, v in rows) + "\n")
    np.testing.assert_array_equal(read_spectrum_file(path), np.asarray(rows, np.float64))


@SETTINGS
@given(rows=_rows(), headers=st.lists(st.text(max_size=30).filter(lambda t: "\n" not in t and "\r" not in t),
                                      min_size=2, max_size=2))
def test_gain_file_reads_back_what_was_written(tmp_path, rows, headers):
    path = tmp_path / "g.txt"
    path.write_text("\n".join(headers) + "\n" + "\n".join(f"  {w!r}   {v!r}" for w, v in rows) + "\n",
                    encoding="utf-8")
    np.testing.assert_array_equal(read_gain_file(path), np.asarray(rows, np.float64))


line = st.one_of(
    st.text(max_size=25),
    st.tuples(st.one_of(finite, st.just(math.nan), st.just(-1.0), st.just(0.0)),
              st.one_of(finite, st.just(math.inf))).map(lambda r: f"{r[0]!r},{r[1]!r}"),
    st.tuples(positive, finite, finite).map(lambda r: ",".join(map(repr, r))),
)


@SETTINGS
@given(lines=st.lists(line, max_size=12))
def test_any_text_loads_as_valid_rows_or_raises_spectrum_error(tmp_path, lines):
    """Fuzzing: arbitrary lines never escape as another exception, and what
    loads is finite, positive in wavelength and free of duplicates."""
    for name, reader in (("s.csv", read_spectrum_file), ("g.txt", read_gain_file)):
        path = tmp_path / name
        path.write_text("\n".join(lines) + "\n", encoding="utf-8", errors="surrogatepass")
        try:
            arr = reader(path)
        except SpectrumError as e:
            assert name in str(e)
            continue
        assert arr.ndim == 2 and arr.shape[1] == 2 and arr.shape[0] >= 1
        assert np.all(np.isfinite(arr)) and np.all(arr[:, 0] > 0)
        assert len(np.unique(arr[:, 0])) == len(arr)


# ----------------------------------------------------------- gain coverage

_WL = np.arange(1020, 1045, 0.5)
_SPEC_WL = np.arange(1026, 1036, 0.05)
_SPEC = np.stack([_SPEC_WL, 1000 * np.exp(-0.5 * ((_SPEC_WL - 1030.75) / 0.6) ** 2)], axis=1)


@settings(max_examples=25)
@given(lo=st.integers(0, len(_WL) - 8), n=st.integers(8, len(_WL)), parity=st.booleans())
def test_gain_loads_exactly_when_it_covers_the_spectrum(lo, n, parity):
    """Any contiguous slice of a gain curve: the spectrum loads iff the
    slice reaches both ends of the grid (to one gain sample), else the error
    names the gain's range."""
    wl = _WL[lo: lo + n]
    gain = np.stack([wl, np.exp(-0.5 * ((wl - 1031) / 4) ** 2)], axis=1)
    grid_nm = (1027.05, 1033.90)  # the spectrum grid of _SPEC (window 289.95-291.91 THz)
    covers = wl[0] + 1.0 <= grid_nm[0] + 0.5 and wl[-1] + 1.0 >= grid_nm[1] - 0.5  # +1 nm: the reference's shift
    try:
        spec = preprocess(_SPEC, gain, parity=parity)
    except SpectrumError as e:
        assert not covers, str(e)
        assert f"the gain covers {wl[0]:.2f}-{wl[-1]:.2f} nm" in str(e)
        return
    assert covers and np.all(np.isfinite(np.asarray(spec.amplitude)))


# ------------------------------------------------------------- make_params

NUMBER_FIELDS = ("c1", "c2", "init_variance", "action_fraction", "l1_max", "fwhm_max_ps", "termination_penalty",
                 "b_integral", "compressor_gdd_ps2", "compressor_tod_ps3", "compressor_fod_ps4")
value = st.one_of(finite, st.just(math.nan), st.just(math.inf), st.just(-math.inf), st.integers(-10, 10),
                  st.booleans(), st.text(max_size=3), st.none())


def _valid(name, v) -> bool:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        return False
    if name in ("init_variance", "l1_max", "fwhm_max_ps") and v <= 0:
        return False
    if name == "action_fraction":
        return 0 < v <= 1
    if name in PARAM_LIMITS:  # what the float32 model supports (envs.params)
        lo, hi = PARAM_LIMITS[name][:2]
        return (lo is None or v >= lo) and v <= hi
    return True


@settings(max_examples=200)
@given(name=st.sampled_from(NUMBER_FIELDS), v=value)
def test_make_params_accepts_exactly_the_valid_numbers(name, v):
    p = LaserEnvParams()
    try:
        out = make_params(p, **{name: v})
    except ValueError as e:
        assert not _valid(name, v) and name in str(e)
        return
    assert _valid(name, v)
    got = getattr(out.laser if name.startswith(("b_", "compressor")) else out, name)
    assert float(got) == float(v)


@settings(max_examples=100)
@given(c=st.tuples(value, value))
def test_make_params_reward_coefficients_must_be_two_finite_numbers(c):
    ok = all(_valid("c1", x) for x in c)
    try:
        out = make_params(LaserEnvParams(), reward_coefficients=c)
    except ValueError as e:
        assert not ok and "reward_coefficients" in str(e)
        return
    assert ok and (float(out.c1), float(out.c2)) == tuple(float(x) for x in c)


@settings(max_examples=60)
@given(steps=st.one_of(st.integers(-5, 500), finite, st.booleans()),
       mean=st.lists(st.one_of(finite, st.just(math.nan)), min_size=0, max_size=4))
def test_make_params_steps_and_init_mean(steps, mean):
    ok_steps = not isinstance(steps, bool) and 1 <= steps <= 2**31 - 1 and int(steps) == steps
    try:
        out = make_params(LaserEnvParams(), max_steps_in_episode=steps)
        assert ok_steps and out.max_steps_in_episode == int(steps)
    except ValueError as e:
        assert not ok_steps and "max_steps_in_episode" in str(e)
    ok_mean = len(mean) == 3 and all(0 <= m <= 1 for m in mean)
    try:
        out = make_params(LaserEnvParams(), init_mean=mean)
        assert ok_mean
        np.testing.assert_array_equal(np.asarray(out.init_mean), np.asarray(mean, np.float32))
    except ValueError as e:
        assert not ok_mean and "init_mean" in str(e)


@settings(max_examples=60)
@given(factor=value)
def test_ood_params_factor_must_be_a_positive_finite_number(factor):
    ok = _valid("init_variance", factor) and _valid("init_variance", 0.1 * factor)
    try:
        out = ood_params(LaserEnvParams(), factor)
    except ValueError as e:
        assert not ok and "factor" in str(e)
        return
    assert ok and float(out.init_variance) == pytest.approx(0.1 * factor)
