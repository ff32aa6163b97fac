"""Host training driver: metrics, determinism, checkpoints, resume, policies.

Every test trains the toy algorithm (tests/_toy_algo.py) with the same
Config, env and seed count, so the runner's trainer cache compiles its chunk
once for the whole file.
"""

import json
import re
import os

import jax
import numpy as np
import pytest

import _toy_algo as toy
from temporl_jax.agents import checkpoint, runner
from temporl_jax.agents.loading import load_policy
from temporl_jax.agents import hparams as hparams_lib
from temporl_jax.agents.evaluate import EVAL_KEYS

SEEDS = [0, 1]
CFG = toy.Config()  # 4 chunks of 64 env steps
N_CHUNKS = CFG.total_timesteps // CFG.eval_every


def leaves(tree):
    """Plain numpy leaves (typed keys as their key data) for exact comparison."""
    return [
        np.asarray(jax.random.key_data(x) if checkpoint.is_key(x) else x) for x in jax.tree.leaves(tree)
    ]


def assert_trees_equal(a, b):
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for x, y in zip(leaves(a), leaves(b)):
        assert x.dtype == y.dtype and x.shape == y.shape
        np.testing.assert_array_equal(x, y)


def assert_metrics_equal(a, b):
    assert sorted(a) == sorted(b)
    for k in a:
        assert a[k].dtype == b[k].dtype, k
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


@pytest.fixture(scope="module")
def full():
    """An uninterrupted 4-chunk run, checkpointed, the reference for the rest."""
    return runner.run(toy, CFG, "PointProbe", SEEDS, progress=False)


def test_metrics_shapes_and_determinism(full):
    assert full.chunks_done == full.num_chunks == N_CHUNKS
    assert full.env_steps == CFG.total_timesteps
    for k in EVAL_KEYS + ("env_steps", "loss"):
        assert full.metrics[k].shape == (len(SEEDS), N_CHUNKS), k
        assert isinstance(full.metrics[k], np.ndarray)
    np.testing.assert_array_equal(
        full.metrics["env_steps"], np.tile(CFG.eval_every * np.arange(1, N_CHUNKS + 1), (2, 1))
    )
    assert jax.tree.leaves(full.states)[0].shape[0] == len(SEEDS)
    assert full.wall_time > 0 and full.algo == "_toy_algo"
    # The seeds differ from each other ...
    assert not np.array_equal(full.metrics["x_T"][0], full.metrics["x_T"][1])
    # ... and the same seeds reproduce bit for bit.
    again = runner.run(toy, CFG, "PointProbe", np.array(SEEDS), progress=False)
    assert_metrics_equal(full.metrics, again.metrics)
    assert_trees_equal(full.states, again.states)


def test_progress_bar_runs(capsys):
    res = runner.run(toy, CFG, "PointProbe", SEEDS, progress=True, max_chunks=1)
    err = capsys.readouterr().err
    assert "env-steps/s" in err and "x_T" in err and "fwhm_T" in err
    assert res.chunks_done == 1 and res.metrics["x_T"].shape == (2, 1)


def test_checkpoint_round_trip(full, tmp_path):
    d = str(tmp_path / "ckpt")
    res = runner.run(toy, CFG, "PointProbe", SEEDS, progress=False, checkpoint_dir=d)
    assert_metrics_equal(full.metrics, res.metrics)
    loaded = runner.load_run(d)
    assert loaded.step == N_CHUNKS
    assert_trees_equal(res.states, loaded.states)  # whole state: params, adam, buffer, keys, ...
    assert jax.dtypes.issubdtype(loaded.states.key.dtype, jax.dtypes.prng_key)
    assert_metrics_equal(res.metrics, loaded.metrics)
    meta = loaded.meta
    assert meta["algo"] == "_toy_algo" and meta["env_id"] == "PointProbe"
    assert meta["seeds"] == SEEDS and meta["chunk"] == N_CHUNKS and meta["save_buffer"] is True
    assert loaded.config == CFG and isinstance(loaded.config.hidden, tuple)
    with open(os.path.join(d, "run.json")) as f:
        summary = json.load(f)
    assert summary["complete"] is True and summary["latest_step"] == N_CHUNKS
    # max_to_keep=2 by default
    assert sorted(int(p) for p in os.listdir(d) if p.isdigit()) == [N_CHUNKS - 1, N_CHUNKS]


