"""Thread counts for the long jobs, alone and beside a busy neighbour: the measurements behind the thread policy.

Each long job (the collection agent, model training, planning with a learned model, true-model rollouts) runs
for a fixed time in a fresh process with 1 or 2 threads, either alone or beside a second copy of itself (a fair
neighbour on a 2-core machine), and reports its throughput. ``--wait-policy`` repeats the 2-thread runs with
``OMP_WAIT_POLICY`` set (``passive``: OpenMP threads sleep instead of spinning while they wait); the other rows
leave it unset (libgomp's default, what a program gets that imports torch before mbrl_gym).

Run:  .venv/bin/python benchmarks/thread_benchmark.py [--seconds 15] [--jobs sac train plan_learned plan_true]
          [--wait-policy passive] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Callable

JOBS = ("sac", "train", "plan_learned", "plan_true")
UNITS = {"sac": "env steps/s", "train": "updates/s", "plan_learned": "replans/s", "plan_true": "replans/s"}
TASK = "cartpole-swingup"


# -- the jobs (run inside a worker process) ------------------------------------------------------------------


def _sac(threads: int, warmup_s: float, seconds: float) -> tuple[int, float]:
    """SB3 SAC learning on cartpole (the collection agent): environment steps, each with its gradient update."""
    import gymnasium as gym
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import BaseCallback

    import mbrl_gym  # noqa: F401

    class Window(BaseCallback):
        """Counts the steps of the measured window after the warm-up, then stops training."""

        def _on_training_start(self) -> None:
            self.started, self.window_start, self.first_step = time.perf_counter(), None, 0

        def _on_step(self) -> bool:
            now = time.perf_counter()
            if self.window_start is None and now - self.started >= warmup_s and self.num_timesteps > 100:
                self.window_start, self.first_step = now, self.num_timesteps
            self.elapsed = 0.0 if self.window_start is None else now - self.window_start
            return self.elapsed < seconds

    env = gym.make(f"mbrl_gym/{TASK}-v0")
    agent = SAC("MlpPolicy", env, learning_starts=100, seed=0, device="cpu")
    window = Window()
    agent.learn(total_timesteps=10**9, callback=window)
    return agent.num_timesteps - window.first_step, window.elapsed


def _cartpole_ensemble():
    """Table 1's cartpole deterministic ensemble (untrained; statistics of synthetic data), its task and training."""
    import torch

    from mbrl_gym.envs import get_task_spec
    from mbrl_gym.models import DynamicsEnsemble
    from mbrl_gym.models.config import model_preset

    spec = get_task_spec(TASK)
    config, training = model_preset(TASK, "deterministic")
    torch.manual_seed(0)
    model = DynamicsEnsemble(config, spec.obs_dim, spec.action_dim)
    obs = torch.randn(4096, spec.obs_dim)
    actions = torch.rand(4096, spec.action_dim) * 2 - 1
    model.fit_statistics(obs, actions, obs + 0.01 * torch.randn(4096, spec.obs_dim))
    return model, spec, training


def _updates_of_training(threads: int) -> Callable[[], int]:
    """Table 1's cartpole ensemble (5 x [128, 128], batch 256, H = 20): one call = one Adam update."""
    import torch

    from mbrl_gym.models.losses import multi_step_loss

    model, spec, training = _cartpole_ensemble()
    optimizer = torch.optim.Adam(model.parameters(), lr=training.learning_rate)
    horizon, batch = training.multi_step_horizon, training.batch_size
    windows = torch.randn(model.n_members, batch, horizon + 1, spec.obs_dim)
    window_actions = torch.rand(model.n_members, batch, horizon, spec.action_dim) * 2 - 1

    def update() -> int:
        loss = multi_step_loss(model, windows, window_actions, horizon)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        return 1

    return update


def _replans_of_learned_planning(threads: int) -> Callable[[], int]:
    """Table 1's cartpole planner (200 particles x 5 members x 125 steps) on the ensemble: one call = one replan."""
    import numpy as np

    from mbrl_gym.planning import CEMPlanner, LearnedDynamics, planner_preset

    model, spec, _ = _cartpole_ensemble()
    dynamics = LearnedDynamics(model.eval(), spec.reward, spec.action_low, spec.action_high)
    planner = CEMPlanner(dynamics, planner_preset(TASK), seed=0)
    start = dynamics.start_state(np.array([0.0, -1.0, 0.0, 0.0, 0.0], np.float32))

    def replan() -> int:
        planner.plan(start)
        return 1

    return replan


