"""A learned terminal value for the planner (lecture notes 3.4): V(x) continues a plan's return past its horizon.

The planner scores a sequence of T model steps by ``sum_t gamma^t r_t + gamma^T V(x_T)``
(``PlannerConfig.discount``); ``ValueEnsemble`` is that V, an ensemble of MLPs of the observation, and
``fit_value`` trains it from real transitions with the task's reward at the model step, so that V sums the
very rewards the planner sums.

Targets: TD(lambda) returns over the recorded trajectories, recomputed from a frozen copy of the value
every ``ValueConfig.target_period`` updates (the target network), not targets from the planner's own
predicted returns. Real transitions carry no model error, and they cost one forward pass over the data per
refresh instead of a planner run per state. lambda rather than TD(0): at a 0.01 s step the effective
horizon 1 / (1 - gamma) is ~100 steps, and a TD(0) target moves what is known one step per refresh, where
lambda-returns move it ~1 / (1 - gamma lambda) steps, so far fewer refreshes reach the fixed point. The
value so learnt is that of the policy that collected the data (in the agent's loop: the MPC itself), a
lower bound on the optimal value; it ranks the ends of plans well where that policy was good (on cartpole
with a SAC collection: a 0.5 s plan with V outscored the 1.25 s plan without, ``examples/terminal_value_cartpole.py``).

An episode cut by a time limit (truncated) bootstraps from the value of its last observation; only a
terminated one (``terminated=``) ends with zero value. Each member keeps its own targets from its own
frozen copy and draws its own minibatches, so the members' spread says where the data leaves V unsure
(``ValueConfig.pessimism`` can plan against it).
"""

from __future__ import annotations

import dataclasses
import io
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch
from torch import nn

from mbrl_gym.common.config import JsonConfig
from mbrl_gym.common.device import resolve_device
from mbrl_gym.common.io import atomic_write_bytes, atomic_write_json
from mbrl_gym.models.checkpoint import load_torch_file
from mbrl_gym.models.data import Trajectories
from mbrl_gym.models.ensemble import EnsembleLinear, Standardizer
from mbrl_gym.planning.cem import check_terminal_value
from mbrl_gym.planning.config import PlannerConfig

__all__ = [
    "FORMAT",
    "ValueConfig",
    "ValueEnsemble",
    "ValueFit",
    "check_value_matches",
    "fit_value",
    "lambda_returns",
    "load_value",
    "planner_config_for",
    "save_value",
    "value_bytes",
]

FORMAT = "mbrl_gym.value_ensemble/1"
_ACTIVATIONS = {"silu": nn.SiLU, "relu": nn.ReLU, "elu": nn.ELU}
# Rows per forward pass when the whole dataset is evaluated (a refresh): bounds the hidden activations'
# memory at 32768 x width x members floats.
_EVAL_CHUNK = 32768

RewardFn = Callable[[np.ndarray, np.ndarray], Any]


