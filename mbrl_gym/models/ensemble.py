"""An ensemble of feed-forward dynamics models with stacked weights.

Every member is an MLP from the standardised (observation, action) to the standardised rate of
change f; the next observation is x_{t+1} = x_t + dt * f (an integrator). All members run in one
batched matmul (``torch.baddbmm`` on ``[E, in, out]`` weights), never a Python loop over them.
Tensors carry the member axis first: ``[E, B, ...]``. Observation entries that are raw angles of unlimited
hinges (``ModelConfig.angle_dims``) enter the network as (cos, sin); the integrator stays on the raw angle.
"""

from __future__ import annotations

import math
from typing import Any, cast

import torch
from torch import nn
from torch.nn import functional as F

from mbrl_gym.models.config import ModelConfig

_ACTIVATIONS = {"silu": nn.SiLU, "relu": nn.ReLU, "elu": nn.ELU}
_Layer = tuple[torch.Tensor, torch.Tensor]  # a fused layer's (weight, bias)
_MIN_NORM = 1e-6  # a (cosine, sine) pair predicted at the origin keeps its (zero) direction, not a NaN


class EnsembleLinear(nn.Module):
    """E independent affine maps applied at once: ``[E, B, in] -> [E, B, out]``."""

    def __init__(self, n_members: int, in_features: int, out_features: int):
        super().__init__()
        self.weight = nn.Parameter(torch.empty(n_members, in_features, out_features))
        self.bias = nn.Parameter(torch.empty(n_members, 1, out_features))
        # nn.Linear's default initialisation, drawn independently per member.
        bound = 1.0 / math.sqrt(in_features)
        nn.init.uniform_(self.weight, -bound, bound)
        nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # Training keeps one bmm over the members: cutting rows into thread-balanced chunks (as the
        # inference rollout does) costs more in weight copies and their backward than it saves here.
        return torch.baddbmm(self.bias, x, self.weight)


def balanced_chunks(n_members: int, n_rows: int, device: torch.device) -> int:
    """Into how many chunks to cut each member's rows so a CPU ``bmm`` over ``members x chunks``
    matrices shares out evenly over the threads (it parallelises over that axis: 5 members on 2
    threads leave one thread idle a sixth of the time). 1 where it would not help. Used by the
    inference rollout, where the weights are rearranged once per rollout, not once per step."""
    if device.type != "cpu" or n_members == 1:
        return 1
    threads = torch.get_num_threads()
    chunks = threads // math.gcd(n_members, threads)
    return chunks if chunks > 1 and n_rows % chunks == 0 and n_rows // chunks >= 32 else 1