def test_resume_equals_uninterrupted(full, tmp_path):
    d = str(tmp_path / "ckpt")
    part = runner.run(toy, CFG, "PointProbe", SEEDS, progress=False, checkpoint_dir=d, max_chunks=2)
    assert part.chunks_done == 2 and part.metrics["x_T"].shape == (2, 2)
    with open(os.path.join(d, "run.json")) as f:
        assert json.load(f)["complete"] is False
    rest = runner.run(toy, CFG, "PointProbe", SEEDS, progress=False, checkpoint_dir=d)
    assert rest.chunks_done == N_CHUNKS
    assert_metrics_equal(full.metrics, rest.metrics)
    assert_trees_equal(full.states, rest.states)
    # Resuming a finished run trains nothing and returns the same result.
    done = runner.run(toy, CFG, "PointProbe", SEEDS, progress=False, checkpoint_dir=d)
    assert_metrics_equal(full.metrics, done.metrics)
    assert_trees_equal(full.states, done.states)


def test_keyboard_interrupt_checkpoints_last_chunk(full, tmp_path, monkeypatch):
    d = str(tmp_path / "ckpt")

    class InterruptingBar:
        def __init__(self, *a, **k):
            self.n = 0

        def update(self, k):
            self.n += k
            if self.n == 2:
                raise KeyboardInterrupt

        def set_postfix_str(self, s):
            pass

        def close(self):
            pass

    monkeypatch.setattr(runner, "tqdm", InterruptingBar)
    with pytest.raises(KeyboardInterrupt):
        runner.run(toy, CFG, "PointProbe", SEEDS, progress=False, checkpoint_dir=d, checkpoint_every=4)
    assert runner.load_run(d).step == 2  # saved on the way out, not only every 4 chunks
    monkeypatch.undo()
    rest = runner.run(toy, CFG, "PointProbe", SEEDS, progress=False, checkpoint_dir=d)
    assert_metrics_equal(full.metrics, rest.metrics)
    assert_trees_equal(full.states, rest.states)


class OneProcess:
    """The ``processes`` contract of a multi-process run, for one process."""

    index, count = 0, 1

    def gather(self, tree):
        return jax.tree.map(lambda x: np.asarray(x)[None], tree)


def test_processes_path_resumes_exactly(full, tmp_path):
    """The multi-process save/restore (global arrays over a mesh of one
    device per process) in a single process; tests/test_multihost.py runs two."""
    d = str(tmp_path / "ckpt")
    part = runner.run(toy, CFG, "PointProbe", SEEDS, progress=False, checkpoint_dir=d, max_chunks=2,
                      processes=OneProcess())
    assert part.meta["processes"] == 1 and part.meta["seeds"] == SEEDS
    rest = runner.run(toy, CFG, "PointProbe", SEEDS, progress=False, checkpoint_dir=d, processes=OneProcess())
    assert_metrics_equal(full.metrics, rest.metrics)
    assert_trees_equal(full.states, rest.states)
    assert_trees_equal(full.states, runner.load_run(d).states)


def test_load_policy_matches_trainer_act(full, tmp_path):
    d = str(tmp_path / "ckpt")
    runner.run(toy, CFG, "PointProbe", SEEDS, progress=False, checkpoint_dir=d)
    obs = np.random.default_rng(0).uniform(size=(5, 3)).astype(np.float32)
    act = jax.jit(full.trainer.act)
    batched = jax.jit(jax.vmap(full.trainer.act, in_axes=(None, 0)))
    for i in range(len(SEEDS)):
        policy = load_policy(d, seed_index=i)
        state_i = jax.tree.map(lambda x: x[i], full.states)
        # Same program, same bits: one observation, then a batch.
        np.testing.assert_array_equal(np.asarray(policy(obs[0])), np.asarray(act(state_i, obs[0])))
        np.testing.assert_array_equal(np.asarray(policy(obs)), np.asarray(batched(state_i, obs)))
        # A batched matmul may round differently from single ones (1 ulp).
        singles = np.stack([np.asarray(act(state_i, o)) for o in obs])
        np.testing.assert_allclose(np.asarray(policy(obs)), singles, rtol=0, atol=1e-6)
    assert policy(obs).shape == (5, 3)
    with pytest.raises(IndexError, match="seed_index"):
        load_policy(d, seed_index=2)


