"""Every committed result folder loads through the current format version."""

import glob
import os
import pathlib

import pytest

from experiments.engine import folder
from experiments.tools import migrate

RESULTS = pathlib.Path(__file__).resolve().parents[1] / "results"
FOLDERS = migrate.result_folders(str(RESULTS))


def test_the_committed_folders_are_found():
    kinds = {k for k, _ in FOLDERS}
    assert kinds == {"sweep", "robust", "baselines", "drift"} and len(FOLDERS) >= 9


@pytest.mark.parametrize("kind,path", FOLDERS, ids=[os.path.relpath(p, RESULTS) for _, p in FOLDERS])
def test_folder_loads_at_the_current_version(kind, path):
    assert migrate.migrate(path, write=False, log=lambda *_: None) == 0  # nothing left to migrate
    if kind == "sweep":
        cfg = folder.read_config(path)
        rows = folder.read_summary(path)
        finished = [g["name"] for g in cfg["groups"] if folder.is_finished(path, g["name"])]
        assert finished and {r["group"] for r in rows} <= set(finished)
        for name in finished:
            done = folder.read_done(folder.group_dir(path, name))
            assert len(done["diverged_at"]) == len(done["rows"]) and done["machine"]
        assert all(r["machine"] for r in rows)
    else:
        pattern = {"robust": ("policies", "*.json"), "drift": ("units", "*", "*.json")}.get(kind, ("runs", "*", "*.json"))
        files = glob.glob(os.path.join(path, *pattern))
        assert files and all(folder.read_versioned(p, kind)["format_version"] == folder.FORMAT_VERSION for p in files)


def test_an_older_folder_is_refused_by_name_then_migrated(tmp_path):
    import json
    import shutil

    src = RESULTS / "paper-mdp2-onpolicy-lr1e-3"
    dst = tmp_path / "old"
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("figures"))
    for p in [dst / "config.json", *dst.glob("groups/*/done.json")]:
        data = json.loads(p.read_text())
        data.pop("format_version", None)
        data.pop("diverged_at", None)
        p.write_text(json.dumps(data))
    with pytest.raises(folder.FormatError, match=r"config.json: format_version None, this code reads \d"):
        folder.read_config(str(dst))
    assert migrate.migrate(str(dst), log=lambda *_: None) > 0
    cfg = folder.read_config(str(dst))
    for g in cfg["groups"]:
        ref = folder.read_done(folder.group_dir(str(src), g["name"]))
        assert folder.read_done(folder.group_dir(str(dst), g["name"]))["diverged_at"] == ref["diverged_at"]


def _copy_small(tmp_path):
    import shutil

    dst = tmp_path / "f"
    shutil.copytree(RESULTS / "paper-mdp2-onpolicy-lr1e-3", dst, ignore=shutil.ignore_patterns("figures"))
    return dst


def test_a_truncated_config_done_or_csv_names_the_file(tmp_path, capsys):
    from experiments.reports import report

    dst = _copy_small(tmp_path)
    text = (dst / "config.json").read_text()
    (dst / "config.json").write_text(text[: len(text) // 2])
    with pytest.raises(folder.FormatError, match=r"config.json: not a readable sweep config \(JSONDecodeError"):
        folder.read_config(str(dst))
    with pytest.raises(SystemExit) as e:
        report.main([str(dst), "--no-figures", "--no-test-time"])
    assert e.value.code == 2 and "config.json: not a readable sweep config" in capsys.readouterr().err
    done = next(dst.glob("groups/*/done.json"))
    done.write_text(done.read_text()[:100])
    with pytest.raises(folder.FormatError, match=r"done.json: not a readable finished group"):
        folder.read_done(str(done.parent))
    csv = next(dst.glob("groups/*/runs/*.csv"))
    lines = csv.read_text().splitlines()
    csv.write_text("\n".join(lines[:3] + [lines[3][: len(lines[3]) // 2]]) + "\n")
    with pytest.raises(folder.FormatError, match=r"\.csv, line 4: not a run CSV row"):
        folder.read_csv(str(csv))


def test_a_report_into_a_read_only_folder_is_one_line(tmp_path, capsys):
    import os

    from experiments.reports import report

    dst = _copy_small(tmp_path)
    os.chmod(dst, 0o555)
    try:
        if os.access(dst, os.W_OK):  # root ignores the mode: nothing to test here
            pytest.skip("running as a user who can write anywhere")
        with pytest.raises(SystemExit) as e:
            report.main([str(dst), "--no-figures", "--no-test-time"])
        err = capsys.readouterr().err
        assert e.value.code == 2 and "cannot write the report into" in err and "Traceback" not in err
    finally:
        os.chmod(dst, 0o755)


EXPORTS = sorted(glob.glob(str(RESULTS / "*" / "policies" / "*" / "policy.json")))


def test_the_drift_study_commits_its_policy():
    assert any("drift" in p for p in EXPORTS)


@pytest.mark.parametrize("path", EXPORTS, ids=[os.path.relpath(p, RESULTS) for p in EXPORTS])
def test_a_committed_policy_export_loads_and_corrects_the_pulse(path):
    """A committed export (kilobytes, no replay buffer) is a working policy:
    from a reset of its own env, 10 of its steps bring x close to x* of the
    nominal laser (a random or untrained policy stays far below)."""
    import json

    import jax

    from temporl_jax.agents.loading import load_policy
    from temporl_jax.physics.optimum import x_star_lookup

    policy = load_policy(os.path.dirname(path), 0)
    env, params = policy.env, policy.env_params
    nominal = params.replace(xi_low=None, xi_high=None)
    obs, state = env.reset(jax.random.key(0), nominal)
    x0 = None
    for i in range(10):
        obs, state, _, _, _, info = env.step(jax.random.key(i), state, policy(obs), nominal)
        x0 = float(info["x"]) if x0 is None else x0
    table = json.loads((RESULTS / "optimum" / "summary.json").read_text())
    x_star = float(x_star_lookup(nominal.model, nominal.laser, table=table).x_star)
    assert float(info["x"]) >= 0.9 * x_star > x0, (float(info["x"]), x_star, x0)
