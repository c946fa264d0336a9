"""``algo=ppo``: PPO (Schulman et al. 2017) through TorchRL's ``ClipPPOLoss`` and ``GAE``, with the
defaults of TorchRL's sota-implementations/ppo (ppo_mujoco.py, utils_mujoco.py, config_mujoco.yaml).

An on-policy algorithm of the online recipe: :class:`PPOLearner` trains on each collected batch of
``algo.frames_per_batch`` frames (2048) for ``algo.num_epochs`` epochs (10) of minibatches of
``algo.minibatch_size`` (64), each epoch a new permutation of the batch, GAE (gamma, lambda 0.95, not
averaged) recomputed with the current critic at every epoch. The loss is ``ClipPPOLoss`` (clip 0.2,
critic coefficient 0.25, no entropy bonus, l2 critic loss, advantages normalized per minibatch); one
Adam (lr 3e-4, eps 1e-5) steps the actor and the critic on the sum of the loss terms, its learning
rate annealed linearly to 0 over the run's updates; no gradient clipping unless ``algo.max_grad_norm``.

The networks are TorchRL's: 64x64 tanh MLPs with orthogonal initialization (gain 1 for the actor,
0.01 for the critic, biases 0), a TanhNormal actor with a state-independent scale
(``algo.distribution=tanh_normal``). ``algo.distribution=normal`` gives CleanRL's actor instead: a
Normal in action space whose samples the env clips to the action bounds (the stored action, and its
log-prob, are the sample's); RPO uses it. The observations
are standardized by an :class:`ObservationNormalizer` placed first in both networks (one instance) in
place of TorchRL's ``VecNorm`` transform of the env: the statistics move only when the learner is
given a batch, so the collector, the evaluation and a restored policy see raw observations and the
learner's frozen statistics.
"""

from __future__ import annotations

import contextlib
from collections.abc import Mapping
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import AddStateIndependentNormalScale, TensorDictModule
from torch import nn
from torchrl.modules import MLP, IndependentNormal, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from torchrl_atq.recipes.algorithms.base import Algorithm, register
from torchrl_atq.recipes.training.models import ACTIVATIONS, _activation

__all__ = [
    "DISTRIBUTIONS",
    "LOGGED_KEYS",
    "ObservationNormalizer",
    "PPOLearner",
    "check",
    "make_learner",
    "make_loss",
    "make_models",
]

#: the outputs :meth:`PPOLearner.learn` returns (means over the batch's updates)
LOGGED_KEYS = (
    "loss_objective",
    "loss_critic",
    "loss_entropy",
    "entropy",
    "kl_approx",
    "clip_fraction",
    "explained_variance",
    "lr",
)


#: ``algo.distribution``'s choices: the actor's distribution over the pre-tanh or the action space
DISTRIBUTIONS = ("tanh_normal", "normal")


