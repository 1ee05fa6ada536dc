"""Collect a small multi-snapshot dataset, then read it back the way a model trainer does.

.venv/bin/python examples/collect_dataset.py            # ~1 minute on 2 cores
.venv/bin/mbrl-gym collect --task cartpole-swingup      # the paper-scale version (5 x 100 episodes)
"""

from __future__ import annotations

import argparse

from mbrl_gym.data import CollectConfig, collect, load_episodes


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="cartpole-swingup")
    parser.add_argument("--timesteps", type=int, default=5_000, help="SAC training steps")
    parser.add_argument("--snapshots", type=int, default=3)
    parser.add_argument("--episodes", type=int, default=4, help="rollout episodes per snapshot (at least 2)")
    parser.add_argument("--seconds", type=float, default=2.0, help="episode length in s")
    parser.add_argument("--learning-starts", type=int, default=500, help="SAC's random steps before learning")
    parser.add_argument("--out", default="runs/examples/collect-cartpole")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)

    config = CollectConfig(
        task=args.task,
        algo="sac",
        total_timesteps=args.timesteps,
        n_snapshots=args.snapshots,
        episodes_per_snapshot=args.episodes,
        time_limit_s=args.seconds,  # 200-step episodes at dm_control's 0.01 s control step
        hyperparams={"learning_starts": args.learning_starts},
    )
    result = collect(config, args.out, progress=not args.no_progress)  # rerun: resumes, or returns at once

    data = load_episodes(result.out_dir)
    print(data)
    train, test = data.split()  # the split stored with the dataset: 80/20 by episode, per snapshot
    windows = train.windows(horizon=5, subsample=2)  # 5 model steps of 0.02 s: 6 observations each
    batch = windows.sample(64, rng=0)
    print("observations", batch.observations.shape, "actions", batch.actions.shape, "states", batch.states.shape)
    print("model step", data.model_dt(2), "s;", len(windows), "training windows;", len(test), "test episodes")
    return {"out_dir": result.out_dir, "episodes": len(data), "train": len(train), "test": len(test)}


if __name__ == "__main__":
    main()
