import json
import os
import subprocess

import pytest

from mbrl_gym.common.run_folder import RunFolder, comparable, config_differences


def test_differences_name_every_leaf_by_its_dotted_path():
    before = {"a": 1, "b": {"c": 2, "d": [1, 2]}, "gone": 0}
    after = {"a": 1, "b": {"c": 3, "d": [1, 2]}, "new": "x"}
    assert config_differences(before, after) == ["b.c: 2 -> 3", "gone: 0 -> None", "new: None -> 'x'"]
    assert config_differences(before, before) == []


def test_claim_records_the_config_then_accepts_the_same_one(tmp_path):
    folder = RunFolder(tmp_path / "run", "collection")
    assert folder.claim({"task": "cartpole-swingup", "steps": (1, 2)}) is True
    assert json.loads((tmp_path / "run" / "config.json").read_text()) == {"task": "cartpole-swingup", "steps": [1, 2]}
    assert folder.claim({"task": "cartpole-swingup", "steps": (1, 2)}) is False


def test_claim_refuses_another_config_naming_the_fields(tmp_path):
    folder = RunFolder(tmp_path, "evaluation", remedy="use a new --out folder")
    folder.claim({"task": "cartpole-swingup", "planner": {"horizon_s": 1.0}, "versions": {"torch": "1"}})
    with pytest.raises(
        ValueError,
        match=r"3 episodes of an evaluation with another config \(planner.horizon_s: 1.0 -> 2.0\); use a new --out",
    ):
        folder.claim(
            {"task": "cartpole-swingup", "planner": {"horizon_s": 2.0}, "versions": {"torch": "2"}},
            results="3 episodes",
        )


def test_versions_and_the_machine_are_not_compared_and_are_rewritten(tmp_path):
    folder = RunFolder(tmp_path, "evaluation")
    folder.claim({"seed": 0, "versions": {"torch": "1"}, "machine": {"cores": 2}})
    folder.claim({"seed": 0, "versions": {"torch": "2"}, "machine": {"cores": 8}})
    assert folder.saved_config()["versions"] == {"torch": "2"}


def test_a_folder_without_results_is_taken_over(tmp_path):
    folder = RunFolder(tmp_path, "evaluation")
    folder.claim({"seed": 0})
    assert folder.claim({"seed": 1}, has_results=False) is False
    assert folder.saved_config() == {"seed": 1}


def test_compared_leaves_out_what_a_rerun_may_change(tmp_path):
    folder = RunFolder(tmp_path, "evaluation")

    def compared(record):
        return {k: v for k, v in comparable(record).items() if k != "n_threads"}

    folder.claim({"seed": 0, "n_threads": 1}, compared=compared)
    folder.claim({"seed": 0, "n_threads": 4}, compared=compared)
    with pytest.raises(ValueError, match="seed: 0 -> 1"):
        folder.claim({"seed": 1, "n_threads": 4}, compared=compared)


def test_a_corrupt_state_file_is_named_with_the_remedy(tmp_path):
    folder = RunFolder(tmp_path, "collection")
    (tmp_path / "progress.json").write_text('{"snapshots": [')
    with pytest.raises(
        ValueError,
        match=rf"progress.json is corrupt \(JSONDecodeError: .*\); delete {tmp_path} to start the collection over",
    ):
        folder.read_json("progress.json")
    assert folder.read_json("absent.json", default={}) == {}
    folder.write_json("progress.json", {"snapshots": []})
    assert folder.read_json("progress.json") == {"snapshots": []}


def test_the_folder_cannot_be_a_file(tmp_path):
    (tmp_path / "taken").write_text("")
    with pytest.raises(ValueError, match="is a file"):
        RunFolder(tmp_path / "taken", "collection").claim({})


def test_the_lock_keeps_out_a_live_process_and_takes_over_a_stale_one(tmp_path):
    folder = RunFolder(tmp_path, "collection")
    lock = tmp_path / ".lock"
    with folder.lock():
        assert lock.read_text().strip().isdigit()
    assert not lock.exists()
    other = subprocess.Popen(["sleep", "30"])
    try:
        lock.write_text(str(other.pid))
        with pytest.raises(ValueError, match=rf"in use by another collection process \(pid {other.pid}\)"):
            with folder.lock():
                pass
    finally:
        other.kill()
        other.wait()
    with folder.lock():  # its owner is gone: a stale lock
        assert lock.read_text().strip() != str(other.pid)
    lock.write_text(str(os.getpid()))  # left by a killed run whose pid this process now has (a new container)
    with folder.lock():
        pass


def test_a_corrupt_config_binds_only_a_folder_with_results(tmp_path):
    folder = RunFolder(tmp_path, "evaluation")
    (tmp_path / "config.json").write_text("{not json")
    with pytest.raises(ValueError, match="config.json is corrupt"):
        folder.claim({"seed": 0}, results="2 finished episode(s)")
    assert folder.claim({"seed": 0}, has_results=False) is False  # replaced, not new: a config was there
    assert folder.saved_config() == {"seed": 0}
