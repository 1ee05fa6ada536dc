"""A tiny collection shared by the data tests: cartpole, 10-step episodes, a few hundred SAC steps."""

import pytest

from mbrl_gym.data import CollectConfig, collect

# 0.5 s episodes at 0.05 s control steps: 10 steps each. Three snapshots of three episodes.
TINY = dict(
    task="cartpole-swingup",
    algo="sac",
    total_timesteps=200,
    n_snapshots=3,
    episodes_per_snapshot=3,
    control_dt=0.05,
    time_limit_s=0.5,
    seed=3,
    hyperparams={"learning_starts": 40, "batch_size": 16, "policy_kwargs": {"net_arch": [16, 16]}},
    log_transitions=True,
)


def tiny_config(**changes) -> CollectConfig:
    return CollectConfig(**{**TINY, **changes})


@pytest.fixture(scope="session")
def tiny_collection(tmp_path_factory):
    """(config, CollectResult) of an uninterrupted tiny collection, written once per test session."""
    out = tmp_path_factory.mktemp("collection") / "run"
    config = tiny_config()
    return config, collect(config, out, progress=False, log=None)


REPEAT = 3  # does not divide the 10-step episodes: each episode's last decision holds for one step


@pytest.fixture(scope="session")
def repeated_collection(tmp_path_factory):
    """(config, CollectResult) of the tiny collection with the agent holding each action for 3 control steps."""
    out = tmp_path_factory.mktemp("repeated") / "run"
    config = tiny_config(action_repeat=REPEAT, hyperparams={**TINY["hyperparams"], "learning_starts": 12})
    return config, collect(config, out, progress=False, log=None)
