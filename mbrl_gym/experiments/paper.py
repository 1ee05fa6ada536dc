"""The paper's published numbers, for the report to print beside ours.

Table 2 (Sec. 7.2) is the paper's only table of results; its other studies are figures, whose values the text
does not give. Its cells are dm_control's reward of an episode, normalised to at most 1000, as 20th percentile,
mean and 80th percentile over the paper's seeds and episodes. The keys are our variant labels of the same arms
(``registry.transfer_label``) and our task ids.
"""

from __future__ import annotations

from mbrl_gym.experiments.registry import transfer_label

PaperCell = tuple[float, float, float]  # (20th percentile, mean, 80th percentile)

# The paper prints the deterministic walk-trained-on-stand mean as "853.5.5"; read here as 853.5.
TABLE_2: dict[str, dict[str, PaperCell]] = {
    transfer_label("deterministic", "walker-stand"): {
        "walker-stand": (820.1, 897.8, 976.4),
        "walker-walk": (787.8, 853.5, 949.5),
        "walker-run": (344.4, 394.6, 446.2),
    },
    transfer_label("stochastic", "walker-stand"): {
        "walker-stand": (468.4, 690.0, 905.5),
        "walker-walk": (296.6, 426.0, 565.6),
        "walker-run": (87.0, 140.9, 190.9),
    },
    transfer_label("deterministic", "walker-walk"): {
        "walker-stand": (890.0, 931.3, 993.2),
        "walker-walk": (822.9, 869.0, 962.3),
        "walker-run": (463.5, 503.6, 563.6),
    },
    transfer_label("stochastic", "walker-walk"): {
        "walker-stand": (685.4, 782.9, 886.3),
        "walker-walk": (672.8, 750.2, 930.6),
        "walker-run": (212.5, 300.7, 411.5),
    },
    transfer_label("deterministic", "walker-run"): {
        "walker-stand": (799.7, 865.2, 985.5),
        "walker-walk": (817.7, 839.9, 954.5),
        "walker-run": (422.7, 464.6, 559.7),
    },
    transfer_label("stochastic", "walker-run"): {
        "walker-stand": (334.2, 668.9, 909.7),
        "walker-walk": (70.5, 328.1, 595.5),
        "walker-run": (53.7, 158.0, 268.3),
    },
    "true model": {
        "walker-stand": (927.7, 967.6, 994.8),
        "walker-walk": (883.8, 920.9, 965.8),
        "walker-run": (563.1, 590.4, 634.0),
    },
}

# Per experiment name: the paper's table of the same study and where it is.
PAPER_RESULTS: dict[str, tuple[str, dict[str, dict[str, PaperCell]]]] = {"task-transfer": ("Table 2", TABLE_2)}