def test_hparams_grid(full):
    grid = {"learning_rate": np.array([1e-2, 3e-3], np.float32), "noise_std": 0.3, "gamma": 0.9}
    res = runner.run(toy, CFG, "PointProbe", SEEDS, hparams=grid, progress=False)
    np.testing.assert_array_equal(np.asarray(res.states.hparams["learning_rate"]), grid["learning_rate"])
    # seed 0 has the default learning rate, seed 1 another one
    np.testing.assert_array_equal(res.metrics["x_T"][0], full.metrics["x_T"][0])
    assert not np.array_equal(res.metrics["x_T"][1], full.metrics["x_T"][1])
    assert res.meta["hparams"]["learning_rate"]["value"] == grid["learning_rate"].tolist()
    with pytest.raises(ValueError, match="learning_rate"):
        runner.run(toy, CFG, "PointProbe", SEEDS, hparams=dict(grid, learning_rate=np.ones(3)), progress=False)
    with pytest.raises(ValueError, match="unknown hyperparameter.*'lr'"):
        runner.run(toy, CFG, "PointProbe", SEEDS, hparams={"lr": 0.1}, progress=False)
    # a partial dict: the names it lacks are the config's (the same run as the full dict)
    part = runner.run(toy, CFG, "PointProbe", SEEDS, hparams={"learning_rate": grid["learning_rate"]},
                      progress=False)
    assert_metrics_equal(part.metrics, res.metrics)


def test_batch_hparams_rows_and_dtypes():
    from temporl_jax.agents import ppo, sac

    cfg = ppo.Config(gamma=0.99, learning_rate=1e-3)
    hp = hparams_lib.batch_hparams(cfg, {"gamma": [0.7, 0.8, 0.9]})  # the sweep's batch: n from the gammas
    assert sorted(hp) == sorted(cfg.hparams())
    np.testing.assert_array_equal(hp["gamma"], np.asarray([0.7, 0.8, 0.9], np.float32))
    for k, v in cfg.hparams().items():
        assert hp[k].shape == (3,) and hp[k].dtype == np.float32, k
        if k != "gamma":
            np.testing.assert_array_equal(hp[k], np.full(3, v, np.float32), err_msg=k)
    # SAC's hparams() are Python values: its bool stays a bool, its 'auto' target entropy NaN
    s = hparams_lib.batch_hparams(sac.Config(), {"gamma": np.asarray([0.7, 0.9])})
    assert s["bootstrap_truncation"].dtype == bool and s["gamma"].dtype == np.float32
    assert np.all(np.isnan(s["target_entropy"])) and s["tau"].shape == (2,)
    np.testing.assert_array_equal(hparams_lib.batch_hparams(cfg, n=2)["learning_rate"], np.full(2, 1e-3, np.float32))
    with pytest.raises(ValueError, match="number of rows"):
        hparams_lib.batch_hparams(cfg, {"gamma": 0.7})  # no per-row value and no n
    with pytest.raises(ValueError, match=r"\['gama'\]"):
        hparams_lib.batch_hparams(cfg, {"gama": [0.7]})
    with pytest.raises(ValueError, match="gamma.*one value per row"):
        hparams_lib.batch_hparams(cfg, {"gamma": [0.7, 0.8]}, n=3)
    row = hparams_lib.resolve_hparams(cfg, {"gamma": 0.5})
    assert row["gamma"] == np.float32(0.5) and row["learning_rate"] == np.float32(1e-3)
    assert row["bootstrap_truncation"].dtype == np.float32 and row["bootstrap_truncation"] == 1.0
    with pytest.raises(ValueError, match="unknown hyperparameter"):
        hparams_lib.resolve_hparams(cfg, {"gama": 0.5})


def test_save_buffer_false(full, tmp_path):
    d = str(tmp_path / "ckpt")
    runner.run(toy, CFG, "PointProbe", SEEDS, progress=False, checkpoint_dir=d, max_chunks=2,
               save_buffer=False)
    loaded = runner.load_run(d)
    assert loaded.meta["save_buffer"] is False
    assert not np.any(np.asarray(loaded.states.buffer.obs))  # fresh (empty) buffer
    part = runner.run(toy, CFG, "PointProbe", SEEDS, progress=False, max_chunks=2)
    assert_trees_equal(part.states.params, loaded.states.params)  # everything else is exact
    assert_trees_equal(part.states.key, loaded.states.key)
    rest = runner.run(toy, CFG, "PointProbe", SEEDS, progress=False, checkpoint_dir=d)
    assert rest.chunks_done == N_CHUNKS  # resumes (not bit-exact: documented)