@dataclasses.dataclass(frozen=True)
class ValueConfig(JsonConfig):
    """The value ensemble and how it is fitted.

    Attributes:
        hidden_sizes: widths of each member's hidden layers: (128, 128), the width of the cartpole
            dynamics model (not tuned further; it met issue 13's bar, see below).
        activation: ``"silu"``, ``"relu"`` or ``"elu"`` (silu: a smooth V, so that nearby plan ends get
            nearby values and the planner's ranking does not hinge on kinks of the network).
        n_members: value members E_v (5: a spread to be pessimistic against). On cartpole the value
            adds ~13 ms to a 0.5 s replan (median 72 against 59 ms without it, 1 thread, loaded machine).
        discount: gamma per model step, in (0, 1). 0.99 at a 0.01 s step looks ~1 s ahead, twice a 0.5 s
            plan; the planner must use the same (``planner_config_for``).
        td_lambda: lambda of the TD(lambda) targets, in [0, 1] (0: TD(0); 1: Monte-Carlo returns that
            bootstrap only at a truncated end). 0.95 moves information ~17 steps per refresh at gamma 0.99,
            with less variance than the Monte-Carlo returns.
        learning_rate: Adam's step size (1e-3 on standardised targets: the targets move every refresh,
            so a fast fit between refreshes matters more than the last digit).
        batch_size: transitions per member per update, drawn with replacement.
        n_updates: gradient updates in total. 5000 (10 refreshes): on the 500 episodes of the cartpole
            SAC collection (500k transitions, 120 s on one thread) the TD error stops falling after ~3000
            (rms 0.39 -> 0.19) while V's range still widens slowly; that value met issue 13's bar
            (``examples/terminal_value_cartpole.py``). A warm start needs fewer.
        target_period: updates between refreshes of the targets from a frozen copy of the value (500:
            enough to fit one refresh's targets, 10 refreshes in ``n_updates``).
        grad_clip: maximum gradient norm (0 disables).
        pessimism: k of the planner's value ``mean - k * std`` over the members (0: the mean).
        seed: seeds the initial weights and the minibatches.
        device: ``"cpu"`` (the planner's device on this project's machines), ``"cuda"`` or ``"auto"``.
    """

    hidden_sizes: tuple[int, ...] = (128, 128)
    activation: str = "silu"
    n_members: int = 5
    discount: float = 0.99
    td_lambda: float = 0.95
    learning_rate: float = 1e-3
    batch_size: int = 256
    n_updates: int = 5000
    target_period: int = 500
    grad_clip: float = 10.0
    pessimism: float = 0.0
    seed: int = 0
    device: str = "cpu"

    def _validate(self) -> None:
        if self.activation not in _ACTIVATIONS:
            raise ValueError(f"ValueConfig.activation must be one of {sorted(_ACTIVATIONS)}, got {self.activation!r}")
        if not self.hidden_sizes or min(self.hidden_sizes) < 1:
            raise ValueError(
                f"ValueConfig.hidden_sizes must list at least one layer width, each >= 1, got {self.hidden_sizes}"
            )
        if not 0 < self.discount < 1:
            raise ValueError(
                f"ValueConfig.discount must be in (0, 1) (gamma per model step; 1 has no finite value on endless "
                f"episodes), got {self.discount}"
            )
        if not 0 <= self.td_lambda <= 1:
            raise ValueError(f"ValueConfig.td_lambda must be in [0, 1] (0: TD(0)), got {self.td_lambda}")
        for name in ("n_members", "batch_size", "n_updates", "target_period"):
            if getattr(self, name) < 1:
                raise ValueError(f"ValueConfig.{name} must be >= 1, got {getattr(self, name)}")
        if not self.learning_rate > 0:
            raise ValueError(f"ValueConfig.learning_rate must be > 0, got {self.learning_rate}")
        if self.grad_clip < 0:
            raise ValueError(f"ValueConfig.grad_clip must be >= 0 (0 disables it), got {self.grad_clip}")


