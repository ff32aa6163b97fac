"""Policy exports (issue 29, item 1): a checkpointed run's policy in kilobytes,
which load_policy reads as it reads the checkpoint, and which names nothing
outside its folder (files, algorithms) whatever its policy.json says."""

import json
import os
import shutil

import jax
import numpy as np
import pytest

import _toy_algo as toy
from temporl_jax.agents import UnknownAlgorithmError, checkpoint, export, ppo, runner, sac
from temporl_jax.agents.loading import load_policy

SEEDS = [0, 1]
OBS = np.random.default_rng(0).uniform(size=(5, 3)).astype(np.float32)


@pytest.fixture(scope="module")
def toy_run(tmp_path_factory):
    d = str(tmp_path_factory.mktemp("toy") / "ckpt")
    runner.run(toy, toy.Config(), "PointProbe", SEEDS, progress=False, checkpoint_dir=d)
    out = export.export_policy(d, str(tmp_path_factory.mktemp("toy_export") / "policy"))
    return d, out


def _same_actions(ckpt, out, n_seeds):
    for i in range(n_seeds):
        from_ckpt, from_export = load_policy(ckpt, seed_index=i), load_policy(out, seed_index=i)
        np.testing.assert_array_equal(np.asarray(from_export(OBS)), np.asarray(from_ckpt(OBS)))
        np.testing.assert_array_equal(np.asarray(from_export(OBS[0])), np.asarray(from_ckpt(OBS[0])))
    return from_export


def test_round_trip_acts_as_the_checkpoint(toy_run):
    ckpt, out = toy_run
    policy = _same_actions(ckpt, out, len(SEEDS))
    assert policy.meta["format"] == export.FORMAT and policy.meta["step"] == 4
    assert policy.meta["env_id"] == "PointProbe" and policy.meta["seeds"] == SEEDS
    # each row's vmapped hyperparameters, as the checkpoint holds them (config has only the defaults)
    assert policy.meta["hparams"] == runner.load_run(ckpt).meta["hparams"] is not None
    # only what act reads: the toy's buffer, optimiser state and key stay out
    paths = [leaf["path"] for leaf in policy.meta["leaves"]]
    assert paths and not any(p.startswith(("buffer", "opt_state", "key")) for p in paths), paths
    assert len(paths) < policy.meta["num_leaves"]
    with pytest.raises(IndexError, match="seed_index"):
        load_policy(out, seed_index=2)
    with pytest.raises(FileNotFoundError, match="export of step 4, not 3"):
        load_policy(out, step=3)


def _tampered(toy_run, tmp_path, edit=None, arrays=None):
    out = str(tmp_path / "policy")
    shutil.copytree(toy_run[1], out)
    if edit is not None:
        path = os.path.join(out, export.POLICY_JSON)
        doc = json.load(open(path))
        edit(doc)
        json.dump(doc, open(path, "w"))
    if arrays is not None:
        arrays(os.path.join(out, export.ARRAYS))
    return out


def test_a_changed_array_file_is_named(toy_run, tmp_path):
    def flip(path):
        data = bytearray(open(path, "rb").read())
        data[-40] ^= 1
        open(path, "wb").write(bytes(data))

    with pytest.raises(export.ExportError, match="arrays.npz does not match its checksum"):
        load_policy(_tampered(toy_run, tmp_path, arrays=flip))


@pytest.mark.parametrize("edit, error, words", [
    (lambda d: d.update(algo_module="os"), UnknownAlgorithmError, "never imported"),
    (lambda d: d["files"].update({"../outside.txt": "0" * 64}), ValueError, "not a plain name"),
    (lambda d: d.update(env_kwargs={"spectrum_path": "/etc/passwd"}), export.ExportError, "is not one of its files"),
    (lambda d: d.update(env_kwargs={"laser": "/etc/passwd"}), export.ExportError, "env_kwargs laser '/etc/passwd' is not"),
    (lambda d: d.update(format_version=99), export.ExportError, "format_version 99"),
    (lambda d: d["leaves"][0].update(shape=[7, 7]), export.ExportError, "does not fit this version's state"),
    (lambda d: d.update(num_leaves=3), export.ExportError, "has 3 leaves"),
    (lambda d: d.pop("env_id"), export.ExportError, "KeyError"),
])
def test_what_policy_json_says_is_checked(toy_run, tmp_path, edit, error, words):
    out = _tampered(toy_run, tmp_path, edit=edit)
    with pytest.raises(error, match=words):
        load_policy(out)


