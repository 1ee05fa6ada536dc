"""Replan time of every Table 1 preset with its Table 1 network, fp32 and bf16, on 1 and 2 threads.

One replan is ``CEMPlanner(LearnedDynamics(model, precision=...), planner_preset(task)).plan(start)``:
the preset's particles, horizon and control points, 1 CEM iteration, every particle rolled out under
all 5 members with the ensemble's fused no-grad rollout. The model is Table 1's deterministic
network for the task (``model_preset(task)``) with random weights and the statistics of synthetic
data: timing does not depend on the weights.

Every round times each (threads, precision) variant once, one after another, so the ratios compare
timings taken moments apart; times are medians over rounds, ratios medians of per-round ratios.

The "matmul limit" is the replan's matmul work (2 x members x particles x steps x the layers'
in x out products) at the rate of one plain fp32 ``torch.mm`` of a hidden layer's shape
(``[particles, H] @ [H, H]``), measured in the same rounds at the same thread count: what the replan
would take if every layer ran at that rate and nothing else cost anything.

Run:  .venv/bin/python benchmarks/learned_planning_benchmark.py [--repeats 5] [--tasks ...] [--json out.json]
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import torch

from mbrl_gym.common.io import atomic_write_json
from mbrl_gym.envs import get_task_spec
from mbrl_gym.models import DynamicsEnsemble
from mbrl_gym.models.config import model_preset
from mbrl_gym.planning import CEMPlanner, LearnedDynamics, planner_preset

TASKS = ("cartpole-swingup", "finger-spin", "ball_in_cup-catch", "walker-walk", "humanoid-stand")
PRECISIONS = ("fp32", "bf16")


def random_model(task: str, seed: int = 0) -> DynamicsEnsemble:
    """Table 1's deterministic network for ``task``, random weights, standardisers from synthetic data."""
    torch.manual_seed(seed)
    config, _ = model_preset(task, "deterministic")
    spec = get_task_spec(task)
    model = DynamicsEnsemble(config, spec.obs_dim, spec.action_dim)
    n = 4096
    obs = torch.randn(n, spec.obs_dim)
    actions = torch.rand(n, spec.action_dim) * 2 - 1
    model.fit_statistics(obs, actions, obs + config.dt * torch.randn(n, spec.obs_dim))
    return model.eval()


def network_name(model: DynamicsEnsemble) -> str:
    """``"5 x [4 x 512]"`` (members x [layers x width]), or the widths where they differ."""
    sizes = model.config.hidden_sizes
    layers = f"{len(sizes)} x {sizes[0]}" if len(set(sizes)) == 1 else ", ".join(map(str, sizes))
    return f"{model.n_members} x [{layers}]"


def matmul_flops(model: DynamicsEnsemble, n_particles: int, n_steps: int) -> float:
    """Floating-point operations of the matmuls of one rollout of ``n_particles`` x ``n_steps``."""
    sizes = [model.obs_dim + model.action_dim, *model.config.hidden_sizes, model.obs_dim]
    per_row = sum(2 * a * b for a, b in zip(sizes, sizes[1:], strict=False))
    return float(per_row * model.n_members * n_particles * n_steps)


def timed(fn: Callable[[], object]) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def bench_task(task: str, repeats: int, threads: tuple[int, ...]) -> dict:
    """Medians and ratios of one task's replans over ``repeats`` interleaved rounds."""
    spec = get_task_spec(task)
    model = random_model(task)
    config = planner_preset(task)
    planners = {
        precision: CEMPlanner(
            LearnedDynamics(model, spec.reward, spec.action_low, spec.action_high, precision=precision),
            config.replace(precision=precision),
        )
        for precision in PRECISIONS
    }
    start = planners["fp32"].dynamics.start_state(model.obs_norm.mean.numpy())
    grid = planners["fp32"].grid
    hidden = max(model.config.hidden_sizes)
    rows, weight = torch.randn(config.n_particles, hidden), torch.randn(hidden, hidden)
    # The matmul limit's reference: one member's layer product, times the members and layers below.
    reference_flops = 2.0 * config.n_particles * hidden * hidden
    variants = [(n, p) for n in threads for p in PRECISIONS]
    times: dict[tuple[int, str], list[float]] = {v: [] for v in variants}
    mm_times: dict[int, list[float]] = {n: [] for n in threads}
    for round_ in range(repeats + 1):  # round 0 warms up (allocations, caches, oneDNN kernels)
        for n_threads, precision in variants:
            torch.set_num_threads(n_threads)
            elapsed = timed(lambda p=precision: planners[p].plan(start))
            if round_:
                times[(n_threads, precision)].append(elapsed)
        for n_threads in threads:
            torch.set_num_threads(n_threads)
            elapsed = min(timed(lambda: torch.mm(rows, weight)) for _ in range(5))
            if round_:
                mm_times[n_threads].append(elapsed)
    med = statistics.median
    flops = matmul_flops(model, config.n_particles, grid.n_steps) * config.n_iterations
    result: dict = {
        "task": task,
        "network": network_name(model),
        "particles": config.n_particles,
        "steps": grid.n_steps,
        "gflop_per_replan": flops / 1e9,
    }
    for n_threads in threads:
        mm_rate = reference_flops / med(mm_times[n_threads])
        fp32, bf16 = times[(n_threads, "fp32")], times[(n_threads, "bf16")]
        result[f"t{n_threads}"] = {
            "fp32_ms": 1000 * med(fp32),
            "bf16_ms": 1000 * med(bf16),
            "bf16_over_fp32": med([b / f for b, f in zip(bf16, fp32, strict=True)]),
            "fp32_gflops": flops / med(fp32) / 1e9,
            "mm_gflops": mm_rate / 1e9,
            "matmul_limit_ms": 1000 * flops / mm_rate,
        }
    if len(threads) == 2:
        one, two = (times[(n, "fp32")] for n in threads)
        result["fp32_speedup_2_threads"] = med([a / b for a, b in zip(one, two, strict=True)])
    return result


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", nargs="+", default=list(TASKS))
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--json", help="also write the results here")
    args = parser.parse_args(argv)
    results = [bench_task(task, args.repeats, tuple(args.threads)) for task in args.tasks]
    print(
        f"{'task':18s} {'network':16s} {'N x T':>9s} {'GFLOP':>6s} {'thr':>3s} {'fp32':>9s} {'bf16':>9s} "
        f"{'bf16/fp32':>9s} {'fp32 GFLOP/s':>12s} {'mm GFLOP/s':>10s} {'mm limit':>9s}"
    )
    for r in results:
        for n_threads in args.threads:
            t = r[f"t{n_threads}"]
            print(
                f"{r['task']:18s} {r['network']:16s} {r['particles']:>4d} x {r['steps']:<3d} "
                f"{r['gflop_per_replan']:6.1f} {n_threads:>3d} {t['fp32_ms']:7.1f}ms {t['bf16_ms']:7.1f}ms "
                f"{t['bf16_over_fp32']:8.2f}x {t['fp32_gflops']:12.1f} {t['mm_gflops']:10.1f} "
                f"{t['matmul_limit_ms']:7.1f}ms"
            )
        if "fp32_speedup_2_threads" in r:
            print(f"{'':18s} fp32, 2 threads vs 1: {r['fp32_speedup_2_threads']:.2f}x")
    if args.json:
        atomic_write_json(args.json, results)
    return results


if __name__ == "__main__":
    main()