class ValueEnsemble(nn.Module):
    """E_v MLPs V(x) with stacked weights, on standardised observations, in the reward's units.

    Args:
        config: architecture, discount, pessimism (the fitting settings are recorded, not used here).
        obs_dim: size of the observations.
        dt: seconds per step of the rewards V sums (the model step of the data it was fitted on).

    Attributes:
        discount, dt: gamma per step and the step, which a planner must share (``check_value_matches``;
            ``CEMPlanner`` checks them when given ``terminal_value``).
        pessimism: k of ``terminal_value``'s ``mean - k * std``; may be changed, and is saved.
        meta: what ``fit_value`` recorded (data size, metrics) and what ``save_value`` was given.
    """

    def __init__(self, config: ValueConfig, obs_dim: int, dt: float):
        super().__init__()
        if not dt > 0 or not math.isfinite(dt):
            raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
        self.config = config
        self.obs_dim, self.n_members = int(obs_dim), config.n_members
        self.discount, self.dt, self.pessimism = config.discount, float(dt), config.pessimism
        self.meta: dict[str, Any] = {}
        self.obs_norm = Standardizer(obs_dim)
        # The returns' scale: the network predicts standardised values, so the loss is of order 1
        # whatever the reward's units and 1 / (1 - gamma).
        self.value_norm = Standardizer(1)
        sizes = [obs_dim, *config.hidden_sizes]
        self.hidden = nn.ModuleList(
            EnsembleLinear(self.n_members, a, b) for a, b in zip(sizes, sizes[1:], strict=False)
        )
        self.activation = _ACTIVATIONS[config.activation]()
        self.head = EnsembleLinear(self.n_members, sizes[-1], 1)

    def standardized(self, obs: torch.Tensor) -> torch.Tensor:
        """Each member's standardised value of its own rows: ``obs`` ``[E_v, B, O]`` -> ``[E_v, B]``."""
        h = self.obs_norm.normalize(obs)
        for layer in self.hidden:
            h = self.activation(layer(h))
        return self.head(h)[..., 0]

    def member_values(self, obs: torch.Tensor) -> torch.Tensor:
        """Each member's value of its own rows: ``obs`` ``[E_v, B, O]`` -> ``[E_v, B]``."""
        return self.standardized(obs) * self.value_norm.std + self.value_norm.mean

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Every member's value of every observation: ``obs`` ``[..., O]`` -> ``[E_v, ...]``."""
        if obs.shape[-1] != self.obs_dim:
            raise ValueError(f"the value takes observations [..., {self.obs_dim}], got {tuple(obs.shape)}")
        lead = obs.shape[:-1]
        flat = obs.reshape(1, -1, self.obs_dim).expand(self.n_members, -1, -1)
        return self.member_values(flat).reshape(self.n_members, *lead)

    def terminal_value(self, obs: torch.Tensor) -> torch.Tensor:
        """The planner's hook (``CEMPlanner(terminal_value=...)``): the members' mean value, less
        ``pessimism`` times their standard deviation, of the last predicted observations ``[E, N, O]``
        (any leading axes) -> ``[E, N]``, on the device and in the dtype of ``obs``."""
        device = next(self.parameters()).device
        with torch.no_grad():
            values = self(obs.to(device, torch.float32))
            value = values.mean(0)
            if self.pessimism != 0 and self.n_members > 1:
                value = value - self.pessimism * values.std(0, correction=0)
        return value.to(obs.device, obs.dtype)

    @torch.no_grad()
    def fit_statistics(self, obs: torch.Tensor, returns: torch.Tensor) -> None:
        """Set the observation standardiser from ``obs`` ``[N, O]`` and the value scale from ``returns`` ``[N]``."""
        self.obs_norm.fit(obs)
        self.value_norm.fit(returns.reshape(-1, 1), min_std=1e-3)

    @torch.no_grad()
    def refit_inputs(self, obs: torch.Tensor) -> None:
        """Standardise on new observations ``[N, O]`` while staying the same function of x (a warm start on
        grown data): the first layer absorbs the change, each input's weights scaled by its new over its
        old standard deviation and the bias taking up the shift of its mean."""
        old_mean, old_std = self.obs_norm.mean.clone(), self.obs_norm.std.clone()
        self.obs_norm.fit(obs)
        first = cast(EnsembleLinear, self.hidden[0])  # ValueConfig asks for at least one hidden layer
        weight, bias = first.weight, first.bias  # [E, O, H], [E, 1, H]
        bias.add_(torch.einsum("i,eio->eo", (self.obs_norm.mean - old_mean) / old_std, weight)[:, None])
        weight.mul_((self.obs_norm.std / old_std)[None, :, None])

    def values_of(self, obs: torch.Tensor) -> torch.Tensor:
        """Every member's value of many observations ``[N, O]`` -> ``[E_v, N]``, in chunks, without gradients."""
        if len(obs) == 0:
            return obs.new_zeros(self.n_members, 0)
        with torch.no_grad():
            return torch.cat([self(chunk) for chunk in obs.split(_EVAL_CHUNK)], dim=1)

    def __repr__(self) -> str:
        return (
            f"ValueEnsemble({self.n_members} x {list(self.config.hidden_sizes)}, gamma={self.discount} per "
            f"{self.dt} s, pessimism={self.pessimism})"
        )