def test_leaf_shapes_are_checked_against_the_arrays(toy_run, tmp_path):
    def shrink(path):
        with np.load(path) as z:
            arrays = {k: z[k] for k in z.files}
        first = sorted(arrays)[0]
        arrays[first] = arrays[first][:1]  # one seed fewer than num_seeds
        np.savez(path, **arrays)

    out = _tampered(toy_run, tmp_path, arrays=shrink)
    doc_path = os.path.join(out, export.POLICY_JSON)
    doc = json.load(open(doc_path))
    doc["files"][export.ARRAYS] = export._sha256(os.path.join(out, export.ARRAYS))  # a consistent checksum
    json.dump(doc, open(doc_path, "w"))
    with pytest.raises(export.ExportError, match="does not fit this version's state"):
        load_policy(out)


@pytest.mark.slow
@pytest.mark.parametrize("algo, config", [
    ("sac", sac.Config(total_timesteps=240, eval_every=240, eval_episodes=2, num_envs=2, hidden=(16, 16),
                       batch_size=32, learning_starts=100)),
    ("ppo", ppo.Config(total_timesteps=400, num_envs=4, n_steps=50, batch_size=50, n_epochs=2, eval_every=200,
                       eval_episodes=1, hidden=(16, 16), normalize_obs=True)),
])
def test_real_agents_round_trip_in_kilobytes(algo, config, tmp_path):
    ckpt = str(tmp_path / "ckpt")
    runner.run(algo, config, "PointProbe", SEEDS, progress=False, checkpoint_dir=ckpt)
    out = export.export_policy(ckpt, str(tmp_path / "policy"))
    policy = _same_actions(ckpt, out, len(SEEDS))
    size = sum(os.path.getsize(os.path.join(out, f)) for f in os.listdir(out))
    assert size < 20_000, size  # SAC's buffer and critics, PPO's critic and optimiser stay out
    paths = [leaf["path"] for leaf in policy.meta["leaves"]]
    assert all("actor" in p or p.startswith(("obs_rms", "hparams")) for p in paths), paths
    if algo == "ppo":  # the observation normaliser travels with the actor
        assert {"obs_rms/mean", "obs_rms/var"} <= set(paths)


@pytest.mark.slow
def test_the_sweep_writes_each_groups_export(tmp_path):
    from experiments.engine import sweep

    out = tmp_path / "sweep"
    argv = ["--preset", "quick", "--algos", "ppo", "--seeds", "2", "--steps", "600", "--eval-every", "600",
            "--eval-episodes", "2", "--set", "all.hidden=16,16", "--set", "ppo.n_steps=50", "--set",
            "ppo.batch_size=100", "--set", "ppo.n_epochs=2", "--no-progress", "--no-report", "--out", str(out)]
    assert sweep.main(argv) == 0
    gdir = out / "groups" / "ppo_mdp2_c1-1"
    assert export.is_export(str(gdir / "policy"))
    _same_actions(str(gdir / "ckpt"), str(gdir / "policy"), 2)
    assert jax.tree.leaves(load_policy(str(gdir / "policy")).state)


