"""``algo=dt``: the Decision Transformer (Chen et al. 2021) through TorchRL's ``DTActor`` (a GPT-2 built
from a config, no pretrained weights) and ``DTLoss`` (the L2 distance of the predicted to the dataset's
actions), at TorchRL's sizes (``sota-implementations/decision_transformer``: 3 layers, 1 head, 128
units, context 20).

Training batches are trajectory segments of ``algo.context`` steps drawn from the run's
:class:`~torchrl_atq.recipes.data.transitions.OfflineDataset` by a :class:`SegmentSampler`: each ends at a
transition drawn uniformly (so an episode is drawn in proportion to its length, as CORL's sampler
does), reaches back ``context - 1`` steps, and is padded with zeros before its episode's first step,
those steps masked out of the loss (``"mask"``). Each step carries the observation, the action and the
return-to-go (the undiscounted sum of the episode's rewards from that step on, times
``algo.reward_scale``). The states are not normalized, as for every other algorithm of the recipe
(TorchRL's and CORL's DT normalize them).

At evaluation the :class:`DTEvalPolicy` keeps, per episode, the last ``context`` observations, actions
and returns-to-go, padded with zeros in the same way: the return-to-go starts at the target return
and drops by each reward received. The target is ``algo.target_return`` or, when null,
``algo.target_return_factor`` times the best episode return of the loaded data (:func:`target_return`);
it is stored in the loss (``loss.target_return``), so a checkpoint's policy
(:func:`~torchrl_atq.recipes.trained_models.load_policy`) is conditioned on the same value.

Examples:
    >>> import torch
    >>> from torchrl_atq.recipes.data.transitions import OfflineDataset, make_transitions
    >>> ep = torch.tensor([0, 0, 0, 1, 1])
    >>> ds = OfflineDataset(make_transitions(torch.zeros(5, 2), torch.zeros(5, 1), torch.tensor([1., 2., 3., 4., 5.]),
    ...     torch.zeros(5, 2), torch.zeros(5), torch.zeros(5), ep), "hdf5", "toy")
    >>> sampler = SegmentSampler(ds, context=3, batch_size=2, reward_scale=1.0, seed=0)
    >>> seg = sampler.segments(torch.tensor([1, 4]))
    >>> seg["return_to_go"][..., 0].tolist()   # rewards 1, 2, 3 | 4, 5: returns-to-go 6, 5, 3 | 9, 5
    [[0.0, 6.0, 5.0], [0.0, 9.0, 5.0]]
    >>> seg["mask"].tolist()                   # the step before each episode's start: padding
    [[False, True, True], [False, True, True]]
"""

from __future__ import annotations

import importlib.util
import math
from collections.abc import Mapping

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.modules import DTActor, TanhModule
from torchrl.objectives import DTLoss

from torchrl_atq.recipes.algorithms.base import OfflineAlgorithm, register
from torchrl_atq.recipes.data.transitions import DatasetError, OfflineDataset
from torchrl_atq.recipes.training.update import SACUpdate

__all__ = [
    "DTEvalPolicy",
    "DTUpdate",
    "SegmentSampler",
    "check_episodes",
    "make_batches",
    "make_eval_policy",
    "make_loss",
    "make_models",
    "make_update",
    "target_return",
]

#: the keys of a segment (and of the actor's input)
SEGMENT_KEYS = ("observation", "action", "return_to_go")


def _transformer_config(settings: Mapping) -> dict:
    """``DTActor``'s ``transformer_config`` from the ``algo`` settings."""
    return {
        "n_embd": int(settings["n_embd"]),
        "n_layer": int(settings["n_layer"]),
        "n_head": int(settings["n_head"]),
        "n_inner": int(settings["n_inner"]),
        "activation": str(settings["activation"]),
        "n_positions": int(settings["n_positions"]),
        "resid_pdrop": float(settings["dropout"]),
        "attn_pdrop": float(settings["dropout"]),
    }


