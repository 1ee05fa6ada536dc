"""Replan time of our learned-model CEM against TorchRL's CEMPlanner, on the same ensemble, in one run.

(a) ours: ``mbrl_gym.planning.CEMPlanner(LearnedDynamics(model, ...), planner_preset("cartpole-swingup"))``
    ``.plan(start)``: Table 1's cartpole-swingup settings, 200 particles, a 1.25 s horizon (125 model steps
    of 0.01 s), 63 control points, 1 CEM iteration, argmax. ``LearnedDynamics`` rolls every particle out
    under all 5 members with the ensemble's fused no-grad path.
(b) TorchRL: ``torchrl.modules.planners.CEMPlanner`` (``optim_steps=1``, the same 200 candidates, a
    125-step ``planning_horizon``, ``top_k`` = our elite count) over a ``ModelBasedEnvBase`` whose
    ``WorldModelWrapper`` steps the same ``DynamicsEnsemble``: the state of a candidate is the E members'
    predictions ``member_obs`` ``[E, O]``, one env step is one ``DynamicsEnsemble.step`` of all members,
    and the reward is the task's batched reward averaged over members, exactly what ``LearnedDynamics``
    scores (``tests/benchmarks/test_torchrl_planner_benchmark.py`` checks the two agree). It runs under
    ``torch.no_grad``, as a user would call it.
(c) bare: the same per-step ensemble and reward calls as (b) in a plain Python loop, no TorchRL around
    them; ``(b - c) / steps`` estimates TorchRL's per-step overhead (env.step / step_mdp / tensordicts).

What TorchRL's CEMPlanner cannot express, and how the setup compensates:

- control points with linear interpolation: it samples one action per step, so it samples all 125
  actions independently (63 points in ours; the model work, N x E x 125 steps, is identical);
- colored (1/f^beta) noise and the noise scale: it always draws white N(0, 1) around a zero mean,
  clipped to the action bounds (``action_spec.project``); ours draws beta = 2 noise of std 0.5;
- argmax: it returns the first action of the refitted elite mean; ours the best sampled sequence;
- the warm start (shifting the previous plan by the replan interval) and keep-mean: it restarts from
  mean 0 / std 1 at every call and returns one action, not a plan, so there is nothing to shift;
- invalid (non-finite) predictions: not filtered; ours drops such sequences.
- ``top_k = 1``: the refit's std of one sample is NaN (harmless with one iteration).

None of these changes the cost of a replan by more than the sampling of a [200, 125] noise tensor; the
timing compares the same model evaluations driven two ways.

Run:  .venv/bin/python benchmarks/torchrl_planner_benchmark.py [--repeats 20] [--model PATH] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import numpy as np
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs.model_based import ModelBasedEnvBase
from torchrl.modules import WorldModelWrapper
from torchrl.modules.planners import CEMPlanner as TorchRLCEMPlanner

from mbrl_gym.envs import get_task_spec
from mbrl_gym.envs.rewards import TaskReward
from mbrl_gym.models import DynamicsEnsemble, load_model
from mbrl_gym.models.config import model_preset
from mbrl_gym.planning import CEMPlanner, LearnedDynamics, PlanGrid, planner_preset

TASK = "cartpole-swingup"
STATE_KEY = "member_obs"
# Cartpole hanging down at rest: cart x, cos, sin of the pole angle, cart and pole velocities.
START_OBS = np.array([0.0, -1.0, 0.0, 0.0, 0.0], np.float32)


# -- TorchRL's side: the ensemble as a model-based env --------------------------------------------------


class EnsembleTransition(nn.Module):
    """``member_obs`` ``[*B, E, O]``, ``action`` ``[*B, A]`` -> every member's next observation ``[*B, E, O]``.

    Member e advances its own prediction (as in ``DynamicsEnsemble.rollout``): one batched
    ``DynamicsEnsemble.step`` over all members per call.
    """

    def __init__(self, model: DynamicsEnsemble):
        super().__init__()
        self.model = model

    def forward(self, member_obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        batch, (n_members, n_obs) = member_obs.shape[:-2], member_obs.shape[-2:]
        obs = member_obs.reshape(-1, n_members, n_obs).transpose(0, 1)  # [E, N, O]
        actions = action.reshape(1, -1, action.shape[-1]).expand(n_members, -1, -1)  # [E, N, A]
        next_obs = self.model.step(obs, actions)
        return next_obs.transpose(0, 1).reshape(*batch, n_members, n_obs)


class MemberMeanReward(nn.Module):
    """The task's reward of each member's next observation, averaged over members: ``[*B, 1]``."""

    def __init__(self, reward: TaskReward):
        super().__init__()
        self.reward = reward

    def forward(self, member_obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.reward(member_obs, action.unsqueeze(-2)).mean(-1, keepdim=True)


class EnsembleModelEnv(ModelBasedEnvBase):
    """A batch-unlocked TorchRL env stepping a ``DynamicsEnsemble`` with the task's reward.

    ``reset`` takes the start observation under ``"observation"`` ``[*B, O]`` (or a ready
    ``member_obs``) and gives every member the same start, as ``LearnedDynamics`` does.
    """

    def __init__(self, model: DynamicsEnsemble, reward: TaskReward, action_low, action_high):
        world_model = WorldModelWrapper(
            TensorDictModule(EnsembleTransition(model), in_keys=[STATE_KEY, "action"], out_keys=[STATE_KEY]),
            TensorDictModule(MemberMeanReward(reward), in_keys=[STATE_KEY, "action"], out_keys=["reward"]),
        )
        super().__init__(world_model, device="cpu", batch_size=torch.Size([]))
        self.n_members, self.obs_dim = model.n_members, model.obs_dim
        shape = (model.n_members, model.obs_dim)
        self.observation_spec = Composite({STATE_KEY: Unbounded(shape)})
        self.state_spec = Composite({STATE_KEY: Unbounded(shape)})
        low = torch.tensor(np.asarray(action_low, np.float32))
        high = torch.tensor(np.asarray(action_high, np.float32))
        self.action_spec = Bounded(low, high, (model.action_dim,))
        self.reward_spec = Unbounded((1,))

    def initial_state(self, observation: torch.Tensor) -> TensorDict:
        """The tensordict a planner starts from: every member at ``observation`` ``[*B, O]``."""
        batch = observation.shape[:-1]
        member_obs = observation.unsqueeze(-2).expand(*batch, self.n_members, self.obs_dim).clone()
        return TensorDict({STATE_KEY: member_obs}, batch_size=batch)

    def _reset(self, tensordict: TensorDict | None = None, **kwargs) -> TensorDict:
        if tensordict is not None and STATE_KEY in tensordict.keys():
            return TensorDict({STATE_KEY: tensordict.get(STATE_KEY).clone()}, batch_size=tensordict.batch_size)
        if tensordict is not None and "observation" in tensordict.keys():
            return self.initial_state(tensordict.get("observation"))
        batch = tensordict.batch_size if tensordict is not None else self.batch_size
        return TensorDict({STATE_KEY: torch.zeros(*batch, self.n_members, self.obs_dim)}, batch_size=batch)


def torchrl_rollout(env: EnsembleModelEnv, start: torch.Tensor, actions: torch.Tensor) -> TensorDict:
    """``env.rollout`` of action sequences ``[N, T, A]`` from one start observation ``[O]`` (for checks)."""
    state = env.initial_state(start.expand(actions.shape[0], -1))
    step = iter(range(actions.shape[1]))

    def policy(td: TensorDict) -> TensorDict:
        return td.set("action", actions[:, next(step)])

    with torch.no_grad():
        return env.rollout(actions.shape[1], policy, auto_reset=False, tensordict=state, break_when_any_done=False)


# -- the benchmark ---------------------------------------------------------------------------------------


def build_model(path: str | None, seed: int) -> DynamicsEnsemble:
    """A trained ensemble from ``path``, else Table 1's cartpole network with statistics of synthetic data."""
    if path is not None:
        model, _ = load_model(path, "cpu")
        return model.eval()
    torch.manual_seed(seed)
    config, _ = model_preset(TASK, "deterministic")
    spec = get_task_spec(TASK)
    model = DynamicsEnsemble(config, spec.obs_dim, spec.action_dim)
    obs = torch.randn(2000, spec.obs_dim)
    actions = torch.rand(2000, spec.action_dim) * 2 - 1
    model.fit_statistics(obs, actions, obs + config.dt * torch.randn(2000, spec.obs_dim))
    return model.eval()