@pytest.mark.slow
def test_measured_spectrum_files_travel_with_the_export(measured_paths, tmp_path):
    spectrum, gain = (str(p) for p in measured_paths)
    ckpt = str(tmp_path / "ckpt")
    env = ("TempoRL-MDP2", {"spectrum_path": spectrum, "gain_path": gain})
    runner.run(toy, toy.Config(total_timesteps=64), env, SEEDS, progress=False, checkpoint_dir=ckpt)
    out = export.export_policy(ckpt, str(tmp_path / "policy"))
    doc = json.load(open(os.path.join(out, export.POLICY_JSON)))
    assert doc["env_kwargs"] == {"spectrum_path": "spectrum.csv", "gain_path": "gain.txt"}  # no outside path
    assert open(os.path.join(out, "spectrum.csv"), "rb").read() == open(spectrum, "rb").read()
    moved = str(tmp_path / "elsewhere")
    shutil.move(out, moved)  # the export stands alone: its own copies are read
    policy = load_policy(moved)
    np.testing.assert_array_equal(np.asarray(policy(OBS)), np.asarray(load_policy(ckpt)(OBS)))
    assert policy.meta["env_kwargs"]["spectrum_path"] == os.path.join(moved, "spectrum.csv")


@pytest.mark.slow
def test_image_sac_exports_the_shared_encoder_it_reads(tmp_path):
    # SAC on FROG traces: the actor reads the critics' conv encoder (stop-gradient
    # features), so the export holds the encoder and not the Q heads
    cfg = sac.Config(total_timesteps=200, eval_every=198, num_envs=2, buffer_size=256, batch_size=16,
                     learning_starts=50, hidden=(16, 16))
    env, params = runner.make_env("TempoRL-MDP2-FROG")
    trainer = runner.build_trainer(sac, cfg, env, params)
    states = jax.jit(jax.vmap(trainer.init))(jax.random.split(jax.random.key(0), 2))
    meta = {"algo": "sac", "algo_module": sac.__name__, "config": runner.config_to_dict(cfg),
            "env_id": "TempoRL-MDP2-FROG", "env_kwargs": {}, "seeds": SEEDS, "num_seeds": 2}
    out = export.write_export(str(tmp_path / "policy"), states=states, meta=meta, trainer=trainer, env=env,
                              env_params=params, step=0)
    paths = [leaf["path"] for leaf in json.load(open(os.path.join(out, export.POLICY_JSON)))["leaves"]]
    assert any(p.startswith("learner/critic_params/encoder/") for p in paths)
    assert all(p.startswith(("learner/actor_params/", "learner/critic_params/encoder/")) for p in paths), paths
    obs = np.random.default_rng(0).uniform(size=(2, 64, 64)).astype(np.float32)
    state1 = jax.tree.map(lambda x: x[1], states)
    np.testing.assert_array_equal(np.asarray(load_policy(out, 1)(obs)),
                                  np.asarray(jax.jit(jax.vmap(trainer.act, in_axes=(None, 0)))(state1, obs)))


# --------------------------------------------------------------------------
# No loader follows a path out of its folder (issue 34, item 1): a
# checkpoint's metadata naming /etc/passwd, and links planted in a checkpoint
# or an export, are refused naming the path, never showing the file's bytes
# --------------------------------------------------------------------------


@pytest.fixture
def secret(tmp_path):
    path = tmp_path / "secret.txt"
    path.write_text("TOP-SECRET-LINE 1 2 3\n")
    return str(path)


def _copy_folder(src, tmp_path, name):
    dst = str(tmp_path / name)
    shutil.copytree(src, dst, symlinks=True)
    return dst


def _craft_meta(ckpt, edit):
    """Rewrite every step's metadata and recompute its checksums, as an attacker can."""
    for step in (s for s in os.listdir(ckpt) if s.isdigit()):
        path = os.path.join(ckpt, step, "meta", "metadata")
        meta = json.load(open(path))
        edit(meta)
        json.dump(meta, open(path, "w"))
        checkpoint.record_checksums(ckpt, int(step))