def make_models(settings, obs_dim, action_spec, network, device):
    """``(actor, None)``: TorchRL's ``DTActor`` on ``observation`` / ``action`` / ``return_to_go``
    sequences ``[..., T, dim]``, its output squashed by a tanh onto the action bounds (``action``,
    ``[..., T, act]``; TorchRL's sota script puts a ``TanhDelta`` there: the same function). The recipe's
    ``network`` sizes are not used: DT has its own (``algo.n_embd`` ...). No critic."""
    try:
        import transformers
    except ImportError as err:  # pragma: no cover - the dt extra
        raise ImportError(
            'algo=dt needs the transformers package (TorchRL\'s DTActor is a GPT-2): pip install -e ".[dt]".'
        ) from err
    verbosity = transformers.logging.get_verbosity()
    transformers.logging.set_verbosity_error()  # GPT-2's token ids, unused here (vocab_size=1), are warned about
    try:
        net = DTActor(
            state_dim=int(obs_dim),
            action_dim=int(action_spec.shape[-1]),
            transformer_config=_transformer_config(settings),
            device=device,
        )
    finally:
        transformers.logging.set_verbosity(verbosity)
    spec = action_spec.to(device)
    actor = TensorDictSequential(
        TensorDictModule(net, in_keys=list(SEGMENT_KEYS), out_keys=["param"]),
        TanhModule(in_keys=["param"], out_keys=["action"], spec=spec),
    )
    actor.spec = spec
    return actor, None


def make_loss(settings, actor, qvalue, common):
    """TorchRL's ``DTLoss`` (L2), averaged over the unpadded steps (``loss_mask_key="mask"``), with a
    ``target_return`` buffer (NaN until :func:`make_eval_policy` sets it from the data) that checkpoints
    carry."""
    loss = DTLoss(actor, loss_function="l2", device=common.get("device"))
    loss.loss_mask_key = "mask"
    loss.register_buffer("target_return", torch.tensor(float("nan"), dtype=torch.float64, device=common.get("device")))
    return loss


# ----------------------------------------------------------------------------- segments
def check_episodes(dataset: OfflineDataset, max_episode_steps: int | None = None) -> None:
    """Refuse (:class:`~torchrl_atq.recipes.data.transitions.DatasetError`) a dataset without episode
    boundaries: one with an episode longer than the env's time limit ``max_episode_steps`` (its ends are
    missing: a D4RL-format file with no ``timeouts`` and no ``terminals`` reads as one episode), or one
    where every transition is its own episode (each row a terminal or a timeout: no trajectory).

    Examples:
        >>> from torchrl_atq.recipes.data.transitions import make_transitions
        >>> ds = OfflineDataset(make_transitions(torch.zeros(6, 1), torch.zeros(6, 1), torch.zeros(6),
        ...     torch.zeros(6, 1), torch.zeros(6), torch.zeros(6), torch.zeros(6)), "hdf5", "one.hdf5")
        >>> check_episodes(ds, max_episode_steps=10)
        >>> check_episodes(ds, max_episode_steps=5)  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        torchrl_atq.recipes.data.transitions.DatasetError: one.hdf5: algo=dt needs the episodes' boundaries, ...
    """
    lengths = _episode_lengths(dataset.data["episode"])
    longest = int(lengths.max())
    advice = (
        "The Decision Transformer learns from trajectory segments and sums each episode's rewards into "
        "its return-to-go: give the file its episode ends (D4RL's 'timeouts' and 'terminals' fields, or "
        "a Minari dataset), or train an algorithm that reads single transitions (algo=sac_n, cql, iql, bc, "
        "edac, awac, td3_bc)."
    )
    if max_episode_steps is not None and longest > int(max_episode_steps):
        raise DatasetError(
            f"{dataset.name}: algo=dt needs the episodes' boundaries, but the data holds an episode of "
            f"{longest} transitions ({int(lengths.numel())} episodes in {len(dataset)} transitions), longer than "
            f"the environment's time limit of {int(max_episode_steps)} steps: its episode ends are missing "
            f"(no 'timeouts' and no 'terminals'). {advice}"
        )
    if longest == 1 and len(dataset) > 1:
        raise DatasetError(
            f"{dataset.name}: algo=dt needs the episodes' boundaries, but every one of its {len(dataset)} "
            f"transitions is an episode of its own (each row ends in a terminal or a timeout): there is no "
            f"trajectory to learn from. {advice}"
        )


