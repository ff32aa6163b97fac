"""The published numbers we compare against (Capuano et al., SPIE 2023).

Source: the shared spec's PHYSICS.md section 11 (the paper's tables). Every
figure is the median over 5 seeds of the 25-test-episode means of a
deterministic policy after 700k environment steps, on terminal-state
metrics; an IQR is given where the paper gives one (None otherwise).

MDP-1 is labelled (c1, c2) = (0.1, 1) in the paper, but the reference
training script passed the coefficients under a key the environment never
read, so those runs used the default c = (1, 1) (PHYSICS.md section 10).
We therefore list them under c = (1, 1), beside our c = (1, 1) rows.
"""

from __future__ import annotations

from typing import NamedTuple, Optional

# The paper's tables list PPO, TRPO, SAC: our tables keep that order (other algorithms after them).
ALGO_ORDER = ("ppo", "trpo", "sac")

# The best the model allows at B = 2 (PHYSICS.md section 12), for reference lines.
X_STAR = 0.8697
X_STAR_FWHM_PS = 1.556
X_STAR_L1 = 3.224
X_TARGET = 0.856  # the paper's SAC x_T (0.8559), the "first step" threshold in summaries


class Value(NamedTuple):
    median: float
    iqr: Optional[float] = None


# MDP-2 (physics-informed), gamma = 0.7 only, c = (1, 1):
#   algo -> metric -> Value
MDP2 = {
    0.7: {
        "ppo": {"fwhm_T": Value(3.813, 1.719), "l1_T": Value(31.93), "x_T": Value(0.5689)},
        "trpo": {"fwhm_T": Value(2.581, 1.793), "l1_T": Value(17.89), "x_T": Value(0.8294)},
        "sac": {"fwhm_T": Value(1.615, 0.0396), "l1_T": Value(3.844, 0.43), "x_T": Value(0.8559, 0.0124)},
    },
}

# MDP-1 (shape matching), c = (1, 1) in effect (see the module docstring):
#   gamma -> algo -> metric -> Value (terminal L1 and episode return)
MDP1 = {
    0.7: {
        "ppo": {"l1_T": Value(30.01), "return": Value(46.93)},
        "trpo": {"l1_T": Value(6.147), "return": Value(48.88)},
        "sac": {"l1_T": Value(6.014), "return": Value(48.95)},
    },
    0.8: {
        "ppo": {"l1_T": Value(11.85), "return": Value(48.34)},
        "trpo": {"l1_T": Value(10.23), "return": Value(48.65)},
        "sac": {"l1_T": Value(8.819), "return": Value(48.69)},
    },
    0.9: {
        "ppo": {"l1_T": Value(23.30), "return": Value(47.34)},
        "trpo": {"l1_T": Value(9.291), "return": Value(48.49)},
        "sac": {"l1_T": Value(19.14), "return": Value(47.57)},
    },
}


def published(mdp: int, c1: float, c2: float, gamma: float, algo: str) -> dict:
    """The paper's metrics for one table row ({} when the paper has none)."""
    if (float(c1), float(c2)) != (1.0, 1.0):
        return {}
    table = {1: MDP1, 2: MDP2}.get(int(mdp), {})
    for g, rows in table.items():
        if abs(g - float(gamma)) < 1e-9:
            return dict(rows.get(algo, {}))
    return {}