def test_metadata_naming_a_file_outside_is_refused_unread(toy_run, tmp_path, secret):
    ckpt = _copy_folder(toy_run[0], tmp_path, "ckpt")
    _craft_meta(ckpt, lambda m: m.update(env_kwargs={"spectrum_path": secret, "gain_path": "/etc/passwd"}))
    for load in (runner.load_run, load_policy, lambda p: export.export_policy(p, str(tmp_path / "e"))):
        with pytest.raises(checkpoint.UnsafePathError) as e:
            load(ckpt)
        msg = str(e.value)
        assert f"spectrum_path {secret!r} names a file outside the checkpoint folder" in msg
        assert "TOP-SECRET" not in msg and "root:" not in msg
    # a copy planted as a link out of the folder is refused too
    os.makedirs(os.path.join(ckpt, checkpoint.ENV_FILES))
    os.symlink(secret, os.path.join(ckpt, checkpoint.ENV_FILES, "spectrum.csv"))
    with pytest.raises(checkpoint.UnsafePathError, match="leads outside") as e:
        runner.load_run(ckpt)
    assert "TOP-SECRET" not in str(e.value)
    _craft_meta(ckpt, lambda m: m.update(env_kwargs={"laser": secret}))  # a laser file (make(laser=...)) likewise
    with pytest.raises(checkpoint.UnsafePathError, match=f"env_kwargs laser {secret!r} names a file outside"):
        runner.load_run(ckpt)


def test_the_measured_files_a_run_reads_are_kept_inside_and_read_from_there(tmp_path):
    spectrum, gain = tmp_path / "s.csv", tmp_path / "g.txt"
    spectrum.write_text("1,2\n")
    gain.write_text("3 4\n")
    ckpt = str(tmp_path / "ckpt")
    kwargs = {"spectrum_path": str(spectrum), "gain_path": str(gain), "b_integral": 2.0}
    checkpoint.keep_env_files(ckpt, kwargs)
    meta = checkpoint.files_inside({"env_kwargs": kwargs, "algo": "x"}, ckpt)
    assert meta["env_kwargs"] == {"spectrum_path": os.path.join(ckpt, "env_files", "spectrum.csv"),
                                  "gain_path": os.path.join(ckpt, "env_files", "gain.txt"), "b_integral": 2.0}
    assert open(meta["env_kwargs"]["spectrum_path"]).read() == "1,2\n" and meta["algo"] == "x"
    spectrum.write_text("5,6\n")  # a later save keeps the copy the run reads now
    checkpoint.keep_env_files(ckpt, kwargs)
    assert open(meta["env_kwargs"]["spectrum_path"]).read() == "5,6\n"
    assert checkpoint.files_inside({"env_kwargs": None}, ckpt) == {"env_kwargs": {}}


def test_a_link_out_of_a_checkpoint_step_breaks_that_step(toy_run, tmp_path, secret):
    ckpt = _copy_folder(toy_run[0], tmp_path, "ckpt")
    steps = sorted(int(s) for s in os.listdir(ckpt) if s.isdigit())
    for step in steps:
        meta = os.path.join(ckpt, str(step), "meta", "metadata")
        os.replace(meta, str(tmp_path / f"meta{step}"))
        os.symlink(str(tmp_path / f"meta{step}"), meta)  # the same bytes, through a link out: checksums match
        assert checkpoint.verify_checksums(ckpt, step) == f"{step}/meta/metadata is a link out of the checkpoint folder"
    with pytest.raises(checkpoint.CheckpointError, match="is a link out of the checkpoint folder"):
        runner.load_run(ckpt)


@pytest.mark.parametrize("name", [export.POLICY_JSON, export.ARRAYS])
def test_an_export_file_linked_out_of_its_folder_is_refused(toy_run, tmp_path, name):
    out = _copy_folder(toy_run[1], tmp_path, "policy")
    outside = str(tmp_path / ("moved-" + name))
    os.replace(os.path.join(out, name), outside)
    os.symlink(outside, os.path.join(out, name))  # the same bytes, so every checksum matches
    with pytest.raises(export.ExportError, match=f"{name}' leads outside"):
        load_policy(out)


