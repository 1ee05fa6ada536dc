"""A trained model trained further on its data: does it lose ground in its first updates, and do a learning-rate
warm-up or weight averaging change where it goes?

A trained model continues training on its own dataset (the split it was trained and validated on) from a fresh
Adam, once per arm (``WARMUP:AVERAGING``: ``TrainingConfig.warmup_updates`` and ``weight_averaging``), with the
same seed; the held-out trajectory MSE is measured at update 0 and every ``--eval-every`` updates after. The model
starts at its best validation, so a rise is the cost of restarting the optimiser (Adam's first steps move each
weight by about the learning rate whatever its gradient) or of minibatch noise.

Run:  .venv/bin/python benchmarks/warm_start_benchmark.py --dataset runs/collect/finger-spin-sac-repeat4-seed0 \
          --model runs/models/finger-spin-det-3x256 [--updates 1000] [--eval-every 100] [--arms 0:0 250:0 0:0.99] \
          [--threads 1] [--json out.json]
"""

from __future__ import annotations

import argparse
import math
import statistics
from pathlib import Path

from mbrl_gym.common.io import atomic_write_json
from mbrl_gym.common.threads import configure_threads
from mbrl_gym.data.loader import load_episodes
from mbrl_gym.models import load_model
from mbrl_gym.models.config import TrainingConfig, model_preset
from mbrl_gym.models.data import Trajectories
from mbrl_gym.models.trainer import Trainer


def continued(train, test, model, training: TrainingConfig) -> list[dict]:
    """The validation history of ``model`` trained further on ``train`` with ``training``."""
    fit = Trainer(train, test, model.config, training, warm_start=model).fit(progress=False)
    return [
        {
            "update": row["update"],
            "trajectory_mse": row["trajectory_mse"],
            "worst_member_trajectory_mse": max(row["trajectory_mse_members"]),
        }
        for row in fit.history
    ]


def _arm(text: str) -> tuple[int, float]:
    warmup, _, averaging = text.partition(":")
    try:
        return int(warmup), float(averaging or 0)
    except ValueError:
        raise SystemExit(f"--arms takes WARMUP:AVERAGING, e.g. 250:0 or 0:0.99; got {text!r}") from None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", required=True, help="the dataset the model was trained on")
    parser.add_argument("--model", required=True, help="a train-model folder or model.pt")
    parser.add_argument("--updates", type=int, default=1000)
    parser.add_argument("--eval-every", type=int, default=100)
    parser.add_argument(
        "--arms", nargs="+", default=["0:0", "250:0"], help="WARMUP:AVERAGING per arm (warm-up updates, average decay)"
    )
    parser.add_argument("--seed", type=int, default=1, help="the continued trainings' seed (all alike)")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--json", help="write the histories here")
    args = parser.parse_args()
    configure_threads(args.threads)

    model, meta = load_model(args.model)
    episodes = load_episodes(args.dataset)
    train, test = (Trajectories.from_episodes(part) for part in episodes.split())
    if "training_config" in meta:
        base = TrainingConfig.from_dict(meta["training_config"])
    else:  # models saved before their training config was recorded with them: Table 1's settings
        print("the model does not record its training config: continuing with the task's Table 1 training settings")
        base = model_preset(episodes.info.task, model.config.kind)[1]
    arms = {arm: _arm(arm) for arm in args.arms}
    histories = {}
    for arm, (warmup, averaging) in arms.items():
        training = base.replace(
            n_updates=args.updates,
            eval_every=args.eval_every,
            warmup_updates=warmup,
            weight_averaging=averaging,
            seed=args.seed,
            patience=None,
        )
        histories[arm] = continued(train, test, model, training)
    names = {arm: f"warm-up {w}, averaging {a}" for arm, (w, a) in arms.items()}
    print(f"held-out {base.trajectory_horizon_s} s trajectory MSE (normalised) of {args.model} trained further:")
    print("| update | " + " | ".join(names[arm] for arm in arms) + " |")
    print("|---|" + "---|" * len(arms))
    for i, row in enumerate(histories[args.arms[0]]):
        cells = [histories[arm][i] for arm in arms]
        text = [f"{c['trajectory_mse']:.4f} ({c['worst_member_trajectory_mse']:.3f})" for c in cells]
        print(f"| {row['update']} | " + " | ".join(text) + " |")
    start = histories[args.arms[0]][0]["trajectory_mse"]
    for arm in arms:
        rows = histories[arm][1:]
        values = [r["trajectory_mse"] / start for r in rows]
        first_better = next((r["update"] for r in rows if r["trajectory_mse"] < start), math.nan)
        print(
            f"{names[arm]}: worst {max(values):.3f}x the start, best {min(values):.3f}x, median "
            f"{statistics.median(values):.3f}x, first below the start at update {first_better}"
        )
    if args.json:
        atomic_write_json(Path(args.json), {"args": vars(args), "histories": histories})


if __name__ == "__main__":
    main()
