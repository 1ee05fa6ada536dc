"""Training update speed: our ``Trainer`` update (plain and fused) against mbrl-lib 0.2.0's
``GaussianMLP.update`` at the same sizes, and fp32 against bf16 at finger's Table 1 size with the
accuracy of both trained models; one run, rounds interleaved, medians and ratios from the same run.

Run:
  .venv/bin/python benchmarks/training_speed_benchmark.py peer --peer-python /tmp/peer-venv/bin/python
  .venv/bin/python benchmarks/training_speed_benchmark.py precision [--updates 40]

``peer``: 5 members x [2 x 128] SiLU, deterministic, batch 256 per member, 1-step loss (mbrl-lib's
``--config a_2h``); the peer's harness (``../shared/peers/mbrl-lib/bench_train.py``, its venv made
by its ``install.sh``) runs as a subprocess in every round, between two timings of ours.
``precision``: 5 x [4 x 512], batch 512, H = 5 on a tiny finger-spin collection (random-policy
snapshots), speed per update interleaved, then the 0.5 s trajectory MSE after the same updates.
Samples = windows x members.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from mbrl_gym.models import ModelConfig, TrainingConfig
from mbrl_gym.models.data import Trajectories
from mbrl_gym.models.trainer import Trainer

# A tiny finger-spin collection: the SAC agent never learns (learning_starts above the timesteps), so both
# snapshots roll out its random initial policy; 8 episodes of 2 s at Table 1's 0.01 s step, split 80/20 by episode.
FINGER_COLLECTION = {
    "task": "finger-spin",
    "algo": "sac",
    "total_timesteps": 400,
    "n_snapshots": 2,
    "episodes_per_snapshot": 4,
    "control_dt": 0.01,
    "time_limit_s": 2.0,
    "hyperparams": {"learning_starts": 1000, "policy_kwargs": {"net_arch": [16, 16]}},
}
PEER_DIR = Path(__file__).resolve().parents[1] / ".." / "shared" / "peers" / "mbrl-lib"


def random_walk(n_episodes: int, steps: int, obs_dim: int, action_dim: int, seed: int) -> Trajectories:
    """Smooth synthetic episodes (the update's speed does not depend on what the numbers are)."""
    rng = np.random.default_rng(seed)
    actions = [rng.uniform(-1, 1, (steps, action_dim)).astype(np.float32) for _ in range(n_episodes)]
    obs = [np.cumsum(rng.normal(0, 0.05, (steps + 1, obs_dim)), 0).astype(np.float32) for _ in range(n_episodes)]
    return Trajectories(obs, actions, 0.01)


def trainer(data: Trajectories, test: Trajectories, hidden: tuple[int, ...], **training) -> Trainer:
    model = ModelConfig(hidden_sizes=hidden, n_members=5, dt=data.dt, activation="silu")
    return Trainer(data, test, model, TrainingConfig(device="cpu", eval_every=10**6, **training))


def time_updates(run: Trainer, horizon: int, n: int) -> float:
    """Seconds per update (sampling, loss, backward, clip, Adam) over ``n`` updates."""
    start = time.perf_counter()
    for _ in range(n):
        run._step(horizon)
        run.update += 1  # _step leaves the count to fit(); the MSE line reports it
    return (time.perf_counter() - start) / n


def peer_samples_per_s(python: str, steps: int, threads: int) -> float:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "train.jsonl"
        command = [python, "bench_train.py", "--config", "a_2h", "--mode", "update", "--repeats", "3"]
        command += ["--steps", str(steps), "--threads", str(threads), "--out", str(out)]
        subprocess.run(command, cwd=PEER_DIR, check=True, capture_output=True, text=True)
        return float(json.loads(out.read_text().splitlines()[-1])["samples_per_s_median"])


def peer(args: argparse.Namespace) -> dict:
    data, test = random_walk(20, 200, 5, 1, 0), random_walk(4, 200, 5, 1, 1)
    variants = {
        "plain": trainer(data, test, (128, 128), batch_size=256),
        "fused": trainer(data, test, (128, 128), batch_size=256, fused_update=True),
    }
    for run in variants.values():
        time_updates(run, 1, 20)  # warm up
    samples = 5 * 256
    rounds: list[dict[str, float]] = []
    for _ in range(args.rounds):
        row = {name: samples / time_updates(run, 1, args.steps) for name, run in variants.items()}
        row["mbrl_lib"] = peer_samples_per_s(args.peer_python, args.steps, args.threads)
        rounds.append(row)
    return summarise("5 x [2 x 128], batch 256, H = 1", rounds, "mbrl_lib")


def summarise(title: str, rounds: list[dict[str, float]], base: str) -> dict:
    medians = {name: statistics.median(r[name] for r in rounds) for name in rounds[0]}
    ratios = {name: statistics.median(r[name] / r[base] for r in rounds) for name in rounds[0] if name != base}
    print(f"{title}; {torch.get_num_threads()} threads; {len(rounds)} interleaved rounds, median samples/s:")
    for name, value in medians.items():
        ratio = f"  {ratios[name]:.2f}x {base}" if name in ratios else ""
        print(f"  {name:10s} {value:10.0f}{ratio}")
    return {"title": title, "rounds": rounds, "median_samples_per_s": medians, f"ratio_to_{base}": ratios}


def finger_data(folder: Path) -> tuple[Trajectories, Trajectories]:
    from mbrl_gym.data import CollectConfig, collect, load_episodes

    config = CollectConfig.from_dict(FINGER_COLLECTION)
    collect(config, folder, progress=False, log=None)
    train, test = load_episodes(folder).split()
    return Trajectories.from_episodes(train), Trajectories.from_episodes(test)


def precision(args: argparse.Namespace) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        data, test = finger_data(Path(tmp) / "finger")
    settings = {"batch_size": 512, "multi_step_horizon": 5, "learning_rate": 5e-4, "seed": 0}
    runs = {p: trainer(data, test, (512,) * 4, precision=p, **settings) for p in ("fp32", "bf16")}
    rounds: list[dict[str, float]] = []
    for _ in range(args.updates // args.steps):
        rounds.append({p: 5 * 512 / time_updates(run, 5, args.steps) for p, run in runs.items()})
    result = summarise("5 x [4 x 512], batch 512, H = 5, finger-spin", rounds, "fp32")
    mse = {p: run._validate(run.update)["trajectory_mse"] for p, run in runs.items()}
    result["trajectory_mse"] = mse
    result["mse_ratio_bf16_to_fp32"] = mse["bf16"] / mse["fp32"]
    print(
        f"  0.5 s trajectory MSE after {runs['fp32'].update} updates: {mse} (bf16/fp32 {mse['bf16'] / mse['fp32']:.3f})"
    )
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("what", choices=["peer", "precision"])
    parser.add_argument("--peer-python", default=sys.executable, help="the python of mbrl-lib's venv")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--steps", type=int, default=200, help="updates per timing (precision: per round)")
    parser.add_argument("--updates", type=int, default=40, help="precision: updates per model in all")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--json")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    result = peer(args) if args.what == "peer" else precision(args)
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
