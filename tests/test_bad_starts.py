"""experiments.studies.bad_starts: the first-step terminations of MDP-2 and their rescue."""

import json

import pytest

from experiments.studies import bad_starts


def test_bad_start_figures(tmp_path):
    out_file = tmp_path / "bs.json"
    out = bad_starts.main(["--draws", "400", "--max-bad", "12", "--grid", "3",
                           "--json", str(out_file)])
    # rho_0 has std 0.32 per knob, so a clear minority of starts is already past 20 ps
    assert 0.03 < out["bad_fraction"] < 0.3
    assert out["examined"] == 12
    assert 0.0 <= out["rescuable_fraction"] <= 1.0
    q = out["rescue_volume_quantiles"]
    assert 0.0 <= q["q10"] <= q["q50"] <= q["q90"] <= 1.0
    assert json.loads(out_file.read_text())["bad_fraction"] == out["bad_fraction"]


@pytest.mark.parametrize("argv", [["--draws", "0"], ["--grid", "1"], ["--max-bad", "-3"]])
def test_bad_arguments_are_refused(argv, capsys):
    with pytest.raises(SystemExit):
        bad_starts.main(argv)
    assert "must be a positive integer" in capsys.readouterr().err
