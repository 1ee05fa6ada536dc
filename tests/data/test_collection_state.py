"""A collection's progress record: the layout existing folders hold, corrupt files, where the dataset is."""

import json

import pytest

from mbrl_gym.data import CollectionState, collection_dataset_path
from mbrl_gym.data.collection_state import Checkpoint, CollectedSnapshot, collection_folder

# progress.json as the collection wrote it before CollectionState (a finished SAC collection, abridged).
LEGACY = {
    "checkpoint": {"replay_buffer": "checkpoint/replay_buffer_1.pkl", "state": "checkpoint/state_1.pkl"},
    "dataset_path": "minari/mbrl_gym/cartpole-swingup-sac-v0",
    "format_version": 1,
    "hyperparameters": {"batch_size": 16, "policy_kwargs": {"net_arch": [16, 16], "use_sde": False}},
    "snapshots": [
        {
            "index": 0,
            "mean_return": 0.07417,
            "mean_score": 7.417,
            "n_episodes": 1,
            "path": "snapshots/snapshot_0.zip",
            "timestep": 10,
            "wall_s": 5.267651283000305,
        },
        {
            "index": 1,
            "mean_return": float("nan"),
            "mean_score": float("nan"),
            "n_episodes": 0,
            "path": "snapshots/snapshot_1.zip",
            "timestep": 110,
            "wall_s": 2.004181416001302,
        },
    ],
    "training_stream_path": "minari/mbrl_gym/cartpole-swingup-sac-training-v0",
}


def test_a_progress_file_of_the_previous_layout_reads_and_writes_back_unchanged(tmp_path):
    (tmp_path / "progress.json").write_text(json.dumps(LEGACY, indent=2, sort_keys=True) + "\n")
    folder = collection_folder(tmp_path)
    state = CollectionState.read(folder)
    assert [s.timestep for s in state.snapshots] == [10, 110]
    assert isinstance(state.snapshots[0], CollectedSnapshot) and state.snapshots[0].wall_s == 5.267651283000305
    assert state.checkpoint == Checkpoint("checkpoint/state_1.pkl", "checkpoint/replay_buffer_1.pkl")
    before = (tmp_path / "progress.json").read_text()
    state.write(folder)
    assert (tmp_path / "progress.json").read_text() == before


def test_a_fresh_state_has_the_keys_a_new_collection_always_wrote(tmp_path):
    assert CollectionState().to_dict() == {
        "format_version": 1,
        "snapshots": [],
        "checkpoint": None,
        "dataset_path": None,
    }
    on_policy = CollectionState(checkpoint=Checkpoint("checkpoint/state_0.pkl"))
    assert on_policy.to_dict()["checkpoint"] == {"state": "checkpoint/state_0.pkl"}
    assert on_policy.checkpoint is not None and on_policy.checkpoint.files() == ["checkpoint/state_0.pkl"]
    assert CollectionState.read(collection_folder(tmp_path)) == CollectionState()  # no progress.json yet


@pytest.mark.parametrize(
    "text, reason",
    [
        ('{"snapshots": [', r"JSONDecodeError: "),
        ("[1, 2]", r"a collection's progress record is a JSON object, got list"),
        ('{"format_version": 7}', r"format_version 7; this mbrl_gym reads format 1"),
        ('{"snapshots": [{"index": 0}]}', r"a CollectedSnapshot record has the fields \[.*wall_s'\], got \['index'\]"),
    ],
)
def test_a_corrupt_progress_file_is_named_with_what_to_do(tmp_path, text, reason):
    (tmp_path / "progress.json").write_text(text)
    with pytest.raises(
        ValueError, match=rf"progress.json is corrupt \({reason}.*\); delete .* to start the collection over"
    ):
        CollectionState.read(collection_folder(tmp_path))


def test_the_dataset_of_a_collection_folder_is_found_through_its_progress(tmp_path):
    assert collection_dataset_path(tmp_path) is None  # not a collection
    (tmp_path / "progress.json").write_text(json.dumps(LEGACY))
    assert collection_dataset_path(tmp_path) == tmp_path / "minari/mbrl_gym/cartpole-swingup-sac-v0"
    (tmp_path / "progress.json").write_text(json.dumps({**LEGACY, "dataset_path": None}))
    with pytest.raises(ValueError, match="is a collection that has not finished writing its dataset; rerun collect"):
        collection_dataset_path(tmp_path)


def test_collection_config_is_what_the_folder_was_started_with(tmp_path):
    from mbrl_gym.data import CollectConfig, collection_config

    assert collection_config(tmp_path) is None
    config = CollectConfig(task="cartpole-swingup", total_timesteps=100)
    (tmp_path / "config.json").write_text(config.to_json())
    assert CollectConfig.from_dict(collection_config(tmp_path)) == config
    (tmp_path / "config.json").write_text("{")
    with pytest.raises(ValueError, match="config.json is corrupt"):
        collection_config(tmp_path)
