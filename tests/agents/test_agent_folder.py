import gymnasium as gym
import numpy as np
import pytest

from mbrl_gym.agents.agent_folder import MODEL_FILE, AgentFolder, DatasetInfo, is_own
from mbrl_gym.data import load_episodes
from mbrl_gym.data.episode import Episode
from mbrl_gym.envs.task_spec import get_task_spec

TASK = "cartpole-swingup"
RECORD = {"agent": {"task": TASK, "seed": 0}, "init_dataset": None, "control_dt": 0.01}


def episode(index: int, steps: int = 5, **metadata) -> Episode:
    spec = get_task_spec(TASK)
    rng = np.random.default_rng(index)
    truncations = np.zeros(steps, dtype=bool)
    truncations[-1] = True
    return Episode(
        observations=rng.normal(size=(steps + 1, spec.obs_dim)).astype(np.float32),
        actions=rng.uniform(-1, 1, size=(steps, spec.action_dim)).astype(np.float32),
        rewards=rng.uniform(size=steps),
        terminations=np.zeros(steps, dtype=bool),
        truncations=truncations,
        id=index,
        seed=index,
        metadata={"round": 1, **metadata},
    )


def dataset_info() -> DatasetInfo:
    return DatasetInfo(TASK, gym.make(get_task_spec(TASK).env_id), 0.01, RECORD["agent"])


def folder_keeping(root, *indices: int, learns_value: bool = False) -> AgentFolder:
    """A folder claimed for ``RECORD`` that has kept the episodes of ``indices``."""
    folder = AgentFolder(root)
    folder.open(RECORD, learns_value=learns_value)
    for index in indices:
        folder.keep(episode(index))
    return folder


def test_a_new_folder_holds_nothing_and_reads_back_what_was_written(tmp_path):
    folder = AgentFolder(tmp_path / "run")
    saved = folder.open(RECORD, learns_value=False)
    assert saved.episodes == [] and saved.rounds == [] and saved.model_path is None
    kept = [episode(0, source="a dataset"), episode(1, task_score=500.0)]
    for e in kept:
        folder.keep(e)
    folder.write_state([], 5, kept, dataset_info())
    again = AgentFolder(tmp_path / "run").open(RECORD, learns_value=False)
    assert [e.id for e in again.episodes] == [0, 1] and [is_own(e) for e in again.episodes] == [False, True]
    np.testing.assert_array_equal(again.episodes[1].observations, kept[1].observations)
    # The Minari dataset holds every episode; the plot shows the agent's own ones.
    stored = list(load_episodes(tmp_path / "run" / "dataset" / f"mbrl_gym/{TASK}-mpc-agent-v0"))
    assert len(stored) == 2
    assert (tmp_path / "run" / "scores.png").stat().st_size > 0


def test_a_folder_of_another_run_is_refused(tmp_path):
    folder_keeping(tmp_path / "run", 0)
    other = {**RECORD, "agent": {"task": TASK, "seed": 1}}
    with pytest.raises(ValueError, match=r"another config \(agent.seed: 0 -> 1\)"):
        AgentFolder(tmp_path / "run").open(other, learns_value=False)


def test_a_missing_episode_is_named(tmp_path):
    folder_keeping(tmp_path / "run", 0, 2)
    with pytest.raises(ValueError, match=r"episode_000001\.npz.*episode 1 is missing or out of order"):
        AgentFolder(tmp_path / "run").open(RECORD, learns_value=False)


def test_a_finished_round_needs_its_model_and_value(tmp_path):
    folder = folder_keeping(tmp_path / "run", 0, learns_value=True)
    folder.write_state([{"round": 0}], 5, [episode(0)], dataset_info())
    with pytest.raises(ValueError, match=r"round_000.model.model\.pt"):
        AgentFolder(tmp_path / "run").open(RECORD, learns_value=True)
    folder.model_dir(0).mkdir(parents=True)
    (folder.model_dir(0) / MODEL_FILE).write_bytes(b"weights")
    with pytest.raises(ValueError, match=r"round_000.value\.pt"):
        AgentFolder(tmp_path / "run").open(RECORD, learns_value=True)
    saved = AgentFolder(tmp_path / "run").open(RECORD, learns_value=False)
    assert saved.rounds == [{"round": 0}] and saved.model_path == folder.model_dir(0) / MODEL_FILE
