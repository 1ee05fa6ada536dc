"""Refit cartpole-swingup students on labels that earlier distillation runs saved: no teacher calls.

.venv/bin/python examples/distill_refit.py --labels runs/dev/distill-cartpole/distill:0 \
    runs/dev/distill-dart-n03/distill:0 --out runs/dev/refit-clean-and-noisy

Every ``--labels FOLDER[:ITERATIONS]`` names a ``distill`` run folder (``--out``/distill of
``examples/distill_cartpole.py``) and which of its finished iterations' labelled states to take (comma-separated,
default all); all of them must come from the same teacher for the result to mean anything (the script
checks that the folders were made for the same env, not who labelled them). The states are the ``initial`` data
of a ``distill`` run without DAgger (``--candidates`` students, ranked on the usual selection seeds), and the kept
student then plays ``--episodes`` held-out episodes from the reset seeds ``examples/distill_cartpole.py`` scores
on (5000, 5001, ...), so its scores compare with that script's teacher scores. Each fit of 2000 states for 200
epochs takes ~25 s on one core. ``--out``/results.json holds the inputs and the scores.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import mbrl_gym  # noqa: F401  (registers the environments)
from mbrl_gym.agents.distill import DistillConfig, distill
from mbrl_gym.common.io import atomic_write_json
from mbrl_gym.data.rollout import record_episode

EVAL_SEED = 5_000  # examples/distill_cartpole.py's evaluation seeds


def labels_of(spec: str) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """The labelled states of ``FOLDER[:I,J,...]`` (a distill run folder and some of its finished iterations)."""
    folder, _, which = spec.partition(":")
    root = Path(folder)
    config = root / "config.json"
    if not config.is_file():
        raise SystemExit(f"{folder} is not a distill run folder (no config.json): give the --out/distill folder")
    finished = sorted(int(p.name) for p in (root / "iterations").iterdir() if (p / "data.npz").is_file())
    chosen = [int(i) for i in which.split(",")] if which else finished
    missing = sorted(set(chosen) - set(finished))
    if missing:
        raise SystemExit(f"{folder} has no finished iteration(s) {missing}; it has {finished}")
    parts = [np.load(root / "iterations" / f"{i:03d}" / "data.npz") for i in chosen]
    observations = np.concatenate([p["observations"] for p in parts])
    actions = np.concatenate([p["actions"] for p in parts])
    env = json.loads(config.read_text())["env"]
    return observations, actions, {"folder": folder, "iterations": chosen, "states": len(observations), "env": env}


def play(policy: Any, env: gym.Env, seed: int) -> float:
    """The score of one episode of ``policy`` from ``reset(seed)``."""
    return float(record_episode(policy, env, seed, deterministic=True).metadata["score"])


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--labels", nargs="+", required=True, help="FOLDER[:ITERATIONS] of earlier distill runs")
    parser.add_argument("--out", required=True, help="folder for results.json")
    parser.add_argument("--candidates", type=int, default=4, help="students fitted, the best one kept")
    parser.add_argument("--epochs", type=int, default=200)
    parser.add_argument("--hidden", type=int, nargs="+", default=[256, 256], help="the student's hidden widths")
    parser.add_argument("--selection-episodes", type=int, default=5, help="episodes that rank the candidates")
    parser.add_argument("--episodes", type=int, default=10, help="held-out episodes of the kept student")
    parser.add_argument("--seed", type=int, default=0, help="the students' weights and minibatches")
    args = parser.parse_args(argv)

    envs = set()
    sources = []
    observations, actions = [], []
    for spec in args.labels:
        obs, act, source = labels_of(spec)
        envs.add(json.dumps(source.pop("env"), sort_keys=True))
        observations.append(obs)
        actions.append(act)
        sources.append(source)
    if len(envs) > 1:
        raise SystemExit("the --labels folders were made for different envs; refit on one env's labels")

    def make_env() -> gym.Env:
        return gym.make("mbrl_gym/cartpole-swingup-v0", control_timestep=0.01, time_limit_s=10.0)

    config = DistillConfig(
        iterations=0,
        epochs=args.epochs,
        hidden_sizes=tuple(args.hidden),
        candidates=args.candidates,
        eval_episodes=args.selection_episodes,
        timing_observations=0,
        seed=args.seed,
    )
    initial = (np.concatenate(observations), np.concatenate(actions))
    # No teacher is asked: iteration 0 fits the given labels and there are no DAgger iterations or timings.
    result = distill(None, make_env(), config, initial=initial, progress=False)  # type: ignore[arg-type]
    env = make_env()
    scores = [play(result.model, env, EVAL_SEED + k) for k in range(args.episodes)]
    row = result.history[0]
    report = {
        "labels": sources,
        "distill_config": config.to_dict(),
        "candidate_scores": row["candidate_scores"],
        "candidate": row["candidate"],
        "bc_loss": row["bc_loss"],
        "heldout_seeds": [EVAL_SEED + k for k in range(args.episodes)],
        "heldout_scores": scores,
        "heldout_mean": float(np.mean(scores)) if scores else None,
    }
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out / "results.json", report)
    print(json.dumps(report, indent=2))
    return report


if __name__ == "__main__":
    main()
