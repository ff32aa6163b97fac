"""The model's optimum x*(xi): the search, its CLI, and the committed table."""

import json
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from temporl_jax.physics import constants as K
from temporl_jax.physics import optimum as O
from temporl_jax.physics import pulse as P
from temporl_jax.physics.spectra import default_spectrum, load_spectrum

ROOT = pathlib.Path(__file__).resolve().parents[1]
FAST = dict(grid=7, starts=4, steps=80)


@pytest.fixture(scope="module")
def model():
    return P.build_pulse_model(default_spectrum())


@pytest.mark.parametrize("peak", [(0.3, 0.6, 0.45), (0.2, 0.0, 1.0)])
def test_projected_ascent_finds_an_analytic_maximum(peak):
    """The ascent reaches the maximum of a smooth bump, inside the cube and on a corner."""
    peak = jnp.asarray(peak)
    scale = jnp.asarray([30.0, 3.0, 0.3])  # as ill-conditioned as GDD / TOD / FOD

    def bump(_, s):
        return jnp.exp(-jnp.sum(scale * (s - peak) ** 2))

    starts = jnp.asarray([[0.5, 0.5, 0.5], [0.9, 0.9, 0.1]])
    s, v = O._ascend(bump, jnp.zeros(2), starts, 300, 0.05)
    np.testing.assert_allclose(s[jnp.argmax(v)], peak, atol=2e-3)
    assert bool(jnp.all((s >= 0) & (s <= 1)))


def test_nominal_optimum_beats_any_grid_point(model):
    opt = O.find_optimum(model)  # the default search
    # x* is a maximum: no state of a fine local grid around it does better
    g = np.linspace(-0.01, 0.01, 5)
    near = np.clip(np.asarray(opt.state) + np.stack(np.meshgrid(g, g, 10 * g, indexing="ij"), -1).reshape(-1, 3), 0, 1)
    x = jax.vmap(lambda s: P.pulse_metrics(model, P.LaserParams(), P.denormalise(s, K.BOUNDS_LOW_PS, K.BOUNDS_HIGH_PS)).x)(
        jnp.asarray(near, jnp.float32))
    assert float(opt.x_star) >= float(jnp.max(x)) - 2e-4
    assert 0.866 < float(opt.x_star) < 0.874  # 0.8697 on the measured spectrum
    assert float(opt.l1_min) <= float(opt.l1) + 1e-3 and 3.0 < float(opt.l1_min) < 3.5
    np.testing.assert_allclose(opt.knobs_ps, P.denormalise(opt.state, K.BOUNDS_LOW_PS, K.BOUNDS_HIGH_PS), rtol=1e-6)


def test_batched_settings_equal_one_at_a_time(model):
    lasers = O.laser_grid([1.5, 3.0], [-267.422])
    both = O.find_optimum(model, lasers, **FAST)
    assert both.x_star.shape == (2, 1) and both.state.shape == (2, 1, 3)
    for i, b in enumerate([1.5, 3.0]):
        one = O.find_optimum(model, P.LaserParams(b_integral=b), **FAST)
        np.testing.assert_allclose(both.x_star[i, 0], one.x_star, rtol=1e-4)
    assert float(both.x_star[0, 0]) > float(both.x_star[1, 0])  # more SPM, a worse best pulse


def test_bad_search_settings_raise(model):
    with pytest.raises(ValueError, match="steps must be an integer >= 1"):
        O.find_optimum(model, steps=0)
    with pytest.raises(ValueError, match="learning_rate"):
        O.find_optimum(model, learning_rate=float("nan"))


def test_measured_spectrum_reaches_the_published_optimum(measured_paths):
    """PHYSICS.md section 12: x* = 0.8697 at B = 2 on the measured spectrum (within 0.2 %)."""
    model = P.build_pulse_model(load_spectrum(*measured_paths))
    opt = O.find_optimum(model)
    assert abs(float(opt.x_star) / 0.8697 - 1) < 2e-3
    assert abs(float(opt.l1_min) - 3.224) < 0.03