def _episode_starts(episode: torch.Tensor) -> torch.Tensor:
    """Whether each row starts an episode: the first row, and each whose id differs from the row before
    (the readers keep an episode's rows together, in time order)."""
    new = torch.ones_like(episode, dtype=torch.bool)
    new[1:] = episode[1:] != episode[:-1]
    return new


def _episode_lengths(episode: torch.Tensor) -> torch.Tensor:
    segment = torch.cumsum(_episode_starts(episode).long(), 0) - 1
    return torch.bincount(segment)


class SegmentSampler:
    """Trajectory segments of ``context`` steps for the Decision Transformer, drawn from a dataset.

    Segment ``b`` ends at a transition ``e_b`` drawn uniformly (with replacement) and holds the steps
    ``e_b - context + 1 ... e_b``; the steps before ``e_b``'s episode start are zeros with
    ``mask=False``. Per step: ``observation``, ``action``, ``return_to_go`` (``[B, T, 1]``: the sum of
    the episode's rewards from that step to its last kept transition, times ``reward_scale``) and
    ``mask`` (``[B, T]``). The draws come from a ``torch.Generator`` seeded by ``seed``, checkpointed
    with :meth:`state_dict`: a resumed run draws the segments an uninterrupted one draws.

    Args:
        dataset: the transitions (rows of an episode together and in time order, as the readers give them).
        context: steps per segment.
        batch_size: segments per :meth:`sample`.
        reward_scale: the factor on the returns-to-go.
        seed: the generator's seed.
        device: where the segments are made.

    Examples:
        >>> from torchrl_atq.recipes.data.transitions import make_transitions
        >>> ds = OfflineDataset(make_transitions(torch.randn(8, 3), torch.rand(8, 2), torch.ones(8),
        ...     torch.randn(8, 3), torch.zeros(8), torch.zeros(8), torch.tensor([0] * 5 + [1] * 3)), "hdf5", "toy")
        >>> sampler = SegmentSampler(ds, context=4, batch_size=6, reward_scale=0.5, seed=0)
        >>> batch = sampler.sample()
        >>> batch.batch_size, batch["observation"].shape, batch["return_to_go"].shape
        (torch.Size([6, 4]), torch.Size([6, 4, 3]), torch.Size([6, 4, 1]))
        >>> state = sampler.state_dict()
        >>> again = SegmentSampler(ds, context=4, batch_size=6, reward_scale=0.5, seed=1)
        >>> again.load_state_dict(state)
        >>> torch.equal(again.sample()["observation"], sampler.sample()["observation"])
        True
    """

    def __init__(
        self,
        dataset: OfflineDataset,
        *,
        context: int,
        batch_size: int,
        reward_scale: float,
        seed: int,
        device: torch.device | str = "cpu",
    ) -> None:
        data = dataset.data
        n = len(dataset)
        if n == 0:
            raise DatasetError(f"{dataset.name}: no transitions to draw trajectory segments from.")
        self.context, self.batch_size = int(context), int(batch_size)
        self.device = torch.device(device)
        episode = data["episode"].cpu()
        starts = _episode_starts(episode)
        index = torch.arange(n)
        # the row where each row's episode starts (a running maximum of the start rows' indices)
        self.episode_start = torch.cummax(torch.where(starts, index, torch.zeros_like(index)), 0).values
        # return-to-go: the episode's reward sum minus the rewards before the row, in float64
        reward = data["next", "reward"].reshape(-1).cpu().double()
        cumulative = torch.cumsum(reward, 0)
        before_episode = cumulative[self.episode_start] - reward[self.episode_start]
        segment = torch.cumsum(starts.long(), 0) - 1
        totals = torch.zeros(int(segment[-1]) + 1, dtype=torch.float64).index_add_(0, segment, reward)
        rtg = totals[segment] - (cumulative - reward - before_episode)
        self.observation = data["observation"].to(self.device)
        self.action = data["action"].to(self.device)
        self.return_to_go = (rtg * float(reward_scale)).float().unsqueeze(-1).to(self.device)
        self.episode_start = self.episode_start.to(self.device)
        self.generator = torch.Generator().manual_seed(int(seed))
        self.num_rows = n

    def __len__(self) -> int:
        return self.num_rows

    def segments(self, ends: torch.Tensor) -> TensorDict:
        """The segments ending at the rows ``ends`` (``[B]``), as :meth:`sample` returns them."""
        ends = ends.to(self.device)
        index = ends.unsqueeze(-1) + torch.arange(1 - self.context, 1, device=self.device)  # [B, T]
        mask = index >= self.episode_start[ends].unsqueeze(-1)
        index = torch.where(mask, index, ends.unsqueeze(-1))  # padded steps: any row, zeroed below
        keep = mask.unsqueeze(-1)
        fields = {
            "observation": self.observation[index] * keep,
            "action": self.action[index] * keep,
            "return_to_go": self.return_to_go[index] * keep,
            "mask": mask,
        }
        return TensorDict(fields, batch_size=list(index.shape), device=self.device)

    def sample(self) -> TensorDict:
        """``batch_size`` segments, their ends drawn uniformly from the generator."""
        ends = torch.randint(self.num_rows, (self.batch_size,), generator=self.generator)
        return self.segments(ends)

    def state_dict(self) -> dict:
        return {"generator": self.generator.get_state()}

    def load_state_dict(self, state: dict) -> None:
        self.generator.set_state(state["generator"])