def test_a_truncated_array_file_with_a_matching_checksum_is_named(toy_run, tmp_path):
    out = _copy_folder(toy_run[1], tmp_path, "policy")
    arrays = os.path.join(out, export.ARRAYS)
    data = open(arrays, "rb").read()
    open(arrays, "wb").write(data[: len(data) // 2])
    doc = json.load(open(os.path.join(out, export.POLICY_JSON)))
    doc["files"][export.ARRAYS] = export._sha256(arrays)
    json.dump(doc, open(os.path.join(out, export.POLICY_JSON), "w"))
    with pytest.raises(export.ExportError, match="arrays.npz is not readable \\(BadZipFile"):
        load_policy(out)


def test_control_names_a_crafted_policy_in_one_line(toy_run, tmp_path, secret, capsys):
    from temporl_jax.control.cli import main

    ckpt = _copy_folder(toy_run[0], tmp_path, "ckpt")
    _craft_meta(ckpt, lambda m: m.update(env_kwargs={"spectrum_path": secret, "gain_path": secret}))
    linked = _copy_folder(toy_run[1], tmp_path, "policy")
    os.replace(os.path.join(linked, export.POLICY_JSON), str(tmp_path / "p.json"))
    os.symlink(str(tmp_path / "p.json"), os.path.join(linked, export.POLICY_JSON))
    log = str(tmp_path / "shots.jsonl")
    for folder, words in ((ckpt, "names a file outside the checkpoint folder"), (linked, "leads outside")):
        assert main(["--controller", f"policy:{folder}", "--laser", "sim", "--shots", "2", "--log", log]) == 2
        err = capsys.readouterr().err
        assert words in err and err.count("\n") == 1 and "TOP-SECRET" not in err, err
    assert sorted(os.listdir(tmp_path)) == ["ckpt", "p.json", "policy", "secret.txt"]  # no log, no lock


@pytest.mark.parametrize("study", ["robust", "baselines",  # baselines: refused before x* and every method run
                                   pytest.param("drift", marks=pytest.mark.slow)])  # drift: x* first, ~90 s
def test_the_studies_name_a_crafted_checkpoint_in_one_line(study, toy_run, tmp_path, secret, capsys):
    import importlib

    from temporl_jax.runtime.exits import run_command

    ckpt = _copy_folder(toy_run[0], tmp_path, "ckpt")
    _craft_meta(ckpt, lambda m: m.update(env_kwargs={"spectrum_path": secret, "gain_path": secret}))
    main = importlib.import_module(f"experiments.studies.{study}").main
    argv = {"robust": ["--policies", ckpt, "--out", str(tmp_path / "out"), "--no-progress"],
            "baselines": ["--policies", ckpt, "--out", str(tmp_path / "out"), "--no-progress"],
            "drift": ["--policies", ckpt, "--out", str(tmp_path / "out"), "--no-progress", "--b-grid", "2",
                      "--gdd-grid", "-267.422", "--drift", "none", "--shots", "5", "--seeds", "1", "--starts", "1"]}[study]
    try:
        code = run_command(main, argv)
    except SystemExit as e:  # argparse's error: one line (arguments.ArgumentParser)
        code = e.code
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err and "TOP-SECRET" not in err, err
    assert "names a file outside the checkpoint folder" in err, err
    if study == "baselines":  # in one line, before anything ran or was written
        assert err.count("\n") == 1 and not os.path.exists(tmp_path / "out"), err


@pytest.mark.parametrize("edit", [
    lambda d: d.update(leaves=["x"]), lambda d: d.update(leaves=[{"index": "a"}]), lambda d: d.update(config=5),
    lambda d: d.update(config={"bogus": 1}), lambda d: d.update(num_leaves=-1), lambda d: d.update(num_seeds=0),
    lambda d: d.update(env_id="NoSuchEnv"), lambda d: d.update(env_kwargs={"b_integral": "x"}),
    lambda d: d["leaves"][0].update(index=10**6), lambda d: d["leaves"][0].pop("shape"),
])
def test_whatever_a_crafted_policy_json_holds_is_an_export_error(edit, toy_run, tmp_path):
    with pytest.raises((export.ExportError, UnknownAlgorithmError)):
        load_policy(_tampered(toy_run, tmp_path, edit=edit))