def test_errors(tmp_path):
    with pytest.raises(ValueError, match="unknown algorithm 'ddpg'"):
        runner.run("ddpg", None, "PointProbe", SEEDS, progress=False)
    with pytest.raises(FileNotFoundError, match="no checkpoint directory"):
        load_policy(str(tmp_path / "missing"))
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="holds no checkpoint"):
        runner.load_run(str(tmp_path / "empty"))
    with pytest.raises(ValueError, match="unknown environment"):
        runner.run(toy, CFG, "NoSuchEnv-v0", SEEDS, progress=False)
    with pytest.raises(ValueError, match="keys_or_seeds"):
        runner.run(toy, CFG, "PointProbe", [0.5, 1.5], progress=False)
    d = str(tmp_path / "ckpt")
    runner.run(toy, CFG, "PointProbe", SEEDS, progress=False, checkpoint_dir=d, max_chunks=1)
    with pytest.raises(FileExistsError, match="resume=True"):
        runner.run(toy, CFG, "PointProbe", SEEDS, progress=False, checkpoint_dir=d, resume=False)
    with pytest.raises(ValueError, match="different run.*key_data"):
        runner.run(toy, CFG, "PointProbe", [5, 6], progress=False, checkpoint_dir=d)
    with pytest.raises(FileNotFoundError, match="step 3"):
        runner.load_run(d, step=3)


def test_config_dict_round_trip():
    cfg = toy.Config(hidden=(16, 16), learning_rate=3e-4)
    d = runner.config_to_dict(cfg)
    assert d["hidden"] == [16, 16]
    assert runner.config_from_dict(toy.Config, json.loads(json.dumps(d))) == cfg
    with pytest.raises(ValueError, match="no fields"):
        runner.config_from_dict(toy.Config, dict(d, bogus=1))


def test_env_forms():
    assert runner._env_spec("PointProbe") == ("PointProbe", None)
    assert runner._env_spec(("TempoRL-MDP2", {"b_integral": 1.0, "reward_coefficients": (1, 2)})) == (
        "TempoRL-MDP2", {"b_integral": 1.0, "reward_coefficients": [1, 2]})
    assert runner._env_spec(("PointProbe", {})) == ("PointProbe", None)
    env, params = runner.make_env("TimeLimitProbe")
    assert env.name == "TimeLimitProbe" and runner.make_env("TimeLimitProbe")[0] is env  # built once
    with pytest.raises(TypeError, match="id or"):
        runner.run(toy, CFG, (env, params), SEEDS, progress=False)
    with pytest.raises(ValueError, match="no parameter overrides"):  # kwargs go to temporl_jax.make
        runner.make_env("PointProbe", {"target": [0.1, 0.2, 0.3]})


def test_key_forms():
    keys, seeds = checkpoint.as_keys(3)
    assert keys.shape == (1,) and seeds == [3]
    raw = np.asarray(jax.random.key_data(keys))
    k2, s2 = checkpoint.as_keys(raw)
    assert s2 is None
    np.testing.assert_array_equal(np.asarray(jax.random.key_data(k2)), raw)
    typed = jax.random.split(jax.random.key(0), 4)
    assert checkpoint.as_keys(typed)[0].shape == (4,)


def test_resume_tolerates_config_fields_added_later(full, tmp_path):
    """A checkpoint whose stored config lacks a field (written before the
    field existed) resumes when the current value is that field's default."""
    d = str(tmp_path / "ckpt")
    runner.run(toy, CFG, "PointProbe", SEEDS, progress=False, checkpoint_dir=d, max_chunks=2)
    path = os.path.join(d, "2", "meta", "metadata")  # orbax JsonSave
    os.remove(os.path.join(d, "2", checkpoint.MANIFEST))  # as written before checksums were recorded
    with open(path) as f:
        meta = json.load(f)
    assert meta["config"]["eval_episodes"] == toy.Config().eval_episodes
    del meta["config"]["eval_episodes"]
    with open(path, "w") as f:
        json.dump(meta, f)
    with pytest.raises(ValueError, match="different run.*config"):  # not the default: another run
        runner.run(toy, CFG.replace(eval_episodes=2), "PointProbe", SEEDS, progress=False, checkpoint_dir=d)
    with pytest.warns(checkpoint.CheckpointWarning, match=r"ckpt/2 has no sha256.json .* without verification"):
        rest = runner.run(toy, CFG, "PointProbe", SEEDS, progress=False, checkpoint_dir=d)
    assert rest.chunks_done == N_CHUNKS
    assert_metrics_equal(full.metrics, rest.metrics)
    assert_trees_equal(full.states, rest.states)
    assert checkpoint.config_matches(runner.config_to_dict(CFG), CFG)
    assert not checkpoint.config_matches(dict(runner.config_to_dict(CFG), bogus=1), CFG)


