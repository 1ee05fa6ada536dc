"""Cost of one CEM iteration's rollouts with the true model, three ways, measured in one run.

(a) naive: a Python loop over particles and steps, stepping dm_control's physics and calling
    dm_control's observation and reward (what per-particle true-dynamics controllers do);
(b) ours: SimulatorDynamics.rollout, one mujoco.batch call over all particles;
(c) the physical limit: a single thread's raw mj_step rate times the thread count, for the
    same number of physics steps.

Run:  .venv/bin/python benchmarks/planner_benchmark.py [--repeats 5] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import mujoco
import numpy as np
import torch

import mbrl_gym  # noqa: F401
from mbrl_gym.envs import make_dmc_env
from mbrl_gym.planning import PlanGrid, SimulatorDynamics, planner_preset


def timed(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def bench_task(task: str, repeats: int, n_threads: int) -> dict:
    cfg = planner_preset(task)
    env = make_dmc_env(task, control_timestep=cfg.replan_interval_s)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(100):  # a state mid-episode (the walker in contact with the floor)
        env.step(rng.uniform(-1, 1, env.action_space.shape).astype(np.float32))
    grid = PlanGrid(cfg.horizon_s, cfg.point_dt, cfg.dynamics_dt)
    n, horizon = cfg.n_particles, grid.n_steps
    dynamics = SimulatorDynamics(env, dt=cfg.dynamics_dt, n_threads=n_threads)
    n_sub = dynamics.n_substeps
    actions = rng.uniform(-1, 1, (n, horizon, env.action_space.shape[0])).astype(np.float32)
    start = env.get_state()
    physics, task_obj = env.physics, env._dm_env.task

    def naive():
        for i in range(n):
            env.set_state(start)
            for t in range(horizon):
                physics.set_control(actions[i, t])
                physics.step(n_sub)
                task_obj.get_observation(physics)
                task_obj.get_reward(physics)

    actions_t = torch.from_numpy(actions)

    def ours():
        dynamics.rollout(start, actions_t)

    model, data = env.model, mujoco.MjData(env.model)
    n_physics_steps = n * horizon * n_sub
    n_chunk = horizon * n_sub

    def raw():
        # One thread's raw rate: mj_step in C, a horizon at a time from the same start, as many
        # physics steps as (b) takes, divided by the thread count below.
        for i in range(n // n_threads):
            env.set_state(start)
            mujoco.mj_copyData(data, model, env.data)
            data.ctrl[:] = actions[i, 0]
            mujoco.mj_step(model, data, n_chunk)

    for fn in (naive, ours, raw):  # warm up: allocations, caches
        fn()
    # Interleaved, so each ratio compares timings taken moments apart on this noisy machine.
    t_naive, t_ours, t_limit = [], [], []
    for r in range(repeats):
        if r < max(1, repeats // 2):
            t_naive.append(timed(naive))
        t_ours.append(timed(ours))
        t_limit.append(timed(raw))
    med = statistics.median
    return {
        "task": task,
        "particles": n,
        "horizon_steps": horizon,
        "substeps": n_sub,
        "physics_steps": n_physics_steps,
        "threads": n_threads,
        "naive_s": med(t_naive),
        "ours_s": med(t_ours),
        "limit_s": med(t_limit),
        "speedup_vs_naive": med(t_naive) / med(t_ours),
        "fraction_of_limit": med([lim / o for lim, o in zip(t_limit, t_ours, strict=True)]),
        # (a) spends part of its time in physics that no planner avoids; on n_threads threads the
        # best possible speed-up over it is naive / limit.
        "best_possible_speedup": med(t_naive) / med(t_limit),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", nargs="+", default=["cartpole-swingup", "walker-walk"])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--json", help="also write the results here")
    args = parser.parse_args()
    torch.set_num_threads(1)
    rows = [bench_task(t, args.repeats, args.threads) for t in args.tasks]
    print(
        f"{'task':18s} {'particles x steps x substeps':>28s} {'naive':>9s} {'ours':>9s} {'limit':>9s} "
        f"{'ours/naive':>10s} {'of limit':>8s} {'best possible':>14s}"
    )
    for r in rows:
        shape = f"{r['particles']} x {r['horizon_steps']} x {r['substeps']}"
        print(
            f"{r['task']:18s} {shape:>28s} {1000 * r['naive_s']:7.0f}ms {1000 * r['ours_s']:7.1f}ms "
            f"{1000 * r['limit_s']:7.1f}ms {r['speedup_vs_naive']:9.1f}x {r['fraction_of_limit']:8.2f} "
            f"{r['best_possible_speedup']:13.1f}x"
        )
    if args.json:
        with open(args.json, "w") as handle:
            json.dump(rows, handle, indent=2)


if __name__ == "__main__":
    main()
