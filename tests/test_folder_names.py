"""Names read from a results folder's JSON never lead a path outside it.

A sweep folder's config.json names its groups; merge, report and summary turn
those names into paths. A crafted name (``../../victim``) used to make
``experiments.merge`` delete a directory outside the destination and write
the source's files there.
"""

import json
import os

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from experiments.engine import folder, merge
from temporl_jax.files import inside, plain_name

HOSTILE = ["..", ".", "", "../victim", "../../../../victim", "/abs/victim", "a/b", "a\\b", "x\0y", ".hidden",
           " lead", "trail ", "x" * 201, "ok\nnewline"]


def _folder(path, names, done=()):
    os.makedirs(path, exist_ok=True)
    groups = [{"name": n, "algo": "sac"} for n in names]
    with open(os.path.join(path, "config.json"), "w") as f:
        json.dump({"groups": groups, "format_version": folder.FORMAT_VERSION}, f)
    for n in done:  # a finished group, written where its name leads (the attacker's layout)
        g = os.path.join(path, "groups", n)
        os.makedirs(g, exist_ok=True)
        with open(os.path.join(g, "done.json"), "w") as f:
            json.dump({"rows": [], "format_version": folder.FORMAT_VERSION}, f)


def test_traversing_group_name_is_refused_and_nothing_outside_changes(tmp_path):
    victim = tmp_path / "victim_dir"
    victim.mkdir()
    (victim / "precious.txt").write_text("keep me")
    src, dst = tmp_path / "a" / "b" / "src", tmp_path / "a" / "b" / "dst"
    name = "../../../victim_dir"
    _folder(str(src), [name], done=[name])
    _folder(str(dst), [name])
    with pytest.raises(ValueError, match=r"group name '\.\./\.\./\.\./victim_dir' is not a plain name"):
        merge.merge([str(src)], str(dst), log=lambda *_: None)
    assert (victim / "precious.txt").read_text() == "keep me" and sorted(os.listdir(victim)) == ["precious.txt"]
    with pytest.raises(SystemExit) as e:
        merge.main([str(src), "--into", str(dst)])
    assert e.value.code == 2


def test_a_link_planted_in_the_folder_is_refused(tmp_path):
    victim = tmp_path / "victim_dir"
    victim.mkdir()
    (victim / "precious.txt").write_text("keep me")
    src, dst = tmp_path / "src", tmp_path / "dst"
    _folder(str(src), ["g"], done=["g"])
    _folder(str(dst), ["g"])
    (dst / "groups").mkdir()
    os.symlink(victim, dst / "groups" / "g")  # an unfinished 'group' that is a link to elsewhere
    with pytest.raises(ValueError, match="leads outside"):
        merge.merge([str(src)], str(dst), log=lambda *_: None)
    assert sorted(os.listdir(victim)) == ["precious.txt"]


@pytest.mark.parametrize("name", HOSTILE)
def test_plain_name_refuses_hostile_names(name):
    with pytest.raises(ValueError, match="not a plain name"):
        plain_name(name, "group name")


@pytest.mark.parametrize("name", ["sac_mdp2_c1-1_gamma0.7", "ppo_mdp1_c0.1-1", "sac_mdp2_c1-1_randomised-frog"])
def test_plain_name_keeps_the_sweeps_names(name, tmp_path):
    assert plain_name(name) == name
    assert inside(str(tmp_path), "groups", name) == os.path.join(str(tmp_path), "groups", name)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.text(alphabet=st.sampled_from(list("./\\\0 ab_-~\n")), min_size=0, max_size=24))
def test_fuzzed_names_never_leave_the_folder(tmp_path, name):
    """Any name either is refused or gives a path strictly below the folder."""
    root = tmp_path / "root"
    root.mkdir(exist_ok=True)
    try:
        path = inside(str(root), "groups", name)
    except ValueError:
        return
    real = os.path.realpath(path)
    assert real.startswith(os.path.realpath(root) + os.sep) and os.path.basename(path) == name
