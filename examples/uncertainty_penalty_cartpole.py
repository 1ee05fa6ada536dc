"""Does planning pessimistically where the ensemble disagrees help a weak learned model?

Plans cartpole-swingup with one learned ensemble at several ``PlannerConfig.uncertainty_penalty``
values (lambda: the members' mean return minus lambda times their spread), on the same environment
seeds, and prints the score of each. lambda = 0 is the plain planner; lambda > 0 avoids plans whose
outcome the members disagree on. The model is any ``mbrl-gym train-model`` / ``learn`` / ``demo``
model folder; ``make demo`` leaves its offline model (trained on the SAC data alone) in
``runs/demo/cartpole-swingup/agent/rounds/round_000/model``.

    python examples/uncertainty_penalty_cartpole.py --model runs/demo/cartpole-swingup/agent/rounds/round_000/model \
        --penalties 0 1 3 --episodes 3 --step-s 0.02 --n-particles 100

Each (lambda, seed) episode is a resumable ``evaluate`` run folder under ``--out``; ``summary.json``
there holds the table.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from mbrl_gym.common.io import atomic_write_json
from mbrl_gym.common.threads import configure_threads
from mbrl_gym.evaluation.runner import EvaluationConfig, evaluate, finished_episodes
from mbrl_gym.planning.config import planner_preset

TASK = "cartpole-swingup"


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", required=True, help="a trained model folder or model.pt")
    parser.add_argument("--penalties", type=float, nargs="+", default=[0.0, 1.0, 3.0], help="lambda values")
    parser.add_argument("--episodes", type=int, default=3, help="environment seeds 0..N-1, the same for every lambda")
    parser.add_argument("--step-s", type=float, help="replan and rollout step in s (default Table 1's 0.01)")
    parser.add_argument("--n-particles", type=int, default=100)
    parser.add_argument("--time-limit-s", type=float, help="episode length in s (default dm_control's 10 s)")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", default="runs/dev/uncertainty-penalty")
    args = parser.parse_args(argv)
    configure_threads(args.threads)

    steps = {} if args.step_s is None else {"replan_interval_s": args.step_s, "dynamics_dt": args.step_s}
    rows = []
    for penalty in args.penalties:
        planner = planner_preset(TASK, n_particles=args.n_particles, uncertainty_penalty=penalty, **steps)
        config = EvaluationConfig(
            task=TASK, model=args.model, episodes=args.episodes, seed=0, time_limit_s=args.time_limit_s
        )
        folder = Path(args.out) / f"penalty-{penalty:g}"
        evaluate(config, planner, folder, progress=False)
        scores = [e.task_score for e in finished_episodes(folder)]
        rows.append({"uncertainty_penalty": penalty, "task_scores": scores, "mean": float(np.mean(scores))})
        print(f"lambda {penalty:5g}: mean {np.mean(scores):6.1f}  episodes {' '.join(f'{s:6.1f}' for s in scores)}")
    result = {"model": args.model, "args": vars(args), "rows": rows}
    atomic_write_json(Path(args.out) / "summary.json", result)
    return result


if __name__ == "__main__":
    main()