def check_value_matches(planner_config: PlannerConfig, dynamics_dt: float, value: ValueEnsemble) -> None:
    """Check that ``value`` continues the returns of a planner with ``planner_config`` over dynamics of
    step ``dynamics_dt`` seconds (a learned model's ``dt``; the simulator's ``PlannerConfig.dynamics_dt``).

    Raises:
        ValueError: the discounts or the time steps differ; the message names both.
    """
    check_terminal_value(planner_config, dynamics_dt, value.discount, value.dt, "the value")


def planner_config_for(value: ValueEnsemble, config: PlannerConfig, dynamics_dt: float) -> PlannerConfig:
    """``config`` with the value's discount, checked against the dynamics' step (``check_value_matches``):
    the planner setup in which ``value.terminal_value`` is the tail of each plan's return."""
    planned = config.replace(discount=value.discount)
    check_value_matches(planned, dynamics_dt, value)
    return planned


def lambda_returns(
    rewards: torch.Tensor,
    next_values: torch.Tensor,
    continues: torch.Tensor,
    discount: float,
    td_lambda: float,
) -> torch.Tensor:
    """TD(lambda) returns ``G_t = r_t + gamma ((1 - lambda c_t) V(x_{t+1}) + lambda c_t G_{t+1})`` of
    padded episodes, computed backwards in time.

    Args:
        rewards: ``[M, T]`` reward of each step (0 on padding).
        next_values: ``[..., M, T]`` value of the observation each step reaches: 0 where that observation
            ends the episode by termination (and on padding); at a truncated end, its value (bootstrap).
        continues: ``[M, T]`` 1 where step t + 1 belongs to the episode, else 0 (its last step, padding).
        discount: gamma per step.
        td_lambda: lambda (0: ``r_t + gamma V(x_{t+1})``; 1: the discounted rewards to the end plus the
            discounted value there).

    Returns:
        ``[..., M, T]`` returns (0 on padding).
    """
    returns = torch.zeros_like(next_values)
    carry = torch.zeros_like(next_values[..., 0])
    for t in range(rewards.shape[-1] - 1, -1, -1):
        c = continues[:, t]
        carry = rewards[:, t] + discount * ((1 - td_lambda * c) * next_values[..., t] + td_lambda * c * carry)
        returns[..., t] = carry
    return returns


@dataclass
class ValueFit:
    """What ``fit_value`` produced.

    Attributes:
        value: the fitted ensemble (also in ``value.meta["fit"]``: the final metrics).
        metrics: the final metrics: ``td_error_rms`` (rms of ``r + gamma V(x') - V(x)`` over the data,
            averaged over members), ``target_error_rms`` (rms of V against the last refresh's
            lambda-returns), ``value_min``/``value_mean``/``value_max`` (the members' mean over the
            data's observations), ``member_std_mean`` (their spread), ``transitions``, ``updates``.
        history: the same metrics at every refresh of the targets (``update`` says when).
    """

    value: ValueEnsemble
    metrics: dict[str, float]
    history: list[dict[str, float]] = field(default_factory=list)


@dataclass
class _Padded:
    """The data laid out for the backward recursion: episodes as rows of ``T_max`` steps."""

    obs: torch.Tensor  # [N_obs, O] every observation, episodes concatenated
    rewards: torch.Tensor  # [M, T_max]
    continues: torch.Tensor  # [M, T_max]
    next_index: torch.Tensor  # [M, T_max] index into obs of each step's next observation (0 on padding)
    next_mask: torch.Tensor  # [M, T_max] 1 where that next observation has a value (not terminal, not padding)
    trans_obs: torch.Tensor  # [N] index into obs of each transition's observation
    trans_next: torch.Tensor  # [N] ... and of its next observation
    trans_pad: torch.Tensor  # [N] index into the flattened [M, T_max] layout
    trans_reward: torch.Tensor  # [N]
    trans_live: torch.Tensor  # [N] 0 where the next observation is terminal


