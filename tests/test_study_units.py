"""The studies' one harness (experiments/engine/units.py): keys, cache, starts, DIR[:SEED] (issue 35 item 6)."""

import json
import os
import zlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments.engine import folder, units
from temporl_jax.agents.loading import split_seed_index


def test_a_units_key_is_its_names_crc_folded_into_the_seed():
    want = jax.random.fold_in(jax.random.key(3), zlib.crc32(b"rho0/bo/safe/50") & 0x7FFFFFFF)
    assert np.array_equal(jax.random.key_data(units.unit_key(3, "rho0/bo/safe/50")), jax.random.key_data(want))
    a, b = (jax.random.key_data(units.unit_key(3, n)) for n in ("starts", "starts/rho0"))
    assert not np.array_equal(a, b)


def test_a_unit_is_computed_once_and_again_only_for_another_spec_or_a_broken_file(tmp_path):
    path = units.unit_path(str(tmp_path), "units", "a", "u.json")
    calls = []

    def compute(spec):
        calls.append(spec)
        return {"value": len(calls), "spec": spec}

    os.makedirs(os.path.dirname(path))
    assert units.cached_unit(path, {"n": 1}, lambda: compute({"n": 1}))["value"] == 1
    assert json.loads(open(path).read())["format_version"] == folder.FORMAT_VERSION
    assert units.cached_unit(path, {"n": 1}, lambda: compute({"n": 1}))["value"] == 1 and len(calls) == 1
    assert units.cached_unit(path, {"n": 2}, lambda: compute({"n": 2}))["value"] == 2  # another spec
    with open(path, "w") as f:
        f.write('{"spec": {"n": 2}, "val')  # cut short by a kill
    assert units.stored_unit(path, {"n": 2}) is None
    with open(path, "w") as f:
        json.dump({"spec": {"n": 2}, "value": 9, "format_version": -1}, f)  # a version this code does not read
    assert units.stored_unit(path, {"n": 2}) is None
    assert units.stored_unit(str(tmp_path / "missing.json"), {"n": 2}) is None


def test_a_unit_name_never_leads_outside_the_study(tmp_path):
    for bad in ("..", "../x.json", "a/b.json", ".hidden"):
        with pytest.raises(ValueError, match="unit"):
            units.unit_path(str(tmp_path), "runs", bad)


def test_the_starts_are_the_studies_draws():
    s = units.clipped_starts(5, 7)
    want = jnp.clip(0.5 + 0.1 * jax.random.normal(units.unit_key(7, "starts"), (5, 3), jnp.float32), 0.0, 1.0)
    np.testing.assert_array_equal(np.asarray(s), np.asarray(want))
    assert s.dtype == jnp.float32 and float(s.min()) >= 0 and float(s.max()) <= 1

    from temporl_jax.envs.registry import make

    env, params = make("TempoRL-MDP2")
    got = units.reset_starts(env, params, 4, 7, "starts/rho0")
    keys = jax.random.split(units.unit_key(7, "starts/rho0"), 4)
    for i in range(4):  # each start is the env's own reset from its key
        np.testing.assert_array_equal(np.asarray(got[i]), np.asarray(env.reset_env(keys[i], params)[0]))


def test_a_seed_index_after_the_folder(tmp_path):
    assert split_seed_index("runs/a:2") == ("runs/a", 2)
    assert split_seed_index("runs/a") == ("runs/a", None)
    assert split_seed_index("runs/a:b") == ("runs/a:b", None)
    (tmp_path / "b:3").mkdir()  # a folder whose name ends like a seed index is that folder
    assert split_seed_index(str(tmp_path / "b:3")) == (str(tmp_path / "b:3"), None)
    with pytest.raises(ValueError, match=r"runs/a:-1: the seed index after ':' must be an integer >= 0, got -1"):
        split_seed_index("runs/a:-1")
    with pytest.raises(ValueError, match=r"^--policies runs/a:-1: "):
        units.policy_specs(["runs/a:-1"])
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        units.policy_specs([str(tmp_path / "nothing")])