def make_batches(
    settings, dataset: OfflineDataset, *, batch_size: int, device, seed: int, max_episode_steps: int | None = None
) -> SegmentSampler:
    """The run's :class:`SegmentSampler` (``algo.context`` steps, ``algo.reward_scale``, ``algo.batch_size``
    segments: DT's own, which the recipe's ``optim.batch_size`` and the presets that set it do not change;
    ``batch_size`` where the settings have none), after :func:`check_episodes` (a dataset without episode
    boundaries is refused)."""
    check_episodes(dataset, max_episode_steps)
    return SegmentSampler(
        dataset,
        context=int(settings["context"]),
        batch_size=int(settings.get("batch_size") or batch_size),
        reward_scale=float(settings["reward_scale"]),
        seed=seed,
        device=device,
    )


# ----------------------------------------------------------------------------- evaluation
def target_return(settings, dataset: OfflineDataset) -> float:
    """The return the evaluation is conditioned on: ``algo.target_return``, or when null
    ``algo.target_return_factor`` times the best episode return of ``dataset``
    (``best + (factor - 1) * |best|``, which is the same for a positive best and lies above a negative one).

    Examples:
        >>> from torchrl_atq.recipes.data.transitions import make_transitions
        >>> ds = OfflineDataset(make_transitions(torch.zeros(4, 1), torch.zeros(4, 1), torch.tensor([1., 2., 3., 9.]),
        ...     torch.zeros(4, 1), torch.zeros(4), torch.zeros(4), torch.tensor([0, 0, 1, 1])), "hdf5", "toy")
        >>> target_return({"target_return": None, "target_return_factor": 1.5}, ds)
        18.0
        >>> target_return({"target_return": 100.0, "target_return_factor": 1.5}, ds)
        100.0
    """
    if settings.get("target_return") is not None:
        return float(settings["target_return"])
    best = float(dataset.episode_returns().max())
    return best + (float(settings["target_return_factor"]) - 1.0) * abs(best)