class ObservationNormalizer(nn.Module):
    """Standardizes observations with running statistics: ``clamp((x - mean) / std, -clip, clip)``.

    The mean and the variance are those of every observation given to :meth:`update` (Chan et al.'s
    parallel update of Welford's algorithm, exact: no decay), held in float64 buffers (``loc``,
    ``var``, ``count``) so that they are saved with the module's ``state_dict``. The std is
    ``sqrt(max(var, eps))``, TorchRL's ``VecNorm`` formula. Before any update the statistics are
    ``mean 0, var 1``: the observations pass through clipped only. :meth:`forward` never changes them.

    Args:
        obs_dim: the observation's size (its last dimension).
        eps: the lower bound of the variance (1e-2 as TorchRL's PPO: a std of at least 0.1).
        clip: the bound of the standardized values (10).
        device: where the buffers live.

    Examples:
        >>> norm = ObservationNormalizer(2)
        >>> norm.update(torch.tensor([[1.0, 10.0], [3.0, 10.0]]))
        >>> norm.loc.tolist(), norm.var.tolist(), int(norm.count)
        ([2.0, 10.0], [1.0, 0.0], 2)
        >>> norm(torch.tensor([[3.0, 11.0]]))
        tensor([[ 1., 10.]])
    """

    def __init__(self, obs_dim: int, eps: float = 1e-2, clip: float = 10.0, device=None) -> None:
        super().__init__()
        self.eps = float(eps)
        self.clip = float(clip)
        self.register_buffer("loc", torch.zeros(obs_dim, dtype=torch.float64, device=device))
        self.register_buffer("var", torch.ones(obs_dim, dtype=torch.float64, device=device))
        self.register_buffer("count", torch.zeros((), dtype=torch.float64, device=device))

    @torch.no_grad()
    def update(self, observations: torch.Tensor) -> None:
        """Merge ``observations`` (``[..., obs_dim]``) into the statistics, in place (the buffers keep
        their storage: copies that share it, as a TorchRL loss's functional parameters, follow)."""
        x = observations.reshape(-1, self.loc.shape[-1]).to(torch.float64)
        n = x.shape[0]
        if n == 0:
            return
        batch_mean = x.mean(0)
        batch_var = x.var(0, unbiased=False)
        total = self.count + n
        delta = batch_mean - self.loc
        m2 = self.var * self.count + batch_var * n + delta.pow(2) * self.count * n / total
        self.loc.add_(delta * n / total)
        self.var.copy_(m2 / total)
        self.count.copy_(total)

    def scale(self) -> torch.Tensor:
        """The std the observations are divided by: ``sqrt(max(var, eps))``."""
        return self.var.clamp_min(self.eps).sqrt()

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        loc = self.loc.to(observation.dtype)
        scale = self.scale().to(observation.dtype)
        return ((observation - loc) / scale).clamp(-self.clip, self.clip)

    def extra_repr(self) -> str:
        return f"obs_dim={self.loc.shape[-1]}, eps={self.eps:g}, clip={self.clip:g}"


def _orthogonal_(mlp: nn.Module, gain: float) -> nn.Module:
    for layer in mlp.modules():
        if isinstance(layer, nn.Linear):
            nn.init.orthogonal_(layer.weight, gain)
            nn.init.zeros_(layer.bias)
    return mlp