class Standardizer(nn.Module):
    """Mean and standard deviation of a quantity, stored with the model (buffers)."""

    mean: torch.Tensor
    std: torch.Tensor

    def __init__(self, size: int):
        super().__init__()
        self.register_buffer("mean", torch.zeros(size))
        self.register_buffer("std", torch.ones(size))

    def fit(self, data: torch.Tensor, min_std: float = 1e-6) -> None:
        """Set from samples ``[N, size]``; near-constant entries keep a floor so division is safe."""
        self.mean.copy_(data.mean(0))
        self.std.copy_(data.std(0).clamp_min(min_std))

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean) / self.std

    def denormalize(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.std + self.mean


def bounded_std(raw: torch.Tensor, sigma_min: float, sigma_max: float) -> torch.Tensor:
    """A standard deviation softly clamped to [sigma_min, sigma_max] by two softplus functions.

    The inner softplus pulls values above ``sigma_max`` down towards it, the outer keeps the
    result above ``sigma_min`` exactly (what keeps the likelihood finite); the upper bound is
    soft, overshooting by at most ``log(1 + exp(-(sigma_max - sigma_min)))``.
    """
    upper_clamped = sigma_max - F.softplus(sigma_max - raw)
    return sigma_min + F.softplus(upper_clamped - sigma_min)


class DynamicsEnsemble(nn.Module):
    """E feed-forward models of x_{t+1} = x_t + dt * f(x_t, u_t), deterministic or Gaussian.

    Args:
        config: architecture, kind, members and time step.
        obs_dim, action_dim: sizes of observations and actions.

    The network's observation input is ``features(obs)``: ``obs`` itself, or, with ``config.angle_dims``, ``obs``
    with those angles replaced by their cosines and their sines appended (``n_features = obs_dim + len(angle_dims)``
    entries). The standardisers of inputs and targets and the data statistics the losses use
    (``obs_var``, the diagonal variance; ``obs_chol``, the Cholesky factor of the covariance,
    for input noise) are buffers, set from training data by ``fit_statistics``.
    """

    angle_index: torch.Tensor  # ``config.angle_dims`` as a tensor (not saved: the config holds it)
    # The constraints as tensors (not saved either): per-entry bounds, -inf / inf where unlimited, and the
    # cosine and the sine index of every unit pair, so that each constraint is a fixed few ops however many
    # entries it covers (the walker has 7 pairs).
    lower_bounds: torch.Tensor
    upper_bounds: torch.Tensor
    cosine_index: torch.Tensor
    sine_index: torch.Tensor
    obs_var: torch.Tensor  # buffers: the data's per-dimension variance and its covariance's Cholesky factor
    obs_chol: torch.Tensor

    def __init__(self, config: ModelConfig, obs_dim: int, action_dim: int):
        super().__init__()
        self.config = config
        self.obs_dim, self.action_dim = obs_dim, action_dim
        self.n_members, self.dt = config.n_members, config.dt
        self.stochastic = config.kind == "stochastic"
        self.angle_dims = list(config.angle_dims)
        if self.angle_dims and max(self.angle_dims) >= obs_dim:
            raise ValueError(
                f"ModelConfig.angle_dims {config.angle_dims} indexes past the observation's {obs_dim} entries"
            )
        self.n_features = obs_dim + len(self.angle_dims)
        self.register_buffer("angle_index", torch.tensor(self.angle_dims, dtype=torch.long), persistent=False)
        self.position_limits = [(int(i), float(low), float(high)) for i, low, high in config.position_limits]
        if self.position_limits and max(i for i, _, _ in self.position_limits) >= obs_dim:
            raise ValueError(
                f"ModelConfig.position_limits {config.position_limits} indexes past the observation's {obs_dim} entries"
            )
        self.unit_pairs = [(int(i), int(j)) for i, j in config.unit_pairs]
        if self.unit_pairs and max(max(pair) for pair in self.unit_pairs) >= obs_dim:
            raise ValueError(
                f"ModelConfig.unit_pairs {config.unit_pairs} indexes past the observation's {obs_dim} entries"
            )
        lower, upper = torch.full((obs_dim,), -math.inf), torch.full((obs_dim,), math.inf)
        for index, low, high in self.position_limits:
            lower[index], upper[index] = low, high
        self.register_buffer("lower_bounds", lower, persistent=False)
        self.register_buffer("upper_bounds", upper, persistent=False)
        cosines, sines = [i for i, _ in self.unit_pairs], [j for _, j in self.unit_pairs]
        self.register_buffer("cosine_index", torch.tensor(cosines, dtype=torch.long), persistent=False)
        self.register_buffer("sine_index", torch.tensor(sines, dtype=torch.long), persistent=False)
        self.obs_norm = Standardizer(self.n_features)  # over features(obs)
        self.action_norm = Standardizer(action_dim)
        self.target_norm = Standardizer(obs_dim)
        self.register_buffer("obs_var", torch.ones(obs_dim))
        self.register_buffer("obs_chol", torch.eye(obs_dim))
        sizes = [self.n_features + action_dim, *config.hidden_sizes]
        self.hidden = nn.ModuleList(
            EnsembleLinear(self.n_members, a, b) for a, b in zip(sizes, sizes[1:], strict=False)
        )
        self.activation = _ACTIVATIONS[config.activation]()
        self._activation_inplace = _ACTIVATIONS[config.activation](inplace=True)  # inference only
        self.head = EnsembleLinear(self.n_members, sizes[-1], obs_dim * (2 if self.stochastic else 1))

    # -- statistics ---------------------------------------------------------------------------------

    @torch.no_grad()
    def fit_statistics(self, obs: torch.Tensor, actions: torch.Tensor, next_obs: torch.Tensor) -> None:
        """Set every standardiser and data statistic from transitions ``[N, ...]`` (model-step apart)."""
        self.obs_norm.fit(self.features(obs))
        self.action_norm.fit(actions)
        self.target_norm.fit((next_obs - obs) / self.dt)
        self.obs_var.copy_(obs.var(0).clamp_min(1e-12))
        covariance = torch.cov(obs.T.double()) if obs.shape[1] > 1 else obs.var(0, keepdim=True)[None].double()
        covariance = covariance + 1e-9 * torch.eye(self.obs_dim, dtype=torch.float64)
        self.obs_chol.copy_(torch.linalg.cholesky(covariance).float())

    @torch.no_grad()
    def refit_statistics(self, obs: torch.Tensor, actions: torch.Tensor, next_obs: torch.Tensor) -> None:
        """``fit_statistics`` on new transitions, keeping what the trained model predicts.

        A warm-started model (an agent retraining on its growing data) needs statistics of the new
        data, but new standardisers alone would change every prediction. The first layer and the
        head absorb the change instead: the weights of each input are scaled by its new over its old
        standard deviation and the bias takes up the shift of its mean (the head likewise for the
        targets), so the model is the same function of (x, u) before and after. A stochastic
        model's predicted standard deviation is bounded non-linearly and is left in its standardised
        units (it changes by the ratio of the targets' spreads).
        """
        old_in = self._input_standardization()
        old_target = self.target_norm.mean.clone(), self.target_norm.std.clone()
        self.fit_statistics(obs, actions, next_obs)
        new_in = self._input_standardization()
        first = cast(EnsembleLinear, self.hidden[0] if len(self.hidden) else self.head)
        weight, bias = first.weight, first.bias  # [E, in, out], [E, 1, out]
        bias.add_(torch.einsum("i,eio->eo", (new_in[0] - old_in[0]) / old_in[1], weight)[:, None])
        weight.mul_((new_in[1] / old_in[1])[None, :, None])
        # The head's mean outputs (all of them for a deterministic model) in target units.
        scale = old_target[1] / self.target_norm.std
        shift = (old_target[0] - self.target_norm.mean) / self.target_norm.std
        head_w, head_b = self.head.weight[..., : self.obs_dim], self.head.bias[..., : self.obs_dim]
        head_w.mul_(scale)
        head_b.mul_(scale).add_(shift)

    def _input_standardization(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and standard deviation of the network's input, observation then action entries."""
        mean = torch.cat([self.obs_norm.mean, self.action_norm.mean])
        std = torch.cat([self.obs_norm.std, self.action_norm.std])
        return mean, std

    # -- prediction ---------------------------------------------------------------------------------

    def features(self, obs: torch.Tensor, dim: int = -1) -> torch.Tensor:
        """The network's observation input from raw observations (entries along ``dim``): ``obs``, or with
        ``angle_dims`` the angles' cosines in their place and their sines appended."""
        if not self.angle_dims:
            return obs
        angles = obs.index_select(dim, self.angle_index)
        features = torch.cat([obs, angles.sin()], dim=dim)
        features.narrow(dim, 0, self.obs_dim).index_copy_(dim, self.angle_index, angles.cos())
        return features

    def forward(self, obs: torch.Tensor, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Standardised rate ``[E, B, obs_dim]`` and, for stochastic models, its standard deviation."""
        h = torch.cat([self.obs_norm.normalize(self.features(obs)), self.action_norm.normalize(actions)], dim=-1)
        for layer in self.hidden:
            h = self.activation(layer(h))
        out = self.head(h)
        if not self.stochastic:
            return out, None
        mean, raw_std = out.chunk(2, dim=-1)
        return mean, bounded_std(raw_std, self.config.sigma_min, self.config.sigma_max)

    def step(
        self,
        obs: torch.Tensor,
        actions: torch.Tensor,
        sample: bool = False,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """Next observations ``[E, B, obs_dim]`` from ``obs`` and ``actions`` of shape ``[E, B, .]``.

        ``sample`` draws the stochastic model's noise (a fresh draw per call, i.e. per step);
        otherwise the mean is used.
        """
        mean, std = self(obs, actions)
        if sample and std is not None:
            noise = torch.randn(mean.shape, generator=generator, device=mean.device, dtype=mean.dtype)
            mean = mean + std * noise
        return self.constrain(obs + self.dt * self.target_norm.denormalize(mean))

    def with_config(self, **fields: Any) -> DynamicsEnsemble:
        """A copy with the same weights (and device) under this config with ``fields`` replaced: those that do not
        change the network's shapes, e.g. ``unit_pairs`` or ``position_limits`` for a model trained without them."""
        model = DynamicsEnsemble(self.config.replace(**fields), self.obs_dim, self.action_dim)
        model.load_state_dict(self.state_dict())
        return model.to(self.angle_index.device).train(self.training)

    def constrain(self, obs: torch.Tensor, dim: int = -1) -> torch.Tensor:
        """``obs`` (entries along ``dim``) with each ``position_limits`` entry clipped to its range and each
        ``unit_pairs`` pair scaled onto the unit circle; ``obs`` itself where there are neither. Out of place, so
        gradients flow through."""
        if self.position_limits:
            shape = [1] * obs.dim()
            shape[dim] = self.obs_dim  # the bounds along ``dim``, broadcast over the rest
            obs = obs.clamp(self.lower_bounds.view(shape), self.upper_bounds.view(shape))
        if self.unit_pairs:
            cosine, sine = obs.index_select(dim, self.cosine_index), obs.index_select(dim, self.sine_index)
            norm = torch.hypot(cosine, sine).clamp_min(_MIN_NORM)
            obs = obs.index_copy(dim, self.cosine_index, cosine / norm).index_copy(dim, self.sine_index, sine / norm)
        return obs

    def rollout(
        self,
        obs0: torch.Tensor,
        actions: torch.Tensor,
        sample: bool = False,
        generator: torch.Generator | None = None,
        compute_dtype: torch.dtype = torch.float32,
    ) -> torch.Tensor:
        """Open-loop predictions ``[E, B, T, obs_dim]`` from ``obs0`` ``[E, B, obs_dim]`` (or
        ``[B, obs_dim]``, shared by all members) under ``actions`` ``[E, B, T, A]`` (or ``[B, T, A]``).

        Without gradients, predictions take a fused path (``_fused_rollout``) that gives the
        same means to float rounding in about half the time (sampled noise is drawn in another
        order, so sampled rollouts differ from stepping with the same generator, not in law).

        Args:
            compute_dtype: dtype of the network's matmuls and activations on the fused path
                (``torch.bfloat16``: weight copies made once per rollout); the state, the
                integrator and the returned predictions stay float32. Only without gradients.
        """
        obs = obs0.expand(self.n_members, *obs0.shape[-2:]) if obs0.dim() == 2 else obs0
        if not torch.is_grad_enabled():
            return self._fused_rollout(obs, actions, sample and self.stochastic, generator, compute_dtype)
        if compute_dtype != torch.float32:
            raise ValueError(f"compute_dtype {compute_dtype} needs torch.no_grad(); with gradients use float32")
        if actions.dim() == 3:
            actions = actions.expand(self.n_members, *actions.shape)
        predictions = []
        for t in range(actions.shape[2]):
            obs = self.step(obs, actions[:, :, t], sample, generator)
            predictions.append(obs)
        return torch.stack(predictions, dim=2)

    def _fused_layers(self, chunks: int, sample: bool, compute_dtype: torch.dtype) -> list[_Layer]:
        """The fused rollout's ``(weight, bias)`` per layer, each repeated for ``chunks`` chunks
        per member (member e's weights serve chunks ``e * s ... e * s + s - 1``):

        - the input standardiser is folded into the first layer, the target standardiser and
          ``dt`` into the head, which is transposed (``[E, O, H]``, bias ``[E, O, 1]``);
        - a stochastic head's second half (raw sigma) is appended unscaled, only when sampling;
        - weights and hidden biases are cast to ``compute_dtype``; the head's bias stays float32,
          as it is added to the float32 state.
        """
        hidden_layers = cast(list[EnsembleLinear], list(self.hidden))  # a ModuleList iterates as plain Modules
        n_obs, first = self.obs_dim, hidden_layers[0]
        in_scale = 1 / torch.cat([self.obs_norm.std, self.action_norm.std])
        in_shift = torch.cat([self.obs_norm.mean, self.action_norm.mean]) * in_scale
        w_in = first.weight * in_scale[:, None]  # [E, F + A, H], F the observation features
        b_in = first.bias - (in_shift @ first.weight)[:, None]  # [E, 1, H]
        # next = obs + dt * (mean * std_f + mean_f) [+ dt * std_f * sigma * noise], transposed.
        head_rows = 2 * n_obs if sample else n_obs
        head_w = self.head.weight[..., :head_rows].clone()
        head_b = self.head.bias[..., :head_rows].clone()
        head_w[..., :n_obs] *= self.dt * self.target_norm.std
        head_b[..., :n_obs] = (head_b[..., :n_obs] * self.target_norm.std + self.target_norm.mean) * self.dt
        head_w, head_b = head_w.transpose(1, 2), head_b.transpose(1, 2)
        layers = [(w_in, b_in), *((layer.weight, layer.bias) for layer in hidden_layers[1:]), (head_w, head_b)]
        layers = [(w.repeat_interleave(chunks, 0), b.repeat_interleave(chunks, 0)) for w, b in layers]
        if compute_dtype == torch.float32:
            return layers
        *body, (head_w, head_b) = layers
        return [(w.to(compute_dtype), b.to(compute_dtype)) for w, b in body] + [(head_w.to(compute_dtype), head_b)]

    def _fused_rollout(
        self,
        obs: torch.Tensor,
        actions: torch.Tensor,
        sample: bool = False,
        generator: torch.Generator | None = None,
        compute_dtype: torch.dtype = torch.float32,
    ) -> torch.Tensor:
        """``rollout`` without gradients, rearranged for speed on CPU (same numbers to float
        rounding):

        - the standardisers and ``dt`` are folded into the first and last layers
          (``_fused_layers``), and activations run in place;
        - the network's input is kept transposed, ``[E, F + A, B]``: a matmul with a 5-column
          output is several times slower than the same product with its operands swapped;
        - ``bmm`` + ``add_`` instead of ``baddbmm``, which first copies its broadcast input;
        - the batch is cut into ``s`` chunks so the ``E * s`` matmuls of a ``bmm`` share out
          evenly over the threads (5 members on 2 threads leave one idle 1/6 of the time);
        - in a ``compute_dtype`` other than float32, the network runs in it and its output is
          added to the float32 state (the integrator and every prediction stay float32).
        """
        n_obs, n_members, n_seq, n_steps = self.obs_dim, obs.shape[0], obs.shape[1], actions.shape[-2]
        n_features = self.n_features
        chunks = balanced_chunks(n_members, n_seq, obs.device)
        (w_in, b_in), *hidden, (head_w, head_b) = self._fused_layers(chunks, sample, compute_dtype)
        noise_scale = (self.dt * self.target_norm.std)[:, None]  # [O, 1]
        activation, low_precision = self._activation_inplace, compute_dtype != torch.float32
        per_chunk = n_seq // chunks
        # [(E,) B, T, A] -> [T, E * s, A, B / s]
        actions = actions.expand(n_members, *actions.shape[-3:]) if actions.dim() == 3 else actions
        actions_t = actions.reshape(n_members * chunks, per_chunk, n_steps, -1).permute(2, 0, 3, 1).contiguous()
        inputs = obs.new_empty(n_members * chunks, n_features + self.action_dim, per_chunk)
        state = obs.reshape(n_members * chunks, per_chunk, n_obs).transpose(1, 2)  # [E * s, O, B / s]
        inputs[:, :n_features] = self.features(state, dim=1)
        out = obs.new_empty(n_steps, n_members * chunks, n_obs, per_chunk)
        for t in range(n_steps):
            inputs[:, n_features:] = actions_t[t]
            h = activation(torch.bmm(inputs.transpose(1, 2).to(compute_dtype), w_in).add_(b_in))
            for weight, bias in hidden:
                h = activation(torch.bmm(h, weight).add_(bias))
            if sample:
                head = torch.bmm(head_w, h.transpose(1, 2)).float().add_(head_b)
                sigma = bounded_std(head[:, n_obs:], self.config.sigma_min, self.config.sigma_max)
                noise = torch.randn(sigma.shape, generator=generator, device=sigma.device, dtype=sigma.dtype)
                x_t = torch.add(head[:, :n_obs], state, out=out[t]).add_(sigma.mul_(noise).mul_(noise_scale))
            elif low_precision:
                delta = torch.bmm(head_w, h.transpose(1, 2))
                x_t = torch.add(delta, state, out=out[t]).add_(head_b)
            else:
                x_t = torch.bmm(head_w, h.transpose(1, 2), out=out[t]).add_(state).add_(head_b)
            if self.position_limits:
                torch.clamp(x_t, self.lower_bounds[:, None], self.upper_bounds[:, None], out=x_t)
            if self.unit_pairs:
                cosine, sine = x_t.index_select(1, self.cosine_index), x_t.index_select(1, self.sine_index)
                norm = torch.hypot(cosine, sine).clamp_min_(_MIN_NORM)
                x_t.index_copy_(1, self.cosine_index, cosine.div_(norm))
                x_t.index_copy_(1, self.sine_index, sine.div_(norm))
            state = x_t
            inputs[:, :n_features] = self.features(x_t, dim=1)
        # [T, E * s, O, B / s] -> [E, B, T, O]
        return (
            out.view(n_steps, n_members, chunks, n_obs, per_chunk)
            .permute(1, 2, 4, 0, 3)
            .reshape(n_members, n_seq, n_steps, n_obs)
        )

    def input_noise(self, obs: torch.Tensor, scale: float, generator: torch.Generator | None = None) -> torch.Tensor:
        """``obs`` plus ``scale * L_D @ omega``, omega standard normal (noise along the data's covariance)."""
        if scale == 0:
            return obs
        omega = torch.randn(obs.shape, generator=generator, device=obs.device, dtype=obs.dtype)
        return obs + scale * omega @ self.obs_chol.T
