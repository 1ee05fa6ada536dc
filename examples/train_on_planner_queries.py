"""Train a model on what the planner asks it, beside a collected dataset.

A planner queries its model on candidates: plans drawn around the one it holds, most of them worse pushes than
any the data took. At states of evaluated episodes this rolls out, in the simulator, the candidates the planner
draws around the plan the episode executed next (Table 1's sampling, ``rank-plans --around taken``'s centre), and
trains the task's Table 1 model on them beside a collected dataset, each a share of every batch
(``train_from_dataset(added=..., added_share=...)``). Each query starts from a state the evaluated episode
reached: the same as a seeded reset, that episode's own actions to the state, then the candidate's actions, all
through the Gym API (tests/test_examples.py checks it). From the true-model planner's episodes that is an oracle's
data, a diagnostic of what the model lacks; from the learned-model planner's own episodes (``evaluate --model``
a learned one) it is a round of DAgger-like data an agent with a seeded, repeatable simulator can gather itself.

    python examples/train_on_planner_queries.py --dataset runs/collect/walker-walk-sac-repeat4-10s-seed0 \\
        --from runs/eval/walker-walk-true-3s-seeds10-19 runs/eval/walker-walk-true-2s-seeds20-39 \\
        --seeds $(seq 10 39) --every 3 --per-state 8 --share 0.5 --updates 12000 \\
        --out runs/models/walker-walk-det-plus-early-candidates --threads 2
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mbrl_gym.common.threads import configure_threads
from mbrl_gym.data.episode import Episode
from mbrl_gym.data.loader import EpisodeDataset
from mbrl_gym.envs import make_dmc_env
from mbrl_gym.evaluation import episode_trajectories, evaluation_episodes
from mbrl_gym.models.fit import train_from_dataset
from mbrl_gym.planning import planner_preset
from mbrl_gym.planning.cem import CEMPlanner
from mbrl_gym.planning.simulator import SimulatorDynamics


def planner_queries(
    folders: list[Path], seeds: list[int], every: int, per_state: int, seed: int = 12345, n_threads: int = 1
) -> EpisodeDataset:
    """Every ``every``-th state of the evaluations' episodes of environment seeds ``seeds``: ``per_state``
    candidates (the centre first) around the actions the episode took next, each rolled out over the planner's
    horizon as one short episode. ``seed`` seeds the candidates."""
    info = evaluation_episodes(*folders).info
    assert info.task is not None and info.control_dt is not None  # evaluation_episodes reads both from config.json
    trajectories: dict[int, Episode] = {}
    found_in: dict[int, Path] = {}
    for folder in folders:
        for episode_seed, episode in episode_trajectories(folder).items():
            if episode_seed in found_in:
                # Rounds of own episodes each need fresh starts; a second episode of a seed would hide the first.
                raise ValueError(
                    f"environment seed {episode_seed} has episodes in both {found_in[episode_seed]} and {folder}: "
                    "give each round's `evaluate` its own seeds (--seed)"
                )
            trajectories[episode_seed], found_in[episode_seed] = episode, folder
    missing = sorted(set(seeds) - set(trajectories))
    if missing:
        raise ValueError(f"no kept trajectory of environment seeds {missing} in {[str(f) for f in folders]}")
    env = make_dmc_env(info.task, control_timestep=info.control_dt)
    env.reset(seed=0)
    simulator = SimulatorDynamics(env, n_threads=n_threads)
    planner = CEMPlanner(simulator, planner_preset(info.task, n_particles=per_state), seed=seed)
    steps_per_point = round(planner.config.point_dt / info.control_dt)
    queries: list[Episode] = []
    try:
        for episode_seed in seeds:
            episode = trajectories[episode_seed]
            env.reset(seed=episode_seed)
            states = [env.get_state()]
            for action in episode.actions:
                env.step(action)
                states.append(env.get_state())
            for step in range(0, len(episode.actions), every):
                taken = np.minimum(step + steps_per_point * np.arange(planner.grid.n_points), len(episode.actions) - 1)
                points = planner.sample(torch.as_tensor(episode.actions[taken], dtype=torch.float32))
                env.set_state(states[step])
                rollout = planner.rollout(simulator.start_state(None), points)
                actions = planner.grid.actions(points).numpy()
                observations, rewards = rollout.observations[0].numpy(), rollout.rewards[0].numpy()
                for n in np.flatnonzero(rollout.valid.numpy()):
                    length = actions.shape[1]
                    queries.append(
                        Episode(
                            np.concatenate([episode.observations[step][None], observations[n]]).astype(np.float32),
                            actions[n].astype(np.float32),
                            rewards[n].astype(np.float32),
                            np.zeros(length, bool),
                            np.zeros(length, bool),
                            id=len(queries),
                            seed=episode_seed,
                        )
                    )
    finally:
        env.close()
    return EpisodeDataset(queries, dataclasses.replace(info, dataset_id=f"mbrl_gym/{info.task}-planner-queries"))


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--dataset", required=True, help="the collected dataset to train on beside the queries")
    parser.add_argument("--from", dest="folders", type=Path, nargs="+", required=True, help="`evaluate` folders")
    parser.add_argument("--seeds", type=int, nargs="+", required=True, help="their episodes' environment seeds")
    parser.add_argument("--every", type=int, default=10, help="query every this many steps of each episode")
    parser.add_argument("--per-state", type=int, default=8, help="candidates rolled out per state")
    parser.add_argument("--share", type=float, default=0.5, help="the queries' share of every batch")
    parser.add_argument("--kind", choices=["deterministic", "stochastic"], default="deterministic")
    parser.add_argument("--updates", type=int, help="gradient updates (default Table 1's preset)")
    parser.add_argument("--out", required=True, help="the model's run folder (reruns resume)")
    parser.add_argument("--threads", type=int, help="the cores this job may use")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    threads = configure_threads(args.threads)

    started = time.perf_counter()
    queries = planner_queries(args.folders, args.seeds, args.every, args.per_state, n_threads=threads)
    transitions = sum(len(e) for e in queries)
    print(f"{len(queries)} candidate rollouts, {transitions} transitions ({time.perf_counter() - started:.0f} s)")
    overrides = {} if args.updates is None else {"n_updates": args.updates, "eval_every": min(1000, args.updates)}
    result = train_from_dataset(
        args.dataset,
        kind=args.kind,
        out_dir=args.out,
        training_overrides=overrides,
        progress=not args.no_progress,
        added=queries,
        added_share=args.share,
    )
    last = result.history[-1] if result.history else {}
    print(f"model in {args.out}; weighted validation trajectory MSE {last.get('trajectory_mse', float('nan')):.4f}")
    return {"queries": len(queries), "transitions": transitions, "model": str(Path(args.out) / "model.pt")}


if __name__ == "__main__":
    main()
