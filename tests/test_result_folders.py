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
    assert kinds == {"sweep", "robust", "baselines"} and len(FOLDERS) >= 8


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
        pattern = ("policies", "*.json") if kind == "robust" else ("runs", "*", "*.json")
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