def timed(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def run(
    model_path: str | None = None,
    repeats: int = 20,
    particles: int | None = None,
    horizon_steps: int | None = None,
    threads: int = 2,
    seed: int = 0,
) -> dict:
    torch.set_num_threads(threads)
    spec = get_task_spec(TASK)
    model = build_model(model_path, seed)
    overrides = {}
    if particles is not None:
        overrides["n_particles"] = particles
    if horizon_steps is not None:
        overrides["horizon_s"] = horizon_steps * model.dt
    config = planner_preset(TASK, **overrides)

    # (a) ours
    dynamics = LearnedDynamics(model, spec.reward, spec.action_low, spec.action_high)
    ours_planner = CEMPlanner(dynamics, config, seed=seed)
    grid: PlanGrid = ours_planner.grid
    start = dynamics.start_state(START_OBS)

    # (b) TorchRL, same model, particles, horizon, one iteration, elites as ours
    env = EnsembleModelEnv(model, spec.reward, spec.action_low, spec.action_high)
    torchrl_planner = TorchRLCEMPlanner(
        env,
        planning_horizon=grid.n_steps,
        optim_steps=config.n_iterations,
        num_candidates=config.n_particles,
        top_k=config.n_elites,
    )
    start_td = env.initial_state(torch.from_numpy(START_OBS))
    torch.manual_seed(seed)  # TorchRL samples from the global generator

    def ours():
        return ours_planner.plan(start)

    def theirs():
        with torch.no_grad():
            return torchrl_planner(start_td.clone())

    # (c) the model work of (b) alone: the same modules, a plain loop
    transition, reward = EnsembleTransition(model), MemberMeanReward(spec.reward)
    member_obs0 = start_td.get(STATE_KEY).expand(config.n_particles, -1, -1)
    low, high = env.action_spec.space.low, env.action_spec.space.high

    def bare():
        with torch.no_grad():
            actions = torch.randn(config.n_particles, grid.n_steps, spec.action_dim).clamp_(low, high)
            obs, total = member_obs0, torch.zeros(config.n_particles, 1)
            for t in range(grid.n_steps):
                obs = transition(obs, actions[:, t])
                total += reward(obs, actions[:, t])
            return actions[total[:, 0].topk(config.n_elites).indices].mean(0)[0]

    result_ours, result_theirs = ours(), theirs()  # warm up (allocations, caches) and sanity checks
    bare()
    action = result_theirs.get("action")
    assert action.shape == (spec.action_dim,) and bool(env.action_spec.is_in(action)), action
    assert result_ours.n_valid > 0 and np.isfinite(result_ours.predicted_return)

    t_ours, t_theirs, t_bare = [], [], []
    for _ in range(repeats):  # interleaved: each ratio compares timings taken moments apart
        t_ours.append(timed(ours))
        t_theirs.append(timed(theirs))
        t_bare.append(timed(bare))
    med = statistics.median
    steps = grid.n_steps * config.n_iterations
    return {
        "task": TASK,
        "model": model_path or "untrained (Table 1 cartpole config, synthetic statistics)",
        "members": model.n_members,
        "hidden_sizes": list(model.config.hidden_sizes),
        "particles": config.n_particles,
        "horizon_steps": grid.n_steps,
        "control_points": grid.n_points,
        "iterations": config.n_iterations,
        "top_k": config.n_elites,
        "repeats": repeats,
        "torch_threads": torch.get_num_threads(),
        "cpu_count": os.cpu_count(),
        "torch": torch.__version__,
        "load_average_1min": os.getloadavg()[0],
        "ours_ms": 1000 * med(t_ours),
        "torchrl_ms": 1000 * med(t_theirs),
        "bare_loop_ms": 1000 * med(t_bare),
        "ours_min_ms": 1000 * min(t_ours),
        "torchrl_min_ms": 1000 * min(t_theirs),
        "bare_loop_min_ms": 1000 * min(t_bare),
        "ratio_torchrl_over_ours": med([b / a for a, b in zip(t_ours, t_theirs, strict=True)]),
        "torchrl_overhead_per_step_ms": 1000 * (med(t_theirs) - med(t_bare)) / steps,
        "ours_valid": result_ours.n_valid,
    }


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--model", help="a trained model (model.pt or its folder); default an untrained one")
    parser.add_argument("--particles", type=int, help="default Table 1's (200)")
    parser.add_argument("--horizon-steps", type=int, help="model steps per plan; default Table 1's (125)")
    parser.add_argument("--threads", type=int, default=2, help="torch threads (default 2)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", help="also write the results here")
    args = parser.parse_args(argv)
    row = run(args.model, args.repeats, args.particles, args.horizon_steps, args.threads, args.seed)
    shape = f"{row['particles']} x {row['members']} x {row['horizon_steps']}"
    print(
        f"{TASK}, particles x members x steps = {shape}, {row['control_points']} control points (ours), "
        f"{row['iterations']} iteration(s), {row['torch_threads']} torch threads, os.cpu_count() = {row['cpu_count']}, "
        f"load average {row['load_average_1min']:.2f}, {row['repeats']} repeats"
    )
    print(f"{'planner':34s} {'median replan':>14s} {'min':>10s}")
    for label, key in (
        ("(a) ours", "ours"),
        ("(b) torchrl CEMPlanner", "torchrl"),
        ("(c) bare loop of (b)'s model calls", "bare_loop"),
    ):
        print(f"{label:34s} {row[key + '_ms']:11.1f} ms {row[key + '_min_ms']:7.1f} ms")
    print(
        f"torchrl / ours = {row['ratio_torchrl_over_ours']:.2f}x (median of per-repeat ratios); "
        f"torchrl overhead ~ {row['torchrl_overhead_per_step_ms']:.3f} ms per step"
    )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(row, f, indent=2)
    return row


if __name__ == "__main__":
    main()
