"""The command lines' numeric options over any number (issue 28's acceptance).

Finite, huge, tiny, negative and non-finite values (as text, the way a
shell hands them over) go to the sweep, robust, baselines, drift, pulse and
optimum command lines, each parsed and checked in this process as its main
does before it computes anything. Every outcome is either a clear error
(argparse's exit 2, or the ValueError its main turns into one, naming the
option) or an accepted value that gives finite physics: the pulse at that
laser has a finite FWHM and peak-intensity ratio, and counts fit the int32
programs.
"""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from experiments.engine import sweep
from experiments.studies import baselines as EB
from experiments.studies import drift, robust
from temporl_jax import cli
from temporl_jax.cli import optimum_cli

NUMBER = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),  # 'nan', 'inf', '-0.0', '1.7976931348623157e+308'
    st.integers(min_value=-2**70, max_value=2**70).map(str),
    st.floats(min_value=-10.0, max_value=10.0).map(repr),
    st.sampled_from(["1e39", "-1e39", "1e-45", "1e-300", "3000000000", "2147483648", "0", "-0", "-1", "1e6", "1e30",
                     "100", "7", "-300", "-235", "-267.422", "1000", "2", "50", "NaN", "-inf", "1e+400"]),
)
INT32_MAX = 2**31 - 1  # the programs' counters
FAST = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


@pytest.fixture(scope="module")
def pulse_at():
    """The pulse metrics at the centre of the control cube for a laser (B, compressor GDD, TOD, FOD): one jit."""
    import jax
    import jax.numpy as jnp

    from temporl_jax.physics import constants as K
    from temporl_jax.physics import pulse as P
    from temporl_jax.physics.spectra import default_spectrum

    model = P.build_pulse_model(default_spectrum())
    centre = P.denormalise(jnp.full((3,), 0.5, jnp.float32), K.BOUNDS_LOW_PS, K.BOUNDS_HIGH_PS)
    metrics = jax.jit(lambda laser: P.pulse_metrics(model, laser, centre))

    def at(b=K.B_INTEGRAL, gdd=K.COMPRESSOR_PS[0], tod=K.COMPRESSOR_PS[1], fod=K.COMPRESSOR_PS[2]):
        f = jnp.float32
        m = metrics(P.LaserParams(b_integral=f(b), compressor_gdd_ps2=f(gdd), compressor_tod_ps3=f(tod),
                                  compressor_fod_ps4=f(fod)))
        return float(m.fwhm_ps), float(m.x)
    return at


def _finite_physics(pulse_at, **laser):
    fwhm, x = pulse_at(**laser)
    assert math.isfinite(fwhm) and math.isfinite(x) and fwhm > 0 and 0 < x <= 1.0 + 1e-6, (laser, fwhm, x)


def _outcome(call, capsys):
    """(accepted result, None) or (None, the error's text): argparse's SystemExit 2, a ValueError, a UsageError."""
    try:
        return call(), None
    except SystemExit as e:
        assert e.code == 2, e.code
        return None, (str(e) if isinstance(e, cli.UsageError) else "") + capsys.readouterr().err
    except ValueError as e:
        return None, str(e)


def _names(err: str, *names: str):
    assert err.strip() and "Traceback" not in err, err
    assert any(n in err for n in names), (names, err)


@FAST
@given(option=st.sampled_from(["--steps", "--eval-every", "--seeds", "b_integral", "max_steps_in_episode",
                               "init_variance", "compressor_gdd_ps2"]), value=NUMBER)
def test_the_sweep_refuses_by_name_or_resolves_to_finite_physics(capsys, pulse_at, option, value):
    argv = ["--preset", "quick", "--dry-run"] + (["--env", f"{option}={value}"] if not option.startswith("--")
                                                 else [option, value])
    code, err = _outcome(lambda: sweep.main(argv), capsys)
    if err is not None:
        _names(err, option, option.replace("-", "_").lstrip("_"), "total_timesteps")
        return
    assert code == 0
    args = sweep.build_parser().parse_args(argv)
    spec = sweep.resolve(args.preset, **sweep.overrides_from_args(args))
    for g in sweep.make_groups(spec):
        assert 1 <= g.budget <= 2 * INT32_MAX and len(g.rows) <= 10_000
        assert 0 < g.config.eval_every <= INT32_MAX
    v = spec.env.get(option)
    if option in ("b_integral", "compressor_gdd_ps2"):
        _finite_physics(pulse_at, **{"b" if option == "b_integral" else "gdd": v})
    elif option == "max_steps_in_episode":
        assert v == int(v) and 1 <= v <= INT32_MAX
    elif option == "init_variance":
        assert v > 0 and np.isfinite(np.float32(v))  # (1e-300 is 0 in float32: deterministic starts, finite)