def _episode_rewards(
    trajectories: Trajectories, rewards: Sequence[np.ndarray] | None, reward: RewardFn | None
) -> list[np.ndarray]:
    if (rewards is None) == (reward is None):
        raise ValueError(
            "give the rewards of the transitions (rewards=, one array per episode) or the task's batched reward "
            "to compute them (reward=, e.g. get_task_spec(task).reward), not both or neither"
        )
    if reward is not None:
        rewards = [
            np.asarray(reward(o[1:].astype(np.float64), a.astype(np.float64)), dtype=np.float64)
            for o, a in zip(trajectories.observations, trajectories.actions, strict=True)
        ]
    assert rewards is not None
    if len(rewards) != len(trajectories.actions):
        raise ValueError(f"{len(rewards)} reward arrays for {len(trajectories.actions)} episodes; give one per episode")
    checked = []
    for i, (r, a) in enumerate(zip(rewards, trajectories.actions, strict=True)):
        r = np.asarray(r, dtype=np.float64).reshape(-1)
        if len(r) != len(a):
            raise ValueError(f"episode {i} has {len(a)} transitions but {len(r)} rewards; give one per transition")
        if not np.isfinite(r).all():
            raise ValueError(f"episode {i}'s rewards contain NaN or inf")
        checked.append(r)
    return checked