def test_real_algorithm_resume_is_exact(tmp_path):
    """PPO on PointProbe, 4 tiny chunks: 2 + resume 2 == 4 uninterrupted."""
    from temporl_jax.agents import ppo

    cfg = ppo.Config(total_timesteps=128, num_envs=2, n_steps=16, batch_size=16, n_epochs=1,
                     eval_every=32, eval_episodes=2, hidden=(8,))
    full = runner.run("ppo", cfg, "PointProbe", SEEDS, progress=False)
    assert full.metrics["x_T"].shape == (2, 4) and full.env_steps == 128
    d = str(tmp_path / "ppo")
    runner.run("ppo", cfg, "PointProbe", SEEDS, progress=False, checkpoint_dir=d, max_chunks=2)
    rest = runner.run("ppo", cfg, "PointProbe", SEEDS, progress=False, checkpoint_dir=d)
    assert_metrics_equal(full.metrics, rest.metrics)
    assert_trees_equal(full.states, rest.states)
    assert runner.load_run(d).meta["algo"] == "ppo"


# --------------------------------------------------------------------------
# Per-chunk callback (#15.3)
# --------------------------------------------------------------------------


def test_on_chunk_reports_every_chunk_also_after_a_resume(full, tmp_path):
    d = str(tmp_path / "ckpt")
    calls = []

    def record(chunk, metrics, env_steps):
        calls.append((chunk, {k: np.array(v) for k, v in metrics.items()}, env_steps))

    runner.run(toy, CFG, "PointProbe", SEEDS, progress=False, checkpoint_dir=d, max_chunks=2, on_chunk=record)
    assert [c for c, _, _ in calls] == [1, 2]
    calls.clear()
    runner.run(toy, CFG, "PointProbe", SEEDS, progress=False, checkpoint_dir=d, on_chunk=record)
    assert [c for c, _, _ in calls] == [1, 2, 3, 4]  # the restored chunks first, then the new ones
    for chunk, metrics, env_steps in calls:
        assert env_steps == CFG.eval_every * chunk
        assert sorted(metrics) == sorted(full.metrics)
        for k, v in metrics.items():
            assert v.shape == (len(SEEDS),)
            np.testing.assert_array_equal(v, full.metrics[k][:, chunk - 1], err_msg=k)


# --------------------------------------------------------------------------
# Checksums and broken checkpoints (#14.2)
# --------------------------------------------------------------------------


def _largest_file(folder):
    files = [os.path.join(r, f) for r, _, fs in os.walk(folder) for f in fs]
    return max(files, key=os.path.getsize)


