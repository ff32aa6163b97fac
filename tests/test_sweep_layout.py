"""How a sweep is cut into groups: one per gamma (``--group-by-gamma``), and a
preset's extra blocks (the MDP-1 table's written coefficients)."""

import json

import numpy as np
import pytest

from experiments.engine import presets, sweep
from experiments.engine.folder import read_csv

TINY = dict(algos=("ppo",), gammas=(0.7, 0.9), seeds=(0,), steps=400, eval_every=200, eval_episodes=2,
            agent={"ppo": {"hidden": (8, 8), "n_steps": 50, "batch_size": 100, "n_epochs": 1}})


def test_group_by_gamma_cuts_each_group_into_its_gammas_first_gamma_first():
    whole = sweep.make_groups(presets.resolve("paper-mdp2"))
    split = sweep.make_groups(presets.resolve("paper-mdp2", group_by_gamma=True))
    assert [g.name for g in split] == [f"{a}_mdp2_c1-1_gamma{g}" for g in ("0.7", "0.8", "0.9")
                                       for a in ("ppo", "trpo", "sac")]
    for g in split:
        (w,) = [w for w in whole if w.algo == g.algo]
        gamma = g.rows[0][0]
        assert g.rows == [r for r in w.rows if r[0] == gamma] and len(g.rows) == 5
        assert g.config == w.config and g.env_kwargs == w.env_kwargs
    # The layout is part of the folder's config, absent when off (older folders read the same).
    assert "group_by_gamma" not in presets.resolve("paper-mdp2").to_json()
    assert presets.resolve("paper-mdp2", group_by_gamma=True).to_json()["group_by_gamma"] is True
    args = sweep.build_parser().parse_args(["--preset", "paper-mdp2", "--group-by-gamma"])
    assert sweep.overrides_from_args(args)["group_by_gamma"] is True
    with pytest.raises(ValueError, match="group_by_gamma must be True or False, got 'yes'"):
        presets.resolve("paper-mdp2", group_by_gamma="yes")


def test_paper_mdp1_adds_the_written_coefficients_for_sac_at_gamma_0_7():
    spec = presets.resolve("paper-mdp1", group_by_gamma=True)
    groups = sweep.make_groups(spec)
    assert len(groups) == 11 and len({g.name for g in groups}) == 11
    extra = [(g.algo, g.c1, g.c2, [r[0] for r in g.rows]) for g in groups if (g.c1, g.c2) != (1.0, 1.0)]
    assert extra == [("sac", 0.1, 1.0, [0.7] * 5), ("sac", 0.0, 1.0, [0.7] * 5)]
    assert [g.rows[0][0] for g in groups] == sorted(g.rows[0][0] for g in groups)  # gamma 0.7 lands first
    (sac,) = [g for g in groups if g.name == "sac_mdp1_c1-1_gamma0.7"]
    assert all(g.config == sac.config for g in groups if g.algo == "sac")
    assert [g.env_kwargs["reward_coefficients"] for g in groups[3:5]] == [[0.1, 1.0], [0.0, 1.0]]
    # Grid overrides change the main grid; the extra block keeps its own axes.
    small = sweep.make_groups(presets.resolve("paper-mdp1", algos=("ppo",), gammas=(0.9,), steps=20_000))
    assert [g.name for g in small] == ["ppo_mdp1_c1-1", "sac_mdp1_c0.1-1", "sac_mdp1_c0-1"]
    assert {g.config.total_timesteps for g in small} == {20_000}
    with pytest.raises(ValueError, match=r"extra block 0: coefficients \[\(0.0, 1.0\)\] are already in the grid"):
        presets.resolve("paper-mdp1", coefs=((1.0, 1.0), (0.0, 1.0)))
    assert "and ['sac'] x c [[0.1, 1.0], [0.0, 1.0]] x gammas [0.7]" in sweep.describe(spec)


def test_extra_blocks_are_checked(monkeypatch):
    bad = dict(presets.PRESETS["paper-mdp1"], extra=({"algos": ("sac",), "coefs": ((0.5, 1.0),)},))
    monkeypatch.setitem(presets.PRESETS, "bad-extra", bad)
    with pytest.raises(ValueError, match=r"extra block 0 needs exactly the keys \['algos', 'coefs', 'gammas'\]"):
        presets.resolve("bad-extra")
    bad = dict(bad, extra=({"algos": ("sac",), "coefs": ((0.5, 1.0),), "gammas": (1.5,)},))
    monkeypatch.setitem(presets.PRESETS, "bad-extra", bad)
    with pytest.raises(ValueError, match="gamma"):
        presets.resolve("bad-extra")


@pytest.mark.slow  # two tiny sweeps, ~1.5-3 min; the layout's names and refusals are tested above
def test_a_folder_split_by_gamma_holds_the_same_runs_as_one_that_is_not(tmp_path):
    """Cutting a group by gamma changes which runs share a jitted batch, not
    what a run computes: its CSV agrees to float32 rounding (the batch size is
    an XLA shape, so summation order may differ), and the summary has the same rows."""
    whole, split = tmp_path / "whole", tmp_path / "split"
    sweep.run_sweep(presets.resolve("quick", **TINY), str(whole), progress=False, report=False, log=lambda *_: None)
    rows = sweep.run_sweep(presets.resolve("quick", **TINY, group_by_gamma=True), str(split), progress=False,
                           report=False, log=lambda *_: None)
    assert [r["group"] for r in rows] == ["ppo_mdp2_c1-1_gamma0.7", "ppo_mdp2_c1-1_gamma0.9"]
    for gamma in ("0.7", "0.9"):
        a = read_csv(str(whole / "groups" / "ppo_mdp2_c1-1" / "runs" / f"gamma{gamma}_seed0.csv"))
        b = read_csv(str(split / "groups" / f"ppo_mdp2_c1-1_gamma{gamma}" / "runs" / f"gamma{gamma}_seed0.csv"))
        assert set(a) == set(b)
        for k in a:
            np.testing.assert_allclose(b[k], a[k], rtol=2e-4, atol=1e-5, err_msg=k)
    ra, rb = (json.loads((d / "summary.json").read_text()) for d in (whole, split))
    assert [(r["algo"], r["gamma"], r["seeds"]) for r in ra] == [(r["algo"], r["gamma"], r["seeds"]) for r in rb]
    # The layout is part of the folder: a rerun without it is another sweep.
    with pytest.raises(ValueError, match=r"differing in \['group_by_gamma'\]"):
        sweep.run_sweep(presets.resolve("quick", **TINY), str(split), progress=False, report=False)
