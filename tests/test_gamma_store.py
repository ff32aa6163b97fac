"""One gamma store (issue 35 item 5): a sweep group's stored config says the gamma it trained with (format
version 3); version-2 folders, whose configs held the Config's default 0.99, are read as 3 and migrated."""

import json
import pathlib
import shutil

import pytest

from experiments.engine import folder, groups, presets
from experiments.tools import migrate

RESULTS = pathlib.Path(__file__).resolve().parents[1] / "results"


@pytest.mark.parametrize("preset, by_gamma", [("quick", False), ("paper-mdp2", False), ("paper-mdp2", True)])
def test_a_groups_stored_config_names_the_gamma_of_its_rows(preset, by_gamma):
    from experiments.engine.sweep import _resolved

    spec = presets.resolve(preset, group_by_gamma=by_gamma)
    made = groups.make_groups(spec)
    stored = {g["name"]: g for g in _resolved(spec, made)["groups"]}  # what config.json gets
    for g in made:
        gammas = sorted({gamma for gamma, _ in g.rows})
        want = gammas[0] if len(gammas) == 1 else gammas
        assert stored[g.name]["config"]["gamma"] == want == g.stored_config()["gamma"]
        assert g.config.gamma == 0.99  # the Config trained is untouched: each row's gamma is a batch hparam
        assert {k: v for k, v in stored[g.name]["config"].items() if k != "gamma"} == \
            {k: v for k, v in g.stored_config().items() if k != "gamma"}
    assert by_gamma or preset == "quick" or all(isinstance(g["config"]["gamma"], list) for g in stored.values())


def test_every_committed_sweep_folder_stores_the_gamma_it_trained_with():
    for kind, path in migrate.result_folders(str(RESULTS)):
        if kind == "sweep":
            cfg = folder.read_config(path)
            assert cfg["format_version"] == folder.FORMAT_VERSION == 3
            for g in cfg["groups"]:
                assert g["config"]["gamma"] == folder.trained_gamma(g["rows"]), (path, g["name"])
    ppo = {g["name"]: g for g in folder.read_config(str(RESULTS / "paper-mdp2"))["groups"]}["ppo_mdp2_c1-1_gamma0.7"]
    assert ppo["config"]["gamma"] == 0.7  # stored 0.99 before


def _as_version_2(tmp_path) -> pathlib.Path:
    """A copy of a committed sweep folder as version 2 wrote it: gamma 0.99 in every group's config."""
    dst = tmp_path / "v2"
    shutil.copytree(RESULTS / "paper-mdp2-onpolicy-lr1e-3", dst, ignore=shutil.ignore_patterns("figures"))
    for p in [dst / "config.json", *dst.glob("groups/*/done.json")]:
        data = json.loads(p.read_text())
        data["format_version"] = 2
        for g in data.get("groups", []):
            g["config"]["gamma"] = 0.99
        p.write_text(json.dumps(data, indent=1))
    return dst


def test_a_version_2_folder_reads_as_3_and_migrates_changing_only_gamma_and_version(tmp_path):
    v2 = _as_version_2(tmp_path)
    old = json.loads((v2 / "config.json").read_text())
    assert {g["config"]["gamma"] for g in old["groups"]} == {0.99} != {g[0] for g in old["groups"][0]["rows"]}
    read = folder.read_config(str(v2))  # read as version 3 without a rewrite
    committed = folder.read_config(str(RESULTS / "paper-mdp2-onpolicy-lr1e-3"))
    assert read["groups"] == committed["groups"]
    from temporl_jax.agents import checkpoint, get_algorithm

    rerun = dict(committed, groups=[dict(g, config=checkpoint.stored_config(get_algorithm(g["algo"]).Config,
                                                                            g["config"])) for g in committed["groups"]])
    assert folder.config_differences(read, rerun) == []  # a rerun of the sweep continues the folder
    assert all(d.endswith(".config.gamma") for d in folder.config_differences(old, rerun))  # (unread: it would not)
    for g in committed["groups"]:
        folder.read_done(folder.group_dir(str(v2), g["name"]))  # done.json of version 2 reads too

    assert migrate.migrate(str(v2), log=lambda *_: None) == 1 + len(old["groups"])  # config.json + done.json's
    new = json.loads((v2 / "config.json").read_text())
    assert list(new) == list(old) and new["format_version"] == 3
    for og, ng in zip(old["groups"], new["groups"]):
        assert ng["config"]["gamma"] == folder.trained_gamma(og["rows"])
        assert dict(ng, config=None) == dict(og, config=None)
        assert {k: v for k, v in ng["config"].items() if k != "gamma"} == \
            {k: v for k, v in og["config"].items() if k != "gamma"}
    assert {k: v for k, v in new.items() if k not in ("groups", "format_version")} == \
        {k: v for k, v in old.items() if k not in ("groups", "format_version")}
    assert migrate.migrate(str(v2), log=lambda *_: None) == 0  # twice changes nothing


def test_a_group_of_several_gammas_stores_their_list():
    assert folder.trained_gamma([(0.7, 0), (0.7, 1)]) == 0.7
    assert folder.trained_gamma([[0.9, 0], [0.7, 0], [0.9, 1]]) == [0.9, 0.7]  # in row order
    entry = {"name": "g", "rows": [[0.8, 0], [0.9, 0]], "config": {"gamma": 0.99, "tau": 0.005}}
    assert folder.with_trained_gamma(entry) == {"name": "g", "rows": [[0.8, 0], [0.9, 0]],
                                               "config": {"gamma": [0.8, 0.9], "tau": 0.005}}
    assert entry["config"]["gamma"] == 0.99  # (a new entry; the one read is left as it was)


@pytest.mark.parametrize("version", [None, 1, 4, True, "3"])
def test_another_version_is_refused_naming_both(tmp_path, version):
    p = tmp_path / "done.json"
    p.write_text(json.dumps({"rows": [], "format_version": version}))
    with pytest.raises(folder.FormatError, match=rf"format_version {version!r}, this code reads 2 or 3 "):
        folder.read_versioned(str(p), "finished group (done.json)")
