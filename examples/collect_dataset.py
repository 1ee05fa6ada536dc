"""Collect a small multi-snapshot dataset, then read it back the way a model trainer does.

.venv/bin/python examples/collect_dataset.py            # ~1 minute on 2 cores
.venv/bin/mbrl-gym collect --task cartpole-swingup      # the paper-scale version (5 x 100 episodes)
"""

from mbrl_gym.data import CollectConfig, collect, load_episodes

config = CollectConfig(
    task="cartpole-swingup",
    algo="sac",
    total_timesteps=5_000,
    n_snapshots=3,
    episodes_per_snapshot=4,
    time_limit_s=2.0,  # 200-step episodes at dm_control's 0.01 s control step
    hyperparams={"learning_starts": 500},
)
result = collect(config, "runs/examples/collect-cartpole")  # rerun: resumes, or returns at once

data = load_episodes(result.out_dir)
print(data)
train, test = data.split()  # the split stored with the dataset: 80/20 by episode, per snapshot
windows = train.windows(horizon=5, subsample=2)  # 5 model steps of 0.02 s: 6 observations each
batch = windows.sample(64, rng=0)
print("observations", batch.observations.shape, "actions", batch.actions.shape, "states", batch.states.shape)
print("model step", data.model_dt(2), "s;", len(windows), "training windows;", len(test), "test episodes")