class DTEvalPolicy:
    """The Decision Transformer's evaluation policy: per episode, the last ``context`` observations,
    actions and returns-to-go, fed to the actor at each step; the action of the last step is returned.

    It is an episodic policy of :class:`~torchrl_atq.recipes.training.evaluation.GymnasiumEvalEnv`: the env calls
    :meth:`start_episode` when copy ``index`` resets (an empty context and the return-to-go at the target
    return), passes the copies' indices as ``"env_index"``, and calls :meth:`observe_reward` after each
    step (the return-to-go drops by the reward). A context is padded with zeros before the episode's first
    step, as :class:`SegmentSampler`'s segments are. The actor runs in eval mode (no dropout) and
    without gradients: the same episode gives the same actions.

    Args:
        actor: the DT actor (:func:`make_models`).
        context: steps kept.
        target: the target return, or a function returning it (read at each episode start).
        reward_scale: the factor on the returns-to-go (the training's).
        obs_dim, action_dim: the sizes of the context's steps.

    Examples:
        >>> from torchrl.data import Bounded
        >>> settings = {"n_embd": 8, "n_layer": 1, "n_head": 1, "n_inner": 16, "activation": "relu",
        ...             "n_positions": 64, "dropout": 0.1}
        >>> actor, _ = make_models(settings, 3, Bounded(-torch.ones(2), torch.ones(2), (2,)), None, "cpu")
        >>> policy = DTEvalPolicy(actor, context=4, target=10.0, reward_scale=0.1, obs_dim=3, action_dim=2)
        >>> policy.start_episode(0)
        >>> out = policy(TensorDict({"observation": torch.ones(3), "env_index": torch.tensor(0)}))
        >>> out["action"].shape
        torch.Size([2])
        >>> policy.observe_reward(0, 4.0)
        >>> _ = policy(TensorDict({"observation": torch.ones(3), "env_index": torch.tensor(0)}))
        >>> policy.contexts[0]["return_to_go"][:, 0].tolist()   # 10 x 0.1, then (10 - 4) x 0.1
        [0.0, 0.0, 1.0, 0.6000000238418579]
    """

    def __init__(
        self,
        actor,
        *,
        context: int,
        target,
        reward_scale: float,
        obs_dim: int,
        action_dim: int,
        device: torch.device | str = "cpu",
    ) -> None:
        self.actor = actor
        self.context = int(context)
        self._target = target if callable(target) else (lambda: float(target))
        self.reward_scale = float(reward_scale)
        self.obs_dim, self.action_dim = int(obs_dim), int(action_dim)
        self.device = torch.device(device)
        self.contexts: dict[int, dict] = {}
        self._next_rtg: dict[int, float] = {}

    @property
    def target(self) -> float:
        value = float(self._target())
        if not math.isfinite(value):
            raise ValueError(
                f"The Decision Transformer's target return is {value}: it is set from the training data "
                "(algo.target_return, or algo.target_return_factor x the best episode return)."
            )
        return value

    def start_episode(self, index: int) -> None:
        """Copy ``index`` starts an episode: an empty (all-padding) context, the return-to-go at the target."""
        t = self.context
        self.contexts[int(index)] = {
            "observation": torch.zeros(t, self.obs_dim, device=self.device),
            "action": torch.zeros(t, self.action_dim, device=self.device),
            "return_to_go": torch.zeros(t, 1, device=self.device),
            "steps": 0,
        }
        self._next_rtg[int(index)] = self.target * self.reward_scale

    def observe_reward(self, index: int, reward: float) -> None:
        """Copy ``index`` received ``reward``: its next return-to-go is lower by that much (scaled)."""
        self._next_rtg[int(index)] -= float(reward) * self.reward_scale

    def _push(self, index: int, observation: torch.Tensor) -> dict:
        if index not in self.contexts:
            self.start_episode(index)
        ctx = self.contexts[index]
        for key in SEGMENT_KEYS:
            ctx[key] = torch.roll(ctx[key], -1, 0)
        ctx["observation"][-1] = observation
        ctx["action"][-1] = 0.0  # the step's own action: after its state token, unseen by the prediction
        ctx["return_to_go"][-1] = self._next_rtg[index]
        ctx["steps"] += 1
        return ctx

    @torch.no_grad()
    def __call__(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get("observation")
        single = obs.ndim == 1
        indices = tensordict.get("env_index", None)
        if indices is None:
            indices = torch.zeros(1 if single else obs.shape[0], dtype=torch.long)
        indices = [int(i) for i in indices.reshape(-1).tolist()]
        rows = obs.reshape(-1, obs.shape[-1])
        contexts = [self._push(i, row) for i, row in zip(indices, rows, strict=True)]
        batch = TensorDict(
            {key: torch.stack([ctx[key] for ctx in contexts]) for key in SEGMENT_KEYS},
            batch_size=[len(contexts), self.context],
            device=self.device,
        )
        was_training = self.actor.training
        self.actor.eval()
        try:
            actions = self.actor(batch).get("action")[:, -1]
        finally:
            self.actor.train(was_training)
        for ctx, action in zip(contexts, actions, strict=True):
            ctx["action"][-1] = action
        out = tensordict.empty() if hasattr(tensordict, "empty") else TensorDict({}, tensordict.batch_size)
        out.set("action", actions[0] if single else actions)
        return out


def make_eval_policy(settings, loss, dataset: OfflineDataset | None = None) -> DTEvalPolicy:
    """The :class:`DTEvalPolicy` of ``loss``'s actor. With ``dataset`` (a training run), the target
    return (:func:`target_return`) is written to ``loss.target_return`` first; without (a checkpoint's
    policy), the loss's stored value is used."""
    if dataset is not None:
        loss.target_return.fill_(target_return(settings, dataset))
    net = loss.actor_network.module[0].module  # the DTActor
    transformer = net.transformer
    return DTEvalPolicy(
        loss.actor_network,
        context=int(settings["context"]),
        target=lambda: float(loss.target_return),
        reward_scale=float(settings["reward_scale"]),
        obs_dim=transformer.state_dim,
        action_dim=transformer.action_dim,
        device=loss.target_return.device,
    )


# ----------------------------------------------------------------------------- update
class DTUpdate(SACUpdate):
    """:class:`~torchrl_atq.recipes.training.update.SACUpdate` with a linear learning-rate warm-up: update ``i``
    (from 0) runs at ``lr * min((i + 1) / warmup_steps, 1)``, TorchRL's ``LambdaLR`` of its DT script.
    The factor follows from ``num_updates``, which the update's state dict holds: a resumed run goes on
    with the same learning rates.

    Examples:
        >>> from torchrl.data import Bounded
        >>> settings = {"n_embd": 8, "n_layer": 1, "n_head": 1, "n_inner": 16, "activation": "relu",
        ...             "n_positions": 64, "dropout": 0.0}
        >>> actor, _ = make_models(settings, 3, Bounded(-torch.ones(2), torch.ones(2), (2,)), None, "cpu")
        >>> update = DTUpdate(make_loss(settings, actor, None, {}), lr=1e-3, warmup_steps=4, loss_keys=("loss",))
        >>> batch = TensorDict({"observation": torch.randn(2, 5, 3), "action": torch.rand(2, 5, 2) - 0.5,
        ...     "return_to_go": torch.randn(2, 5, 1), "mask": torch.ones(2, 5, dtype=torch.bool)}, [2, 5])
        >>> lrs = []
        >>> for _ in range(5):
        ...     _ = update(batch)
        ...     lrs.append(update.optimizer.param_groups[0]["lr"])
        >>> [round(lr, 6) for lr in lrs]
        [0.00025, 0.0005, 0.00075, 0.001, 0.001]
    """

    def __init__(self, loss, *, warmup_steps: int = 0, **kwargs) -> None:
        super().__init__(loss, **kwargs)
        self.warmup_steps = int(warmup_steps)
        self.base_lrs = [group["lr"] for group in self.optimizer.param_groups]

    def __call__(self, batch: TensorDictBase) -> TensorDictBase:
        if self.warmup_steps > 0:
            factor = min((self.num_updates + 1) / self.warmup_steps, 1.0)
            for group, lr in zip(self.optimizer.param_groups, self.base_lrs, strict=True):
                group["lr"] = lr * factor
        return super().__call__(batch)


def make_update(settings, loss) -> DTUpdate:
    """TorchRL's DT optimization: Adam with (L2) weight decay, the lr warm-up, the gradient clipped at
    ``algo.grad_clip`` (null: not clipped), DTLoss's ``loss`` differentiated."""
    clip = settings.get("grad_clip")
    return DTUpdate(
        loss,
        lr=float(settings["lr"]),
        weight_decay=float(settings["weight_decay"]),
        max_grad_norm=None if clip is None else float(clip),
        warmup_steps=int(settings["warmup_steps"]),
        loss_keys=("loss",),
    )


# ----------------------------------------------------------------------------- registry
def check(settings, c) -> None:
    if importlib.util.find_spec("transformers") is None:
        c.fail(
            "algo=dt needs the transformers package (TorchRL's DTActor is a GPT-2, built from its config): "
            'pip install -e ".[dt]".'
        )
    c.integer("algo.context", settings.get("context"), 1)
    c.integer("algo.batch_size", settings.get("batch_size"), 1)
    for key in ("n_embd", "n_layer", "n_head", "n_inner", "n_positions"):
        c.integer(f"algo.{key}", settings.get(key), 1)
    embd, heads = settings.get("n_embd"), settings.get("n_head")
    if isinstance(embd, int) and isinstance(heads, int) and heads >= 1 and embd % heads:
        c.fail(f"algo.n_embd ({embd}) must be a multiple of algo.n_head ({heads}): each head takes n_embd / n_head.")
    context, positions = settings.get("context"), settings.get("n_positions")
    if isinstance(context, int) and isinstance(positions, int) and 3 * context > positions:
        c.fail(
            f"algo.n_positions ({positions}) must be at least 3 x algo.context ({3 * context}): each step is "
            "three tokens (return-to-go, state, action)."
        )
    c.choice("algo.activation", settings.get("activation"), ("relu", "gelu", "gelu_new", "tanh", "silu"))
    c.number("algo.dropout", settings.get("dropout"), low=0.0, high=1.0, high_open=True)
    c.number("algo.lr", settings.get("lr"), low=0.0, low_open=True)
    c.number("algo.weight_decay", settings.get("weight_decay"), low=0.0)
    c.integer("algo.warmup_steps", settings.get("warmup_steps"), 0)
    if settings.get("grad_clip") is not None:
        c.number("algo.grad_clip", settings.get("grad_clip"), low=0.0, low_open=True)
    c.number("algo.reward_scale", settings.get("reward_scale"), low=0.0, low_open=True)
    if settings.get("target_return") is not None:
        c.number("algo.target_return", settings.get("target_return"))
    c.number("algo.target_return_factor", settings.get("target_return_factor"), low=0.0, low_open=True)


register(
    OfflineAlgorithm(
        name="dt",
        summary="Decision Transformer: return-conditioned action prediction on trajectory segments "
        "(TorchRL's DTActor and DTLoss)",
        make_loss=make_loss,
        make_models=make_models,
        update_loss_keys=("loss",),
        logged_keys=("loss",),
        check=check,
        make_batches=make_batches,
        make_update=make_update,
        make_eval_policy=make_eval_policy,
    )
)
