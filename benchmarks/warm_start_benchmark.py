"""Does a warm-started training lose ground in its first updates, and does a learning-rate warm-up keep it?

A trained model continues training on its own dataset (the split it was trained and validated on) from a fresh
Adam, once per warm-up length, with the same seed; the held-out trajectory MSE is measured at update 0 and every
``--eval-every`` updates after. The model starts at its best validation, so any rise is the cost of restarting the
optimiser: Adam's first steps move each weight by about the learning rate whatever its gradient.

Run:  .venv/bin/python benchmarks/warm_start_benchmark.py --dataset runs/collect/finger-spin-sac-repeat4-seed0 \
          --model runs/models/finger-spin-det-3x256 [--updates 1000] [--eval-every 100] [--warmups 0 250] \
          [--threads 1] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", required=True, help="the dataset the model was trained on")
    parser.add_argument("--model", required=True, help="a train-model folder or model.pt")
    parser.add_argument("--updates", type=int, default=1000)
    parser.add_argument("--eval-every", type=int, default=100)
    parser.add_argument("--warmups", type=int, nargs="+", default=[0, 250], help="warm-up lengths, updates")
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
    histories = {}
    for warmup in args.warmups:
        training = base.replace(
            n_updates=args.updates, eval_every=args.eval_every, warmup_updates=warmup, seed=args.seed, patience=None
        )
        histories[warmup] = continued(train, test, model, training)
    print(f"held-out {base.trajectory_horizon_s} s trajectory MSE (normalised) of {args.model} trained further:")
    print("| update | " + " | ".join(f"warm-up {w}" for w in args.warmups) + " |")
    print("|---|" + "---|" * len(args.warmups))
    for i, row in enumerate(histories[args.warmups[0]]):
        cells = [histories[w][i] for w in args.warmups]
        text = [f"{c['trajectory_mse']:.4f} (worst member {c['worst_member_trajectory_mse']:.4f})" for c in cells]
        print(f"| {row['update']} | " + " | ".join(text) + " |")
    start = histories[args.warmups[0]][0]["trajectory_mse"]
    for w in args.warmups:
        rows = histories[w][1:]
        peak = max(r["trajectory_mse"] for r in rows)
        best = min(r["trajectory_mse"] for r in rows)
        first_better = next((r["update"] for r in rows if r["trajectory_mse"] < start), math.nan)
        print(
            f"warm-up {w}: worst {peak / start:.3f}x the start, best {best / start:.3f}x, "
            f"first below the start at update {first_better}"
        )
    if args.json:
        Path(args.json).write_text(json.dumps({"args": vars(args), "histories": histories}, indent=1))


if __name__ == "__main__":
    main()
