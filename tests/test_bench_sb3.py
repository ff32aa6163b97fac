"""experiments.bench --sb3 without stable-baselines3, and the JSON merge."""

import importlib.util
import json

import pytest

from experiments.tools import bench


@pytest.mark.skipif(importlib.util.find_spec("stable_baselines3") is not None, reason="stable-baselines3 installed")
def test_sb3_side_by_side_skips_with_a_message(capsys):
    assert bench.bench_sb3() == {}
    assert "stable-baselines3 is not installed" in capsys.readouterr().out


def test_json_merges_into_the_existing_file(tmp_path):
    path = tmp_path / "bench.json"
    path.write_text(json.dumps({"machine": {"jax": "x"}, "mdp2_f32_b64": {"steps_per_s": 1.0}}))
    merged = bench.merge_json(path, {"sb3_side_by_side": {"sac": {}}, "mdp2_f32_b64": {"steps_per_s": 2.0}})
    assert merged == {"machine": {"jax": "x"}, "mdp2_f32_b64": {"steps_per_s": 2.0}, "sb3_side_by_side": {"sac": {}}}
    assert bench.merge_json(tmp_path / "new.json", {"a": 1}) == {"a": 1}


def test_sb3_flag_skips_cleanly(tmp_path, capsys):
    if importlib.util.find_spec("stable_baselines3") is not None:
        pytest.skip("stable-baselines3 installed: the real run is minutes")
    out = tmp_path / "bench.json"
    out.write_text(json.dumps({"keep": 1, "machine": {"jax": "old"}}))
    bench.main(["--no-env", "--sb3", "--json", str(out)])
    data = json.loads(out.read_text())
    assert data["keep"] == 1 and data["machine"] == {"jax": "old"}  # nothing measured, nothing replaced
    assert "skipped the SB3 side-by-side" in capsys.readouterr().out
