"""Collection throughput with and without action repeat: simulated control steps per second of SAC and rollouts.

Per round and per repeat k (the order of k alternates between rounds, so drift hits both alike): a fresh SAC
agent on cartpole-swingup at 0.01 s, in collection's training envs (``training_envs``: ``ActionRepeat`` for
k > 1), SB3's defaults (one gradient update per decision), first makes its ``learning_starts`` = 100 decisions
(untimed), then ``--decisions`` more are timed; then one snapshot rollout episode (``record_episode``, 1000
control steps) is recorded with that agent (k should divide the 1000-step episodes). Reported: medians over the
rounds of simulated control steps per second of training (decisions x k / s) and of rollouts for each k, and the
median over rounds of the ratio to the first k in the same round.

Run:  OMP_NUM_THREADS=1 .venv/bin/python benchmarks/collection_benchmark.py [--repeats 1 8] [--rounds 3]
          [--decisions 500] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

TASK = "cartpole-swingup"


def _measure(repeat: int, decisions: int, seed: int) -> dict[str, float]:
    """Control steps per second of ``decisions`` SAC decisions (after learning starts) and of one rollout."""
    from stable_baselines3 import SAC

    from mbrl_gym.data import CollectConfig, plan_collection
    from mbrl_gym.data.rollout import record_episode
    from mbrl_gym.data.training import training_envs

    config = CollectConfig(task=TASK, total_timesteps=1000, n_snapshots=1, action_repeat=repeat, seed=seed)
    plan = plan_collection(config)
    env, _ = training_envs(config, plan, [0])
    agent = SAC("MlpPolicy", env, seed=seed, device="cpu", learning_starts=100, buffer_size=100 + decisions)
    agent.learn(100)
    started = time.perf_counter()
    agent.learn(decisions, reset_num_timesteps=False)
    training_s = time.perf_counter() - started
    env.close()
    rollout_env = plan.make_env()
    episode = record_episode(agent, rollout_env, seed=seed, action_seed=seed, action_repeat=repeat)
    rollout_env.close()
    return {"training": decisions * repeat / training_s, "rollouts": len(episode) / episode.metadata["wall_s"]}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, nargs="+", default=[1, 8], help="action repeats; the first is the base")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--decisions", type=int, default=500, help="timed SAC decisions per measurement")
    parser.add_argument("--json", help="also write the per-round figures here")
    args = parser.parse_args(argv)
    from mbrl_gym.common.threads import configure_threads

    threads = configure_threads()
    results: dict[int, list[dict[str, float]]] = {k: [] for k in args.repeats}
    for round_index in range(args.rounds):
        order = args.repeats if round_index % 2 == 0 else args.repeats[::-1]
        for repeat in order:
            results[repeat].append(_measure(repeat, args.decisions, seed=round_index))
            print(f"round {round_index} k={repeat}: {results[repeat][-1]}", flush=True)
    base = args.repeats[0]
    print(f"\n{TASK}, SAC at 0.01 s, {args.decisions} timed decisions, {args.rounds} rounds, {threads} thread(s)")
    print("k    training steps/s  ratio    rollout steps/s  ratio")
    for repeat in args.repeats:
        row = [f"{repeat:<4}"]
        for part in ("training", "rollouts"):
            median = statistics.median(r[part] for r in results[repeat])
            ratios = [r[part] / b[part] for r, b in zip(results[repeat], results[base], strict=True)]
            row.append(f"{median:14.1f}  {statistics.median(ratios):5.2f}x")
        print("   ".join(row))
    if args.json:
        with open(args.json, "w") as handle:
            json.dump({str(k): v for k, v in results.items()}, handle, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