def _flip(path, n=64):
    data = bytearray(open(path, "rb").read())
    mid = len(data) // 2
    for i in range(max(0, mid - n // 2), min(len(data), mid + n // 2)):
        data[i] ^= 0xFF
    open(path, "wb").write(bytes(data))


def _truncate(path):
    data = open(path, "rb").read()
    open(path, "wb").write(data[: len(data) // 2])


@pytest.fixture
def two_steps(tmp_path):
    """A finished 4-chunk run: checkpoints 3 and 4 (max_to_keep 2)."""
    d = str(tmp_path / "ckpt")
    runner.run(toy, CFG, "PointProbe", SEEDS, progress=False, checkpoint_dir=d)
    assert sorted(int(p) for p in os.listdir(d) if p.isdigit()) == [3, 4]
    return d


def test_every_checkpoint_records_its_checksums(two_steps):
    for step in (3, 4):
        manifest = json.load(open(os.path.join(two_steps, str(step), checkpoint.MANIFEST)))
        assert manifest["algorithm"] == "sha256" and "meta/metadata" in manifest["files"]
        assert any(k.startswith("state/") for k in manifest["files"])
        assert checkpoint.verify_checksums(two_steps, step) is None


def test_flipped_bytes_fall_back_to_the_newest_intact_checkpoint(full, two_steps):
    """Flipping 64 bytes of a data file used to resume silently (one seed NaN from then on)."""
    d = two_steps
    _flip(_largest_file(os.path.join(d, "4", "state")))
    broken = r"restored checkpoint .*ckpt/3 instead of the newer, broken .*ckpt/4: checksum mismatch: state/"
    with pytest.warns(checkpoint.CheckpointWarning, match=broken):
        assert runner.load_run(d).step == 3
    with pytest.warns(checkpoint.CheckpointWarning, match=broken):
        assert load_policy(d).meta["chunk"] == 3
    with pytest.warns(checkpoint.CheckpointWarning, match=broken):
        rest = runner.run(toy, CFG, "PointProbe", SEEDS, progress=False, checkpoint_dir=d)
    # chunk 4 trained again from 3: the same run; the broken step kept aside for inspection
    assert_metrics_equal(full.metrics, rest.metrics)
    assert_trees_equal(full.states, rest.states)
    assert os.path.isdir(os.path.join(d, "4.corrupt")) and checkpoint.verify_checksums(d, 4) is None
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert runner.load_run(d).step == 4


@pytest.mark.parametrize("what", ["meta", "state"])
def test_unreadable_checkpoint_without_checksums_falls_back(two_steps, what):
    """A truncated file in a checkpoint written before checksums: named, skipped."""
    d = two_steps
    for step in (3, 4):
        os.remove(os.path.join(d, str(step), checkpoint.MANIFEST))
    target = os.path.join(d, "4", "meta", "metadata") if what == "meta" else _largest_file(os.path.join(d, "4", "state"))
    _truncate(target)
    with pytest.warns(checkpoint.CheckpointWarning) as record:
        loaded = runner.load_run(d)
    assert loaded.step == 3
    text = "\n".join(str(w.message) for w in record)
    assert re.search(r"ckpt/3 has no sha256.json", text), text
    assert re.search(r"instead of the newer, broken .*ckpt/4: unreadable \(\w+", text), text
    assert len(text) < 2000  # no 155-line TensorStore trace


def test_no_intact_checkpoint_is_a_clear_error(two_steps):
    d = two_steps
    for step in (3, 4):
        _flip(_largest_file(os.path.join(d, str(step), "state")))
    msg = r"no intact checkpoint in .*ckpt: .*ckpt/4: checksum mismatch: .*ckpt/3: checksum mismatch"
    with pytest.raises(checkpoint.CheckpointError, match=msg):
        load_policy(d)
    with pytest.raises(checkpoint.CheckpointError, match=msg):
        runner.run(toy, CFG, "PointProbe", SEEDS, progress=False, checkpoint_dir=d)
    with pytest.raises(checkpoint.CheckpointError, match=r"no intact checkpoint .*ckpt/4: checksum mismatch"):
        runner.load_run(d, step=4)  # a step asked for by number is not replaced by another


def test_checkpoint_metadata_never_imports_a_module(two_steps, tmp_path, monkeypatch):
    """A crafted checkpoint (its algo_module rewritten, checksums recomputed) used to make
    load_run import any module on sys.path; now only the table's or registered ones load."""
    marker = tmp_path / "imported"
    (tmp_path / "evil_algo.py").write_text(f"open({str(marker)!r}, 'w').write('ran')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    for step in (3, 4):
        path = os.path.join(two_steps, str(step), "meta", "metadata")
        meta = json.load(open(path))
        meta["algo_module"] = "evil_algo"
        json.dump(meta, open(path, "w"))
        checkpoint.record_checksums(two_steps, step)
        assert checkpoint.verify_checksums(two_steps, step) is None
    from temporl_jax.agents import UnknownAlgorithmError

    for load in (runner.load_run, load_policy):
        with pytest.raises(UnknownAlgorithmError, match=r"'evil_algo'.*never imported.*register_algorithm"):
            load(two_steps)
    assert not marker.exists()


def test_only_the_table_and_registered_modules_load(full):
    from temporl_jax import agents

    assert agents.algorithm_of_checkpoint("temporl_jax.agents.sac").__name__ == "temporl_jax.agents.sac"
    assert agents.algorithm_of_checkpoint(toy.__name__) is toy  # registered by runner.run
    for bad in ("os", "temporl_jax.agents.runner", "", None, 3, "../sac"):
        with pytest.raises(agents.UnknownAlgorithmError):
            agents.algorithm_of_checkpoint(bad)
    with pytest.raises(ValueError, match="unknown algorithm"):
        agents.get_algorithm("os")
