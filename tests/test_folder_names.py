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
from temporl_jax.runtime.files import inside, plain_name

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


# --------------------------------------------------------------------------- every reader of a folder, fuzzed (#28)

RESULTS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "results")
SWEEP = os.path.join(RESULTS, "paper-mdp2-onpolicy-lr1e-3")  # a small committed sweep folder
KEPT = os.path.join(RESULTS, "robust", "policies", "sac_mdp2_c1-1_gamma0.7.json")
NAMES = st.one_of(
    st.sampled_from(HOSTILE + ["../../../../../../sentinel", "../../../../../../sentinel/x", "/tmp", "~", "ok"]),
    st.text(alphabet=st.sampled_from(list("./\\\0 ab_-~\n")), min_size=0, max_size=30),
    st.text(min_size=190, max_size=260),
)


def _tree(root, skip=()):
    """{path: (size, mtime)} of every file and folder below ``root``, those below ``skip`` left out."""
    out = {}
    for dirpath, dirs, files in os.walk(root):
        dirs[:] = [d for d in dirs if os.path.join(dirpath, d) not in skip]
        for n in dirs + files:
            p = os.path.join(dirpath, n)
            st_ = os.lstat(p)
            out[p] = (st_.st_size, st_.st_mtime_ns)
    return out


def _edit_json(path, edit):
    with open(path) as f:
        data = json.load(f)
    edit(data)
    with open(path, "w") as f:
        json.dump(data, f)


def _hostile_folders(base, name):
    """The folders an attacker hands over, ``name`` put wherever a folder's JSON names a group, run, policy or
    method: a merge source and destination, a sweep folder to report, a robust output with a kept evaluation,
    a baselines output."""
    import shutil

    src, dst = os.path.join(base, "src"), os.path.join(base, "dst")
    _folder(src, [name])
    _folder(dst, [name])
    rep = os.path.join(base, "rep")
    shutil.copytree(SWEEP, rep, ignore=shutil.ignore_patterns("figures", "report.md"))
    _edit_json(os.path.join(rep, "config.json"), lambda c: c["groups"][0].update(name=name))
    _edit_json(os.path.join(rep, "summary.json"), lambda rows: rows[1].update(group=name))
    robust_out = os.path.join(base, "robust")
    os.makedirs(os.path.join(robust_out, "policies"))
    shutil.copy(KEPT, os.path.join(robust_out, "policies", "kept.json"))
    _edit_json(os.path.join(robust_out, "policies", "kept.json"), lambda d: d.update(policy=name, obs=name, group=name))
    bl = os.path.join(base, "baselines")
    os.makedirs(bl)
    shutil.copy(os.path.join(RESULTS, "baselines", "summary.json"), bl)

    def baselines_names(s):
        s["rows"][0].update(method=name, variant=name)
        s["rl_rows"][0].update(policy=name)
    _edit_json(os.path.join(bl, "summary.json"), baselines_names)
    return src, dst, rep, robust_out, bl


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(NAMES)
def test_fuzzed_names_in_folder_json_never_touch_a_path_outside(tmp_path, name):
    """merge, report, robust and baselines on folders whose JSON names groups, runs, policies and methods
    ``name``: each refuses (ValueError naming the file or name) or works, and nothing outside the folders it
    was given changes; a sentinel folder beside them, the names' favourite target, stays as it was."""
    import tempfile

    from experiments.reports import report
    from experiments.studies import baselines, robust
    from temporl_jax.runtime.files import read_json

    sentinel = tmp_path / "sentinel"
    sentinel.mkdir(exist_ok=True)
    (sentinel / "precious.txt").write_text("keep me")
    (tmp_path / "work").mkdir(exist_ok=True)
    base = os.path.join(tempfile.mkdtemp(dir=tmp_path / "work"), "a", "b", "c")
    folders = _hostile_folders(base, name)
    src, dst, rep, robust_out, bl = folders
    before = _tree(str(tmp_path), skip=folders)
    grid = read_json(KEPT)["grid"]
    optimum = read_json(os.path.join(RESULTS, "optimum", "summary.json"))
    calls = [
        lambda: merge.merge([src], dst, log=lambda *_: None),
        lambda: report.write_report(rep, figures=False, test_time=False, log=lambda *_: None),
        lambda: robust.write_results(robust_out, robust.stored_results(robust_out, grid), optimum,
                                     grid["b_integral"], grid["compressor_gdd_ps2"], episodes=grid["episodes"],
                                     command="fuzz", figures=False),
        lambda: baselines.rebuild_report(bl),
    ]
    for call in calls:
        try:
            call()
        except ValueError:  # refused, naming the name (FormatError too)
            pass
    assert _tree(str(tmp_path), skip=folders) == before
    assert sorted(os.listdir(sentinel)) == ["precious.txt"] and (sentinel / "precious.txt").read_text() == "keep me"