def test_cli_json_schema(capsys, tmp_path):
    from temporl_jax.cli.optimum_cli import main

    xi = tmp_path / "xi.json"
    xi.write_text(json.dumps([{"b_integral": 1.5}, {"compressor_gdd_ps2": -277}]))
    assert main(["--xi", str(xi), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    keys = {"b_integral", "compressor_gdd_ps2", "x_star", "state", "knobs_ps", "fwhm_ps", "l1", "l1_min"}
    assert [keys <= set(r) for r in out["results"]] == [True, True]
    assert out["results"][0]["b_integral"] == 1.5 and out["results"][1]["compressor_gdd_ps2"] == -277
    assert out["results"][1]["b_integral"] == 2.0  # missing keys: defaults
    assert all(len(r["state"]) == 3 and len(r["knobs_ps"]) == 3 for r in out["results"])
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps([{"b_integral": "two"}]))
    with pytest.raises(SystemExit, match="b_integral must be a finite number"):
        main(["--xi", str(bad)])


def test_committed_table_is_reproduced(model):
    """results/optimum/summary.json: recompute two cells with the default search."""
    summary = json.loads((ROOT / "results" / "optimum" / "summary.json").read_text())
    assert len(summary["rows"]) == 30
    cells = [(2.0, -267.422), (3.5, -247.0)]
    lasers = P.LaserParams(b_integral=jnp.asarray([b for b, _ in cells]),
                           compressor_gdd_ps2=jnp.asarray([g for _, g in cells]))
    opt = O.find_optimum(model, lasers)
    for i, (b, g) in enumerate(cells):
        row = O.table_row(summary, dict(zip(O.LASER_FIELDS, (b, g, *K.COMPRESSOR_PS[1:]))))
        assert abs(float(opt.x_star[i]) - row["x_star"]) < 1e-3


def test_timed_search_equals_the_plain_call(model):
    lasers = O.laser_grid([2.0], [-267.422])
    opt, times = O.timed_find_optimum(model, lasers, **FAST)
    plain = O.find_optimum(model, lasers, **FAST)
    np.testing.assert_allclose(opt.x_star, plain.x_star, rtol=1e-6)
    assert times["compile_s"] > 0 and times["run_s"] > 0
    with pytest.raises(TypeError, match="unknown search settings"):
        O.timed_find_optimum(model, lasers, gird=7)


# ------------------------------------------------------------------ x_star_lookup


COMMITTED = ROOT / "results" / "optimum" / "summary.json"


def _fake_optimum(calls):
    """find_optimum's stand-in: x* = 0.5 + B / 10, recording every batch it is given."""
    def fake(model, laser, **kw):
        b = np.asarray(laser.b_integral, np.float64)
        calls.append((b.tolist(), kw))
        n = b.shape[0]
        v = lambda x, w=None: jnp.asarray(np.full((n,) + ((w,) if w else ()), x, np.float32))
        return O.Optimum(jnp.asarray(0.5 + b / 10, jnp.float32), v(0.5, 3), v(1.0, 3), v(1.5), v(3.0), v(2.9),
                         v(0.4, 3))
    return fake


def test_lookup_reads_the_table_then_the_cache_then_computes(model, tmp_path, monkeypatch):
    summary = json.loads(COMMITTED.read_text())
    calls = []
    monkeypatch.setattr(O, "find_optimum", _fake_optimum(calls))
    cache = str(tmp_path / "sub" / "x_star.json")
    lasers = P.LaserParams(b_integral=jnp.asarray([[2.0, 1.25], [3.5, 1.75]]),
                           compressor_gdd_ps2=jnp.asarray([[-267.422, -267.422], [-247.0, -250.0]]))
    got = O.x_star_lookup(model, lasers, table=summary, cache=cache, log=lambda m: None)
    assert got.x_star.shape == (2, 2) and got.state.shape == (2, 2, 3) and got.source.shape == (2, 2)
    assert got.source.tolist() == [["table", "computed"], ["table", "computed"]]
    row = O.table_row(summary, dict(zip(O.LASER_FIELDS, (3.5, -247.0, *K.COMPRESSOR_PS[1:]))))
    assert got.x_star[1, 0] == row["x_star"] and got.state[1, 0].tolist() == row["state"]
    assert got.fwhm_ps[1, 0] == row["fwhm_ps"] and got.knobs_ps[1, 0].tolist() == row["knobs_ps"]
    assert [c[0] for c in calls] == [[1.25, 1.75]]  # one call for the two missing settings, in order
    np.testing.assert_allclose(got.x_star[:, 1], [0.625, 0.675], rtol=1e-6)
    again = O.x_star_lookup(model, lasers, table=summary, cache=cache)
    assert len(calls) == 1 and again.source.tolist() == [["table", "cache"], ["table", "cache"]]
    for a, b in zip(got[:-1], again[:-1]):
        np.testing.assert_array_equal(a, b)
    # other bounds, search or spectrum: neither the table nor the cache applies
    O.x_star_lookup(model, P.LaserParams(), table=summary, cache=cache, search=dict(grid=7))
    assert calls[-1] == ([2.0], {"bounds_low_ps": calls[-1][1]["bounds_low_ps"],
                                 "bounds_high_ps": calls[-1][1]["bounds_high_ps"], "grid": 7})
    other = model.replace(amplitude=model.amplitude * 1.01)
    assert O.x_star_lookup(other, P.LaserParams(), table=summary).source.tolist() == "computed"
    low = np.asarray(K.BOUNDS_LOW_PS) * 1.01
    assert O.x_star_lookup(model, P.LaserParams(), table=summary, bounds_low_ps=low).source == "computed"
    assert len(calls) == 4


def test_lookup_refuses_a_bad_cache_file(model, tmp_path):
    bad = tmp_path / "x_star.json"
    bad.write_text("{not json")
    with pytest.raises(ValueError, match=f"x\\* cache {bad}: not readable JSON"):
        O.x_star_lookup(model, cache=str(bad))
    bad.write_text(json.dumps({"entries": [{"key": {}, "result": {"x_star": "high"}}]}))
    with pytest.raises(ValueError, match=f"x\\* cache {bad}: expected"):
        O.x_star_lookup(model, cache=str(bad))
    with pytest.raises(TypeError, match="unknown search settings"):
        O.x_star_lookup(model, search={"gird": 7})


def test_env_x_star_reads_the_table_or_computes_once(tmp_path, monkeypatch):
    """x* of an environment (experiments' env_x_star, on x_star_lookup): the committed
    table's cell for the default MDP-2; elsewhere find_optimum once, then the cache; None without a laser."""
    from experiments.studies.optimum_table import env_x_star

    summary = json.loads(COMMITTED.read_text())
    got = env_x_star("TempoRL-MDP2", {"reward_coefficients": [1.0, 1.0]})
    assert got["x_star"] == O.table_row(summary, dict(zip(O.LASER_FIELDS, (2.0, *K.COMPRESSOR_PS))))["x_star"]
    assert got["source"] == "results/optimum/summary.json"
    calls = []
    monkeypatch.setattr(O, "find_optimum", _fake_optimum(calls))
    cache = tmp_path / "x_star.json"
    for _ in range(2):  # off the table's grid: computed the first time, read from the cache the second
        got = env_x_star("TempoRL-MDP2", {"b_integral": 1.25}, cache=str(cache), log=lambda m: None)
        assert got["x_star"] == pytest.approx(0.625) and got["laser"]["b_integral"] == 1.25
    assert [c[0] for c in calls] == [[1.25]] and got["source"] == str(cache)
    assert env_x_star("PointProbe")["x_star"] is None
