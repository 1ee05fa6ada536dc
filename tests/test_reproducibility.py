"""Two fresh processes with the same seed and thread count produce the same pipeline, bit for bit.

What is reproducible (docs/results.md): every stage is seeded, so on the same package versions, the same kind
of CPU and the same thread count the dataset, the model's weights and every score repeat exactly. This runs the
quick demo (collection -> true-model planning -> the agent's trainings and MPC episodes) twice, each in its
own interpreter, and compares everything it wrote that is not a timing.
"""

import json
import os
import subprocess
import sys

import h5py
import numpy as np
import pytest
import torch


def _run_quick_demo(out):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    command = [sys.executable, "-m", "mbrl_gym.cli", "demo", "--quick", "--threads", "1", "--no-progress"]
    result = subprocess.run(
        [*command, "--out", str(out)], env=env, capture_output=True, text=True, timeout=600, check=False
    )
    assert result.returncode == 0, result.stderr[-3000:]
    return json.loads((out / "summary.json").read_text())


def _without_timings(summary):
    drop = {"timings_s", "replan_time_s_median", "replan_time_s", "model"}  # model: the run folder's path

    def clean(value):
        if isinstance(value, dict):
            return {k: clean(v) for k, v in value.items() if k not in drop}
        if isinstance(value, list):
            return [clean(v) for v in value]
        return value

    return clean(summary)


def _datasets(out):
    arrays = {}
    for path in sorted((out / "data").rglob("*.hdf5")):
        rel = path.relative_to(out)

        def keep(name, item, rel=rel):
            if isinstance(item, h5py.Dataset):
                arrays[f"{rel}:{name}"] = item[()]

        with h5py.File(path, "r") as handle:
            handle.visititems(keep)
    return arrays


@pytest.mark.slow
def test_the_quick_demo_repeats_bit_for_bit_in_two_fresh_processes(tmp_path):
    first = _run_quick_demo(tmp_path / "a")
    second = _run_quick_demo(tmp_path / "b")
    assert _without_timings(first) == _without_timings(second)
    assert first["machine"]["torch_threads"] == 1

    data_a, data_b = _datasets(tmp_path / "a"), _datasets(tmp_path / "b")
    assert data_a and data_a.keys() == data_b.keys()
    for key, value in data_a.items():
        np.testing.assert_array_equal(value, data_b[key], err_msg=key)

    models_a = sorted((tmp_path / "a" / "agent" / "rounds").rglob("model.pt"))
    # The offline model, then one per round of the loop but the last (nothing is trained after the last episode).
    assert len(models_a) == len(first["rounds"])
    for path in models_a:
        weights_a = torch.load(path, map_location="cpu", weights_only=False)["state_dict"]
        other = tmp_path / "b" / path.relative_to(tmp_path / "a")
        weights_b = torch.load(other, map_location="cpu", weights_only=False)["state_dict"]
        assert weights_a.keys() == weights_b.keys()
        for name, tensor in weights_a.items():
            assert torch.equal(tensor, weights_b[name]), f"{path}: {name}"
