"""Training throughput of a stacked-weight ensemble vs the same networks trained in a Python loop
over members, and the cost of the multi-step loss as its horizon grows, measured in one run.

Run:  .venv/bin/python benchmarks/model_training_benchmark.py [--repeats 30] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import torch

from mbrl_gym.models import DynamicsEnsemble, ModelConfig
from mbrl_gym.models.losses import multi_step_loss


def make(members: int, hidden: tuple[int, ...], obs_dim: int, action_dim: int, seed: int) -> DynamicsEnsemble:
    torch.manual_seed(seed)
    model = DynamicsEnsemble(ModelConfig(hidden_sizes=hidden, n_members=members, dt=0.01), obs_dim, action_dim)
    obs = torch.randn(4096, obs_dim)
    model.fit_statistics(obs, torch.rand(4096, action_dim) * 2 - 1, obs + 0.01 * torch.randn(4096, obs_dim))
    return model


def updater(models, batches, horizon: int):
    """One training update of every model in ``models`` (a Python loop when there are several)."""
    optimizers = [torch.optim.Adam(m.parameters(), lr=1e-4) for m in models]

    def update():
        for e, (model, optimizer) in enumerate(zip(models, optimizers, strict=True)):
            obs, act = batches[e]
            loss = multi_step_loss(model, obs, act, horizon)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()

    return update


def timed(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--members", type=int, default=5)
    parser.add_argument("--hidden", type=int, nargs="+", default=[128, 128], help="Table 1 cartpole: 2 x 128")
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--obs-dim", type=int, default=5)
    parser.add_argument("--action-dim", type=int, default=1)
    parser.add_argument("--horizons", type=int, nargs="+", default=[1, 5, 10, 20])
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--json")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    E, B, hidden = args.members, args.batch, tuple(args.hidden)
    h_max = max(args.horizons)
    obs = torch.randn(E, B, h_max + 1, args.obs_dim)
    act = torch.rand(E, B, h_max, args.action_dim) * 2 - 1

    stacked = [make(E, hidden, args.obs_dim, args.action_dim, 0)]
    looped = [make(1, hidden, args.obs_dim, args.action_dim, e) for e in range(E)]
    rows = []
    for horizon in args.horizons:
        stacked_update = updater(stacked, [(obs, act)], horizon)
        loop_update = updater(looped, [(obs[e : e + 1], act[e : e + 1]) for e in range(E)], horizon)
        for _ in range(3):  # warm up
            stacked_update()
            loop_update()
        # Interleaved, so each ratio compares two timings taken moments apart on a noisy machine.
        pairs = [(timed(stacked_update), timed(loop_update)) for _ in range(args.repeats)]
        t_stacked = statistics.median(p[0] for p in pairs)
        t_loop = statistics.median(p[1] for p in pairs)
        rows.append(
            {
                "horizon": horizon,
                "stacked_samples_per_s": E * B / t_stacked,
                "loop_samples_per_s": E * B / t_loop,
                "speedup": statistics.median(loop / stack for stack, loop in pairs),
                "stacked_ms_per_update": 1000 * t_stacked,
            }
        )
    base = rows[0]["stacked_ms_per_update"]
    print(f"{E} members x {list(hidden)}, batch {B} per member, {args.threads} threads; samples = windows x members")
    header = f"{'H':>3s} {'stacked samples/s':>18s} {'loop samples/s':>15s} {'speed-up':>9s} {'ms/update':>10s}"
    print(header + f" {'vs H=1':>7s}")
    for r in rows:
        print(
            f"{r['horizon']:3d} {r['stacked_samples_per_s']:18.0f} {r['loop_samples_per_s']:15.0f} "
            f"{r['speedup']:8.2f}x {r['stacked_ms_per_update']:10.2f} {r['stacked_ms_per_update'] / base:6.1f}x"
        )
    if args.json:
        with open(args.json, "w") as handle:
            json.dump(rows, handle, indent=2)


if __name__ == "__main__":
    main()