def build_models(
    settings: Mapping[str, Any],
    obs_dim: int,
    action_spec,
    device,
    loc_module: nn.Module | None = None,
) -> tuple[ProbabilisticActor, ValueOperator]:
    """PPO's ``(actor, critic)`` of ``settings`` (``num_cells``, ``depth``, ``activation``,
    ``normalize_observations``, ``distribution``); ``loc_module``, if given, is applied to the actor's
    loc before the scale is added (RPO's perturbation).

    ``distribution``: ``"tanh_normal"`` (TorchRL's PPO: a TanhNormal over the action bounds) or
    ``"normal"`` (CleanRL's: an unbounded Normal, its samples clipped by the env:
    ``make_env(clip_actions=True)``, and its deterministic action, the mean, by the evaluation env)."""
    act = _activation(settings["activation"])
    cells = [int(settings["num_cells"])] * int(settings["depth"])
    action_dim = int(action_spec.shape[-1])
    normalizer = ObservationNormalizer(obs_dim, device=device) if settings["normalize_observations"] else None
    pre = [normalizer] if normalizer is not None else []

    policy_mlp = _orthogonal_(
        MLP(in_features=obs_dim, out_features=action_dim, num_cells=cells, activation_class=act, device=device), 1.0
    )
    mid = [loc_module] if loc_module is not None else []
    policy_net = nn.Sequential(
        *pre, policy_mlp, *mid, AddStateIndependentNormalScale(action_dim, scale_lb=1e-8, device=device)
    )
    spec = action_spec.to(device)
    distribution = settings.get("distribution", "tanh_normal")
    if distribution not in DISTRIBUTIONS:
        raise ValueError(f"algo.distribution must be one of {', '.join(DISTRIBUTIONS)}, got {distribution!r}.")
    if distribution == "tanh_normal":
        dist_class, dist_kwargs = TanhNormal, {"low": spec.space.low, "high": spec.space.high, "tanh_loc": False}
    else:
        dist_class, dist_kwargs = IndependentNormal, {}
    actor = ProbabilisticActor(
        TensorDictModule(policy_net, in_keys=["observation"], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"],
        spec=spec,
        distribution_class=dist_class,
        distribution_kwargs=dist_kwargs,
        return_log_prob=True,  # the collected batch carries the log-prob ClipPPOLoss reads
        default_interaction_type="random",
    )
    value_mlp = _orthogonal_(
        MLP(in_features=obs_dim, out_features=1, num_cells=cells, activation_class=act, device=device), 0.01
    )
    critic = ValueOperator(nn.Sequential(*pre, value_mlp), in_keys=["observation"])
    return actor, critic


def make_models(settings, obs_dim, action_spec, network, device):
    """The registry's ``make_models``: PPO's own sizes (``algo.num_cells``, ``algo.depth``,
    ``algo.activation``); the recipe's ``network`` settings are not used."""
    return build_models(settings, obs_dim, action_spec, device)


def make_loss(settings, actor, critic, common):
    """TorchRL's ``ClipPPOLoss`` of ``settings`` (advantages normalized per minibatch); the advantage
    and the value target are written by :class:`PPOLearner`'s GAE."""
    return ClipPPOLoss(
        actor,
        critic,
        clip_epsilon=float(settings["clip_epsilon"]),
        entropy_coeff=float(settings["entropy_coeff"]),
        critic_coeff=float(settings["critic_coeff"]),
        loss_critic_type=str(settings["loss_critic_type"]),
        normalize_advantage=True,
        device=common["device"],
    )


def find_module(module: nn.Module, cls: type) -> nn.Module | None:
    """The first submodule of ``module`` that is a ``cls``, or ``None``."""
    return next((m for m in module.modules() if isinstance(m, cls)), None)


def _check_shared(normalizer: ObservationNormalizer, loss: ClipPPOLoss) -> None:
    """Refuse a loss whose functional copies of the networks hold other tensors than the normalizer's
    (its statistics would move in the collector's actor and not in the loss, or the reverse)."""
    ptrs = {b.data_ptr() for b in normalizer.buffers()}
    for name in ("actor_network_params", "critic_network_params"):
        params = getattr(loss, name, None)
        if params is None:
            continue
        held = {v.data_ptr() for v in params.values(True, True)}
        if not ptrs <= held:
            raise ValueError(
                f"The loss's {name} do not share the observation normalizer's buffers (the loss was moved "
                "or copied after it was built?): build the models on their device, then the loss."
            )


class PPOLearner:
    """PPO's update of one collected batch: the normalizer's statistics, GAE at each epoch, and
    ``num_epochs`` passes of minibatches through ``ClipPPOLoss`` and one Adam.

    Args:
        loss: a ``ClipPPOLoss`` over the actor and the critic of :func:`build_models`.
        frames_per_batch: the frames of each batch given to :meth:`learn`.
        num_epochs: passes over each batch.
        minibatch_size: frames per gradient step; ``frames_per_batch // minibatch_size`` steps per
            epoch, each epoch a new permutation (drawn from the learner's own generator).
        gamma, gae_lambda: GAE's (not averaged).
        lr, adam_eps: Adam's.
        anneal_lr: the learning rate at update ``k`` is ``lr * (1 - k / total_updates)``, 0 after the
            last update of the run; ``False``: ``lr`` throughout.
        total_frames: the run's frames: ``total_frames // frames_per_batch`` batches, so
            ``total_updates = batches * num_epochs * minibatches per batch``.
        max_grad_norm: clip the gradients' global norm at it; ``None``: no clipping.
        seed: seeds the learner's generator (the minibatch permutations, RPO's perturbation and the
            loss's Monte-Carlo entropy); :meth:`learn` leaves torch's global random state untouched.
        perturbation: a module of the actor with a ``perturbing(generator)`` context manager (RPO),
            active only while the loss is computed.
        device: where the batches are trained on.

    The actor's :class:`ObservationNormalizer` (the critic's is the same module), if any, is updated
    at the start of each :meth:`learn` with the batch's ``"observation"`` entries, and the batch's
    log-probs are then recomputed under the new statistics (no gradient): the first minibatch's
    ratio is 1, as if the statistics had been those of the collection.

    Examples:
        >>> from torchrl_atq.recipes.training.envs import make_env
        >>> from torchrl_atq.recipes.algorithms.ppo import DEFAULTS, make_learner, make_loss, make_models
        >>> _ = torch.manual_seed(0)
        >>> env = make_env("Pendulum-v1", seed=0)
        >>> settings = {**DEFAULTS, "frames_per_batch": 64, "minibatch_size": 32, "num_epochs": 2}
        >>> actor, critic = make_models(settings, 3, env.action_spec, None, "cpu")
        >>> common = {"gamma": 0.99, "device": "cpu", "total_frames": 640, "seed": 0}
        >>> learner = make_learner(settings, make_loss(settings, actor, critic, common), common)
        >>> with torch.no_grad():
        ...     batch = env.rollout(64, actor)
        >>> out = learner.learn(batch)
        >>> learner.num_updates, learner.total_updates, sorted(out.keys())[:3]
        (4, 40, ['clip_fraction', 'entropy', 'explained_variance'])
        >>> int(learner.normalizer.count), round(out["lr"].item() / 3e-4, 4)
        (64, 0.9625)
        >>> env.close()
    """

    def __init__(
        self,
        loss: ClipPPOLoss,
        *,
        frames_per_batch: int,
        num_epochs: int,
        minibatch_size: int,
        gamma: float,
        gae_lambda: float,
        lr: float,
        adam_eps: float,
        anneal_lr: bool,
        total_frames: int,
        max_grad_norm: float | None = None,
        seed: int = 0,
        perturbation: nn.Module | None = None,
        device: torch.device | str = "cpu",
    ) -> None:
        if frames_per_batch % minibatch_size:
            raise ValueError(f"minibatch_size ({minibatch_size}) must divide frames_per_batch ({frames_per_batch}).")
        self.loss = loss
        self.frames_per_batch = int(frames_per_batch)
        self.num_epochs = int(num_epochs)
        self.minibatch_size = int(minibatch_size)
        self.minibatches_per_epoch = self.frames_per_batch // self.minibatch_size
        self.lr = float(lr)
        self.anneal_lr = bool(anneal_lr)
        self.max_grad_norm = None if max_grad_norm is None else float(max_grad_norm)
        self.total_updates = (int(total_frames) // self.frames_per_batch) * self.num_epochs * self.minibatches_per_epoch
        self.device = torch.device(device)
        self.perturbation = perturbation
        self.actor = loss.actor_network
        self.critic = loss.critic_network
        self.normalizer = find_module(self.actor, ObservationNormalizer)
        if self.normalizer is not None:
            if find_module(self.critic, ObservationNormalizer) is not self.normalizer:
                raise ValueError("The critic must hold the actor's ObservationNormalizer (one instance).")
            _check_shared(self.normalizer, loss)
        self.log_prob_key = loss.tensor_keys.sample_log_prob
        self.gae = GAE(
            gamma=float(gamma), lmbda=float(gae_lambda), value_network=self.critic, average_gae=False, device=device
        )
        self.optimizer = torch.optim.Adam(list(loss.parameters()), lr=self.lr, eps=float(adam_eps))
        self.generator = torch.Generator()
        self.generator.manual_seed(int(seed))
        self.num_updates = 0
        self._set_lr()

    def current_lr(self) -> float:
        """The learning rate of the next update."""
        if not self.anneal_lr or self.total_updates <= 0:
            return self.lr
        return self.lr * max(0.0, 1.0 - self.num_updates / self.total_updates)

    def _set_lr(self) -> None:
        lr = self.current_lr()
        for group in self.optimizer.param_groups:
            group["lr"] = lr

    def _fork_rng(self):
        if self.device.type == "cuda":
            index = self.device.index if self.device.index is not None else torch.cuda.current_device()
            return torch.random.fork_rng(devices=[index])
        return torch.random.fork_rng(devices=[])

    @torch.no_grad()
    def prepare(self, batch: TensorDictBase) -> TensorDictBase:
        """Update the normalizer with ``batch``'s observations and recompute its log-probs under them
        (a shallow copy of ``batch``; without a normalizer, ``batch`` as collected)."""
        if self.normalizer is None:
            return batch
        batch = batch.copy()
        self.normalizer.update(batch.get("observation"))
        dist = self.actor.get_dist(batch)
        batch.set(self.log_prob_key, dist.log_prob(batch.get("action")))
        return batch

    def learn(self, batch: TensorDictBase) -> TensorDict:
        """Train on one collected batch (``[T]`` or ``[envs, T]``, time last) and return the means of
        :data:`LOGGED_KEYS` over its updates (0-dim tensors)."""
        batch = batch.to(self.device)
        if batch.numel() < self.minibatch_size:
            raise ValueError(f"The batch has {batch.numel()} frames, fewer than a minibatch ({self.minibatch_size}).")
        batch = self.prepare(batch)
        seed = int(torch.randint(0, 2**62, (), generator=self.generator))
        records: list[TensorDict] = []
        with self._fork_rng():
            torch.manual_seed(seed)  # the loss's Monte-Carlo entropy draws from the learner's stream
            for _ in range(self.num_epochs):
                with torch.no_grad():
                    data = self.gae(batch.copy()).reshape(-1)
                order = torch.randperm(data.numel(), generator=self.generator).to(self.device)
                for i in range(data.numel() // self.minibatch_size):
                    minibatch = data[order[i * self.minibatch_size : (i + 1) * self.minibatch_size]]
                    records.append(self._step(minibatch))
        out = torch.stack(records).apply(lambda x: x.float().mean(), batch_size=[])
        return out

    def _step(self, minibatch: TensorDictBase) -> TensorDict:
        lr = self.current_lr()
        self._set_lr()
        perturbing = (
            self.perturbation.perturbing(self.generator) if self.perturbation is not None else contextlib.nullcontext()
        )
        with perturbing:
            out = self.loss(minibatch)
        total = out["loss_objective"] + out["loss_entropy"] + out["loss_critic"]
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()
        if self.max_grad_norm is not None:
            torch.nn.utils.clip_grad_norm_(self.optimizer.param_groups[0]["params"], self.max_grad_norm)
        self.optimizer.step()
        self.num_updates += 1
        self._set_lr()
        record = TensorDict({k: out[k].detach().reshape(()) for k in LOGGED_KEYS if k in out.keys()}, [])
        record["lr"] = torch.tensor(lr)
        return record

    def state_dict(self) -> dict[str, Any]:
        """The optimizer, the update count, the generator and the normalizer's statistics."""
        norm = self.normalizer
        return {
            "optimizer": self.optimizer.state_dict(),
            "num_updates": self.num_updates,
            "generator": self.generator.get_state(),
            "normalizer": None if norm is None else {k: v.clone() for k, v in norm.state_dict().items()},
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore :meth:`state_dict`'s values (the normalizer's in place)."""
        if (state["normalizer"] is None) != (self.normalizer is None):
            raise ValueError(
                "The saved learner and this one differ in algo.normalize_observations: "
                f"saved {'without' if state['normalizer'] is None else 'with'} an observation normalizer."
            )
        self.optimizer.load_state_dict(state["optimizer"])
        self.num_updates = int(state["num_updates"])
        self.generator.set_state(state["generator"])
        if self.normalizer is not None:
            with torch.no_grad():
                for name, value in state["normalizer"].items():
                    getattr(self.normalizer, name).copy_(value)
        self._set_lr()


def learner_kwargs(settings: Mapping[str, Any], common: Mapping[str, Any]) -> dict[str, Any]:
    """:class:`PPOLearner`'s keywords from ``settings`` (the ``algo`` node) and the recipe's ``common``."""
    max_grad_norm = settings.get("max_grad_norm")
    return {
        "frames_per_batch": int(settings["frames_per_batch"]),
        "num_epochs": int(settings["num_epochs"]),
        "minibatch_size": int(settings["minibatch_size"]),
        "gamma": float(common["gamma"]),
        "gae_lambda": float(settings["gae_lambda"]),
        "lr": float(settings["lr"]),
        "adam_eps": float(settings["adam_eps"]),
        "anneal_lr": bool(settings["anneal_lr"]),
        "total_frames": int(common["total_frames"]),
        "max_grad_norm": None if max_grad_norm is None else float(max_grad_norm),
        "seed": int(common["seed"]),
        "device": common["device"],
    }


def make_learner(settings, loss, common) -> PPOLearner:
    """The registry's ``make_learner``."""
    return PPOLearner(loss, **learner_kwargs(settings, common))


#: ``conf/online/algo/ppo.yaml``'s settings (TorchRL's sota-implementations/ppo defaults)
DEFAULTS: dict[str, Any] = {
    "name": "ppo",
    "frames_per_batch": 2048,
    "num_epochs": 10,
    "minibatch_size": 64,
    "gae_lambda": 0.95,
    "clip_epsilon": 0.2,
    "critic_coeff": 0.25,
    "entropy_coeff": 0.0,
    "loss_critic_type": "l2",
    "lr": 3.0e-4,
    "adam_eps": 1.0e-5,
    "anneal_lr": True,
    "max_grad_norm": None,
    "num_cells": 64,
    "depth": 2,
    "activation": "tanh",
    "normalize_observations": True,
    "distribution": "tanh_normal",
}


def check(settings, c) -> None:
    """PPO's settings' checks (``c``: a :class:`~torchrl_atq.recipes.config.Checker`)."""
    fpb_ok = c.integer("algo.frames_per_batch", settings.get("frames_per_batch"), low=1)
    c.integer("algo.num_epochs", settings.get("num_epochs"), low=1)
    mb_ok = c.integer("algo.minibatch_size", settings.get("minibatch_size"), low=1)
    if fpb_ok and mb_ok and settings["frames_per_batch"] % settings["minibatch_size"]:
        c.fail(
            f"algo.minibatch_size must divide algo.frames_per_batch, got {settings['minibatch_size']!r} "
            f"and {settings['frames_per_batch']!r}."
        )
    c.number("algo.gae_lambda", settings.get("gae_lambda"), low=0.0, high=1.0)
    c.number("algo.clip_epsilon", settings.get("clip_epsilon"), low=0.0, low_open=True)
    c.number("algo.critic_coeff", settings.get("critic_coeff"), low=0.0)
    c.number("algo.entropy_coeff", settings.get("entropy_coeff"), low=0.0)
    c.choice("algo.loss_critic_type", settings.get("loss_critic_type"), ("l2", "l1", "smooth_l1"))
    c.number("algo.lr", settings.get("lr"), low=0.0, low_open=True)
    c.number("algo.adam_eps", settings.get("adam_eps"), low=0.0, low_open=True)
    c.choice("algo.anneal_lr", settings.get("anneal_lr"), (True, False))
    if settings.get("max_grad_norm") is not None:
        c.number("algo.max_grad_norm", settings.get("max_grad_norm"), low=0.0, low_open=True)
    c.integer("algo.num_cells", settings.get("num_cells"), low=1)
    c.integer("algo.depth", settings.get("depth"), low=1)
    c.choice("algo.activation", settings.get("activation"), tuple(ACTIVATIONS))
    c.choice("algo.normalize_observations", settings.get("normalize_observations"), (True, False))
    c.choice("algo.distribution", settings.get("distribution"), DISTRIBUTIONS)


register(
    Algorithm(
        name="ppo",
        summary="PPO: ClipPPOLoss with GAE on each 2048-frame batch (TorchRL's sota-implementations/ppo settings)",
        make_loss=make_loss,
        make_models=make_models,
        accepts_estimator=False,
        logged_keys=LOGGED_KEYS,
        check=check,
        settings=tuple(k for k in DEFAULTS if k != "name"),
        recipe="online",
        make_learner=make_learner,
    )
)