@FAST
@given(option=st.sampled_from(["--b", "--gdd", "--episodes", "--seed"]), value=NUMBER)
def test_robust_refuses_by_name_or_evaluates_finite_physics(capsys, pulse_at, option, value):
    def parse():
        args = robust.build_parser().parse_args([option, value])
        robust.check_grid(args)
        return args

    args, err = _outcome(parse, capsys)
    if err is not None:
        _names(err, option)
        return
    for b in args.b:
        for g in args.gdd:
            _finite_physics(pulse_at, b=b, gdd=g)
    assert 1 <= args.episodes and -2**31 <= args.seed <= INT32_MAX


@FAST
@given(option=st.sampled_from(["--budgets", "--starts", "--seed"]), value=NUMBER)
def test_baselines_refuse_by_name_or_fit_in_memory(capsys, option, value):
    from experiments.engine.limits import memory_limit, memory_needed

    args, err = _outcome(lambda: EB.parse_args([option, value]), capsys)
    if err is not None:
        _names(err, option)
        return
    assert min(args.budgets) >= 2 and args.starts >= 1 and -2**31 <= args.seed <= INT32_MAX
    assert memory_needed(args.starts, max(args.budgets)) <= memory_limit()


@FAST
@given(option=st.sampled_from(["--b-grid", "--gdd-grid", "--noise", "--shots", "--seeds", "--starts"]), value=NUMBER)
def test_drift_refuses_by_name_or_runs_finite_physics(capsys, pulse_at, option, value):
    args, err = _outcome(lambda: drift.parse_args([option, value]), capsys)
    if err is not None:
        _names(err, option)
        return
    for b in args.b_grid:
        for g in args.gdd_grid:
            _finite_physics(pulse_at, b=b, gdd=g)
    assert all(0 <= n <= 1 for n in args.noise) and 2 <= args.shots <= 1000 and args.seeds >= 1


@FAST
@given(option=st.sampled_from(["--b-integral", "--compressor-gdd", "--compressor-tod", "--compressor-fod"]),
       value=NUMBER)
def test_pulse_and_optimum_refuse_by_name_or_compute_finite_physics(capsys, pulse_at, option, value):
    from temporl_jax.physics import constants as K

    if option == "--b-integral":
        argv = [option, value]
    else:  # one coefficient of --compressor, the others nominal
        c = [repr(v) for v in K.COMPRESSOR_PS]
        c[("--compressor-gdd", "--compressor-tod", "--compressor-fod").index(option)] = value
        argv = ["--compressor", *c]
    flag = argv[0]
    got, err = _outcome(lambda: cli.pulse_inputs(argv), capsys)
    if err is not None:
        _names(err, flag)
    else:
        laser = got[3]
        _finite_physics(pulse_at, b=laser.get("b_integral", K.B_INTEGRAL),
                        gdd=laser.get("compressor_gdd_ps2", K.COMPRESSOR_PS[0]),
                        tod=laser.get("compressor_tod_ps3", K.COMPRESSOR_PS[1]),
                        fod=laser.get("compressor_fod_ps4", K.COMPRESSOR_PS[2]))
    got, err_opt = _outcome(lambda: optimum_cli.checked_settings(argv), capsys)
    if err_opt is not None:
        _names(err_opt, flag)
    else:
        (row,) = got[1]
        _finite_physics(pulse_at, b=row["b_integral"], gdd=row["compressor_gdd_ps2"], tod=row["compressor_tod_ps3"],
                        fod=row["compressor_fod_ps4"])
    assert (err is None) == (err_opt is None), (argv, err, err_opt)  # the two commands take the same lasers