def _replans_of_true_planning(threads: int) -> Callable[[], int]:
    """Table 1's cartpole planner on the simulator (MuJoCo's pool of ``threads``): one call = one replan."""
    import gymnasium as gym

    import mbrl_gym  # noqa: F401
    from mbrl_gym.planning import CEMPlanner, planner_preset
    from mbrl_gym.planning.simulator import SimulatorDynamics

    config = planner_preset(TASK)
    env = gym.make(f"mbrl_gym/{TASK}-v0", control_timestep=config.replan_interval_s)
    obs, _ = env.reset(seed=0)
    dynamics = SimulatorDynamics(env, dt=config.dynamics_dt, n_threads=threads)
    planner = CEMPlanner(dynamics, config, seed=0)

    def replan() -> int:
        planner.plan(dynamics.start_state(obs))
        return 1

    return replan


BUILDERS = {
    "train": _updates_of_training,
    "plan_learned": _replans_of_learned_planning,
    "plan_true": _replans_of_true_planning,
}


def _repeat(work: Callable[[], int], warmup_s: float, seconds: float) -> tuple[int, float]:
    started = time.perf_counter()
    while time.perf_counter() - started < warmup_s:
        work()
    count, started = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - started) < seconds:
        count += work()
    return count, elapsed


def worker(job: str, threads: int, seconds: float, warmup_s: float) -> dict:
    # torch first: then OpenMP's wait policy is the environment's (unset: libgomp's default), not the
    # passive one ``import mbrl_gym`` would choose, so both variants can be measured.
    import torch  # noqa: F401

    from mbrl_gym.common.threads import configure_threads

    configure_threads(threads)
    if job == "sac":
        count, elapsed = _sac(threads, warmup_s, seconds)
    else:
        count, elapsed = _repeat(BUILDERS[job](threads), warmup_s, seconds)
    return {"job": job, "threads": threads, "rate": count / elapsed}


# -- the driver ------------------------------------------------------------------------------------------


def measure(job: str, threads: int, copies: int, seconds: float, wait_policy: str | None) -> float:
    """Median throughput of ``copies`` simultaneous workers (each in a fresh process)."""
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY",)}
    if wait_policy:
        env["OMP_WAIT_POLICY"] = wait_policy.upper()
    command = [sys.executable, __file__, "--worker", job, "--threads", str(threads), "--seconds", str(seconds)]
    procs = [subprocess.Popen(command, env=env, stdout=subprocess.PIPE, text=True) for _ in range(copies)]
    rates = []
    for proc in procs:
        out, _ = proc.communicate()
        if proc.returncode != 0:
            raise RuntimeError(f"worker {job} threads={threads} failed with exit status {proc.returncode}")
        rates.append(json.loads(out.strip().splitlines()[-1])["rate"])
    return statistics.median(rates)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--jobs", nargs="+", choices=JOBS, default=list(JOBS))
    parser.add_argument("--seconds", type=float, default=15.0, help="measured seconds per run (after a warm-up)")
    parser.add_argument("--warmup-s", type=float, default=3.0)
    parser.add_argument("--wait-policy", help="also run 2 threads with OMP_WAIT_POLICY set, e.g. passive")
    parser.add_argument("--json", help="write the table here")
    parser.add_argument("--worker", choices=JOBS, help=argparse.SUPPRESS)
    parser.add_argument("--threads", type=int, default=1, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        print(json.dumps(worker(args.worker, args.threads, args.seconds, args.warmup_s)))
        return

    variants = [(1, None), (2, None)] + ([(2, args.wait_policy)] if args.wait_policy else [])
    rows = []
    for job in args.jobs:
        for threads, policy in variants:
            alone = measure(job, threads, 1, args.seconds, policy)
            paired = measure(job, threads, 2, args.seconds, policy)
            rows.append(
                {"job": job, "threads": threads, "wait_policy": policy or "default", "alone": alone, "paired": paired}
            )
            print(
                f"{job:13s} {threads} thread(s) {policy or 'default':8s} alone {alone:8.1f}  beside a copy "
                f"{paired:8.1f} {UNITS[job]}  (slow-down {alone / paired:.2f}x)",
                flush=True,
            )
    if args.json:
        from mbrl_gym.common.io import atomic_write_json

        atomic_write_json(args.json, {"seconds": args.seconds, "rows": rows})


if __name__ == "__main__":
    main()