def _pad(
    trajectories: Trajectories, rewards: list[np.ndarray], terminated: Sequence[bool], device: torch.device
) -> _Padded:
    lengths = np.array([len(a) for a in trajectories.actions])
    n_ep, t_max = len(lengths), int(lengths.max())
    obs_offset = np.concatenate([[0], np.cumsum(lengths + 1)[:-1]])
    steps = np.arange(t_max)
    inside = steps[None, :] < lengths[:, None]  # [M, T_max]
    next_index = np.where(inside, obs_offset[:, None] + steps[None, :] + 1, 0)
    last = steps[None, :] == lengths[:, None] - 1
    ends = np.asarray(terminated, dtype=bool)[:, None]
    next_mask = inside & ~(last & ends)
    reward_pad = np.zeros((n_ep, t_max))
    reward_pad[inside] = np.concatenate(rewards)
    ep, t = np.nonzero(inside)  # row-major: the transitions in episode order

    def as_long(a: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(a, dtype=torch.long, device=device)

    def as_float(a: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(a, dtype=torch.float32, device=device)

    return _Padded(
        obs=as_float(np.concatenate(trajectories.observations)),
        rewards=as_float(reward_pad),
        continues=as_float(steps[None, :] < lengths[:, None] - 1),
        next_index=as_long(next_index),
        next_mask=as_float(next_mask),
        trans_obs=as_long(obs_offset[ep] + t),
        trans_next=as_long(obs_offset[ep] + t + 1),
        trans_pad=as_long(ep * t_max + t),
        trans_reward=as_float(reward_pad[ep, t]),
        trans_live=as_float(next_mask[ep, t]),
    )


def _targets(values: torch.Tensor, data: _Padded, config: ValueConfig) -> torch.Tensor:
    """Each member's lambda-returns of every transition ``[E_v, N]`` from its values of every observation."""
    next_values = values[:, data.next_index] * data.next_mask  # [E_v, M, T_max]
    returns = lambda_returns(data.rewards, next_values, data.continues, config.discount, config.td_lambda)
    return returns.reshape(len(values), -1)[:, data.trans_pad]


def _metrics(values: torch.Tensor, targets: torch.Tensor | None, data: _Padded, discount: float) -> dict[str, float]:
    """Metrics of values ``[E_v, N_obs]`` of every observation (``targets``: the ones they were fitted to)."""
    v, v_next = values[:, data.trans_obs], values[:, data.trans_next] * data.trans_live
    td = data.trans_reward + discount * v_next - v
    mean = values.mean(0)
    out = {
        "td_error_rms": float(td.pow(2).mean(1).sqrt().mean()),
        "value_min": float(mean.min()),
        "value_mean": float(mean.mean()),
        "value_max": float(mean.max()),
        "member_std_mean": float(values.std(0, correction=0).mean()) if len(values) > 1 else 0.0,
    }
    if targets is not None:
        out["target_error_rms"] = float((v - targets).pow(2).mean(1).sqrt().mean())
    return out


def fit_value(
    trajectories: Trajectories,
    rewards: Sequence[np.ndarray] | None = None,
    *,
    reward: RewardFn | None = None,
    config: ValueConfig | None = None,
    warm_start: ValueEnsemble | None = None,
    terminated: Sequence[bool] | None = None,
) -> ValueFit:
    """Fit a value ensemble to real transitions by TD(lambda) (the module's docstring says why).

    Args:
        trajectories: the episodes at the planner's model step (``Trajectories.subsample`` to it); their
            ``dt`` becomes the value's.
        rewards: the reward of every transition, one array ``[T_i]`` per episode, at that step; or
        reward: the task's batched reward ``reward(next_obs [T, O], action [T, A]) -> [T]`` to compute them
            (``get_task_spec(task).reward``: the reward the planner sums).
        config: the value and its fitting (default ``ValueConfig()``).
        warm_start: a fitted value of the same architecture, discount and step to continue from (the agent
            refits it every round): its weights and value scale, re-standardised on these observations
            without changing the function (``ValueEnsemble.refit_inputs``).
        terminated: per episode, whether it ended by termination (its last observation has value 0).
            Default none did: a time limit truncates an episode, and its last observation bootstraps.

    Returns:
        The value, its final metrics and the metrics of every refresh. The same inputs and seed give the
        same value (on the CPU).
    """
    config = ValueConfig() if config is None else config
    if not isinstance(trajectories, Trajectories):
        raise ValueError(f"trajectories must be mbrl_gym.models.data.Trajectories, got {type(trajectories).__name__}")
    terminated = [False] * len(trajectories.actions) if terminated is None else list(terminated)
    if len(terminated) != len(trajectories.actions):
        raise ValueError(f"{len(terminated)} terminated flags for {len(trajectories.actions)} episodes; give one each")
    if any(len(a) == 0 for a in trajectories.actions):
        raise ValueError("an episode has no transitions; drop it")
    episode_rewards = _episode_rewards(trajectories, rewards, reward)
    device = resolve_device(config.device, "ValueConfig.device")
    data = _pad(trajectories, episode_rewards, terminated, device)

    with torch.random.fork_rng(devices=[]):  # seeded weights, without touching the caller's global generator
        torch.manual_seed(config.seed)
        value = ValueEnsemble(config, trajectories.obs_dim, trajectories.dt)
    if warm_start is None:
        # The scale of the returns before any value is known: the discounted rewards to each episode's end.
        zero = torch.zeros_like(data.rewards)
        first_returns = lambda_returns(data.rewards, zero, data.continues, config.discount, 1.0)
        value.fit_statistics(data.obs, first_returns.reshape(-1)[data.trans_pad])
    else:
        _check_warm_start(warm_start, config, trajectories)
        value.load_state_dict(warm_start.state_dict())
        value.refit_inputs(data.obs.cpu())
    value.to(device).train()
    value.meta = {"transitions": trajectories.n_transitions, "episodes": len(trajectories.actions)}

    generator = torch.Generator(device=device).manual_seed(config.seed)
    optimizer = torch.optim.Adam(value.parameters(), lr=config.learning_rate)
    n_transitions = len(data.trans_obs)
    history: list[dict[str, float]] = []
    targets: torch.Tensor | None = None
    update = 0
    while True:
        values = value.values_of(data.obs)  # the frozen copy the next targets come from
        metrics = {"update": float(update), **_metrics(values, targets, data, config.discount)}
        if not all(math.isfinite(v) for v in metrics.values()):
            raise RuntimeError(f"the value diverged by update {update} ({metrics}); lower ValueConfig.learning_rate")
        history.append(metrics)
        if update >= config.n_updates:
            break
        targets = _targets(values, data, config)
        scaled_targets = (targets - value.value_norm.mean) / value.value_norm.std
        for _ in range(min(config.target_period, config.n_updates - update)):
            pick = torch.randint(
                n_transitions, (config.n_members, config.batch_size), generator=generator, device=device
            )
            predicted = value.standardized(data.obs[data.trans_obs[pick]])
            loss = (predicted - scaled_targets.gather(1, pick)).pow(2).mean()
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            if config.grad_clip > 0:
                nn.utils.clip_grad_norm_(value.parameters(), config.grad_clip)
            optimizer.step()
            update += 1
    value.eval()
    final = {k: v for k, v in history[-1].items() if k != "update"}
    final |= {"transitions": float(n_transitions), "updates": float(update)}
    value.meta["fit"] = final
    return ValueFit(value, final, history)


def _check_warm_start(warm_start: ValueEnsemble, config: ValueConfig, trajectories: Trajectories) -> None:
    mine = (tuple(config.hidden_sizes), config.activation, config.n_members, config.discount)
    theirs = (
        tuple(warm_start.config.hidden_sizes),
        warm_start.config.activation,
        warm_start.n_members,
        warm_start.discount,
    )
    if mine != theirs or warm_start.obs_dim != trajectories.obs_dim:
        raise ValueError(
            f"warm_start is a value of (hidden sizes, activation, members, discount) {theirs} over "
            f"{warm_start.obs_dim} observations; this fit builds {mine} over {trajectories.obs_dim}: warm-start "
            "from a value of the same configuration and task"
        )
    if not math.isclose(warm_start.dt, trajectories.dt, rel_tol=1e-9):
        raise ValueError(
            f"warm_start sums rewards {warm_start.dt} s apart, the trajectories are {trajectories.dt} s apart; "
            "fit on trajectories at the value's step"
        )


def save_value(value: ValueEnsemble, path: str | Path, meta: dict[str, Any] | None = None) -> None:
    """Write ``value`` to ``path`` (torch) and its description to ``path`` with suffix ``.json``, atomically.

    Args:
        value: the fitted ensemble.
        path: the file, e.g. ``run/value.pt``.
        meta: what a user of the value should know (task, dataset), merged over ``value.meta``.
    """
    path = Path(path)
    payload = _payload(value, meta)
    atomic_write_bytes(path, _torch_bytes(payload))
    atomic_write_json(path.with_suffix(".json"), {k: v for k, v in payload.items() if k != "state_dict"})


def value_bytes(value: ValueEnsemble, meta: dict[str, Any] | None = None) -> bytes:
    """The file ``save_value`` writes, as bytes (for an archive such as a saved agent's zip)."""
    return _torch_bytes(_payload(value, meta))


def _payload(value: ValueEnsemble, meta: dict[str, Any] | None) -> dict[str, Any]:
    return {
        "format": FORMAT,
        "value_config": value.config.replace(pessimism=value.pessimism).to_dict(),
        "obs_dim": value.obs_dim,
        "dt": value.dt,
        "meta": {**value.meta, **(meta or {})},
        "state_dict": {k: v.detach().cpu() for k, v in value.state_dict().items()},
    }


def _torch_bytes(payload: dict[str, Any]) -> bytes:
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    return buffer.getvalue()


def load_value(
    path: str | Path, device: str | torch.device = "cpu", *, remedy: str = "fit the value again (fit_value)"
) -> ValueEnsemble:
    """The value saved at ``path`` by ``save_value``, in eval mode on ``device``, with its ``meta``.

    Raises:
        FileNotFoundError: nothing at ``path``.
        ValueError: a corrupt or foreign file, one line naming it and ``remedy``.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no value at {path}")
    resolved = resolve_device(device)
    payload = load_torch_file(path, resolved, "not a readable mbrl_gym value file", remedy)
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise ValueError(f"{path} is not an mbrl_gym value ensemble (expected format {FORMAT}); {remedy}")
    try:
        value = ValueEnsemble(ValueConfig.from_dict(payload["value_config"]), payload["obs_dim"], payload["dt"])
        value.load_state_dict(payload["state_dict"])
    except (KeyError, RuntimeError, ValueError) as error:
        reason = " ".join(str(error).split())
        raise ValueError(f"{path}: the stored value does not fit its configuration ({reason}); {remedy}") from None
    value.meta = dict(payload.get("meta", {}))
    return value.to(resolved).eval()
