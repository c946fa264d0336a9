"""Deterministic evaluation rollouts.

:func:`evaluate` runs them in a TorchRL env (``env.rollout``) or, faster, in a
:class:`GymnasiumEvalEnv`: the Gymnasium env stepped directly and the TorchRL policy called on a
one-entry TensorDict per step, with no TorchRL env, transforms or rollout stacking in between (on the
2-core AMD EPYC: 0.69 instead of 1.65 ms per HalfCheetah step with a 64x64 actor). Both give the same
returns for the same seed: the Gymnasium env is seeded and reset as TorchRL's ``GymEnv`` does it
(``set_seed(s)`` resets with ``seed=s``, every episode then resets unseeded), observations are cast to
float32 as ``DoubleToFloat`` does, and the rewards are summed as the rollout's float32 column.

``evaluate(..., video=path)`` also writes an mp4 of the first episode (a frame after the reset and
one after each step: ``length + 1`` frames), rendered offscreen by the env's first copy, which
:class:`GymnasiumEvalEnv` makes with ``render_mode="rgb_array"`` (a MuJoCo env renders only when asked,
so the episodes and their returns are the same with or without a video). MuJoCo renders without a
display through EGL: ``MUJOCO_GL=egl`` is set when it is unset and there is no display. The encoder is
the ``video`` extra (``pip install -e ".[video]"``: imageio and imageio-ffmpeg); EGL is a system
library (Debian/Ubuntu: ``libegl1``, Mesa's EGL on a headless machine). The recipes' ``eval.video``
setting writes one at each evaluation (:func:`video_path`, :func:`~torchrl_atq.recipes.factories.eval_video_path`).

Examples:
    >>> import torch
    >>> from torchrl_atq.recipes.training.envs import make_env, env_specs
    >>> from torchrl_atq.recipes.training.models import make_sac_models
    >>> env = make_env("InvertedPendulum-v5", seed=0)
    >>> s = env_specs(env)
    >>> actor, _ = make_sac_models(s["obs_dim"], s["action_spec"], num_cells=8, depth=1)
    >>> out = evaluate(env, actor, num_episodes=2, max_steps=50)
    >>> sorted(out), len(out["returns"]), len(out["lengths"])
    (['length', 'lengths', 'return', 'return_std', 'returns'], 2, 2)
    >>> env.close()
    >>> fast = GymnasiumEvalEnv("InvertedPendulum-v5", seed=0)
    >>> evaluate(fast, actor, num_episodes=2, max_steps=50)["returns"] == out["returns"]
    True
    >>> fast.close()
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from .envs import check_num_envs

__all__ = [
    "VIDEO_HELP",
    "GymnasiumEvalEnv",
    "VideoError",
    "check_video_support",
    "evaluate",
    "offscreen_gl_default",
    "video_path",
    "write_video",
]

#: what a video needs, in the errors that say it is missing
VIDEO_HELP = (
    'the video extra (pip install -e ".[video]": imageio and imageio-ffmpeg) and, for MuJoCo envs, EGL to render '
    "without a display (Debian/Ubuntu: apt-get install libegl1; Mesa's EGL on a headless machine; MUJOCO_GL=egl)"
)


class VideoError(RuntimeError):
    """A video cannot be written: no encoder, or the env cannot render offscreen (the message says which).

    Examples:
        >>> try:
        ...     write_video("episode.gif", [], fps=30)
        ... except VideoError as err:
        ...     print(err)
        A video is written as an .mp4 file, got 'episode.gif'.
    """


class GymnasiumEvalEnv:
    """A Gymnasium env for :func:`evaluate`'s deterministic rollouts, without TorchRL's env machinery.

    Args:
        name: a Gymnasium id, e.g. ``"HalfCheetah-v5"``.
        seed: if given, :meth:`set_seed` at construction (as ``make_env(name, seed=...)``).
        max_episode_steps: truncation length (as ``StepCounter(max_steps=...)``); ``None`` keeps
            Gymnasium's TimeLimit.
        device: where the policy's observations are put (its parameters' device).
        observation_key, action_key: the policy's input and output keys.
        num_envs: how many copies of the env :func:`evaluate` steps side by side, with one policy call
            on all of them per step. 1 (the default) gives a TorchRL rollout's returns bit for bit;
            ``k > 1`` runs episode ``j`` in copy ``j % k``, copy ``i`` seeded with ``seed + i`` (copy 0
            plays the same first episode as ``num_envs=1``). Another draw of initial states, the same
            deterministic policy: the mean return estimates the same quantity.
        render_size: ``(width, height)`` of the frames a video records (MuJoCo envs); ``None``: the
            env's own (480 x 480 for MuJoCo). The first copy is made with ``render_mode="rgb_array"``
            where the env offers it; it renders only for a video.

    A policy with a ``start_episode(index)`` method is episodic (it keeps a state per episode, e.g. a
    Decision Transformer's context): the env calls ``start_episode(i)`` after each reset of copy ``i``,
    passes the copies' indices as ``"env_index"`` in each call's TensorDict (a scalar in
    :meth:`episode`, ``[rows]`` in :meth:`episodes`) and, where the policy has ``observe_reward``, calls
    ``observe_reward(i, reward)`` after each of copy ``i``'s steps. Other policies are called as before.

    The actions are clipped to the env's action space before each step (Gymnasium's ``ClipAction``):
    a Normal actor's mean may leave the bounds; a bounded actor's actions pass unchanged.

    Examples:
        >>> env = GymnasiumEvalEnv("HalfCheetah-v5", seed=3, max_episode_steps=10)
        >>> env.env.spec.id, env.max_episode_steps
        ('HalfCheetah-v5', 10)
        >>> env.close()
        >>> batched = GymnasiumEvalEnv("HalfCheetah-v5", seed=3, max_episode_steps=10, num_envs=4)
        >>> len(batched.envs), batched.env is batched.envs[0]
        (4, True)
        >>> batched.close()
    """

    def __init__(
        self,
        name: str,
        *,
        seed: int | None = None,
        max_episode_steps: int | None = None,
        device: torch.device | str = "cpu",
        observation_key: str = "observation",
        action_key: str = "action",
        num_envs: int = 1,
        render_size: tuple[int, int] | None = None,
    ) -> None:
        import gymnasium as gym

        check_num_envs(num_envs)
        self.name = name
        # the first copy can render a video's frames (it renders only when asked: the same episodes)
        self.envs = [gym.make(name, **_render_kwargs(name, render_size))]
        self.envs += [gym.make(name) for _ in range(num_envs - 1)]
        self.env = self.envs[0]
        self.max_episode_steps = max_episode_steps
        self.device = torch.device(device)
        self.observation_key, self.action_key = observation_key, action_key
        if seed is not None:
            self.set_seed(seed)

    @property
    def num_envs(self) -> int:
        return len(self.envs)

    def set_seed(self, seed: int) -> None:
        """Seed the env as TorchRL's ``GymEnv.set_seed`` does: one reset with ``seed`` (copy ``i`` with
        ``seed + i``)."""
        for i, env in enumerate(self.envs):
            env.reset(seed=int(seed) + i)

    def _limit(self, max_steps: int) -> int:
        return max_steps if self.max_episode_steps is None else min(max_steps, self.max_episode_steps)

    @property
    def fps(self) -> int:
        """The frame rate of the env's videos (its ``render_fps``; 30 where it has none)."""
        return int(self.env.metadata.get("render_fps") or 30)

    def render(self) -> np.ndarray:
        """The first copy's current frame, ``[height, width, 3]`` uint8 (offscreen; see :func:`offscreen_gl_default`).

        Raises:
            VideoError: the env has no ``rgb_array`` rendering, or offscreen rendering failed (no EGL).
        """
        if self.env.render_mode != "rgb_array":
            raise VideoError(
                f"{self.name} cannot render frames (its render modes: {self.env.metadata.get('render_modes')})."
            )
        offscreen_gl_default()
        try:
            frame = self.env.render()
        except Exception as err:  # the GL backend's import or context: ImportError, OSError, AttributeError, ...
            raise VideoError(
                f"Rendering {self.name} offscreen failed (MUJOCO_GL={os.environ.get('MUJOCO_GL')!r}): "
                f"{type(err).__name__}: {err}. A video needs {VIDEO_HELP}."
            ) from err
        return np.asarray(frame)

    def episode(self, policy, max_steps: int, frames: list | None = None) -> tuple[float, int]:
        """One episode of ``policy`` in the first copy (call it in the exploration mode wanted):
        ``(return, length)``; with a list ``frames``, its frames appended (one after the reset, one
        after each step)."""
        limit = self._limit(max_steps)
        obs, _ = self.env.reset()
        start, observe = _episodic(policy)
        if start is not None:
            start(0)
        if frames is not None:
            frames.append(self.render())
        rewards = []
        for _ in range(limit):
            td = TensorDict({self.observation_key: torch.as_tensor(obs, dtype=torch.float32, device=self.device)})
            if start is not None:
                td.set("env_index", torch.tensor(0))
            action = policy(td).get(self.action_key)
            obs, reward, terminated, truncated, _ = self.env.step(self._clip(action.cpu().numpy()))
            rewards.append(reward)
            if observe is not None:
                observe(0, reward)
            if frames is not None:
                frames.append(self.render())
            if terminated or truncated:
                break
        return _float32_return(rewards), len(rewards)

    def episodes(
        self, policy, num_episodes: int, max_steps: int, frames: list | None = None
    ) -> list[tuple[float, int]]:
        """``num_episodes`` episodes, ``(return, length)`` each in episode order: one after another in
        the single env, or side by side in the copies, one batched policy call per step. With a list
        ``frames``, the first episode's frames are appended to it (see :meth:`episode`)."""
        if self.num_envs == 1:
            return [self.episode(policy, max_steps, frames if j == 0 else None) for j in range(num_episodes)]
        limit = self._limit(max_steps)
        owed = [len(range(i, num_episodes, self.num_envs)) for i in range(self.num_envs)]  # episodes per copy
        order = [[] for _ in self.envs]  # each copy's finished episodes
        obs, rewards, active = {}, {}, []
        start, observe = _episodic(policy)
        for i, env in enumerate(self.envs):
            if owed[i]:
                obs[i], rewards[i] = env.reset()[0], []
                active.append(i)
                if start is not None:
                    start(i)
        recording = frames is not None  # copy 0's first episode: episode 0
        if recording:
            frames.append(self.render())
        while active:
            batch = torch.as_tensor(np.stack([obs[i] for i in active]), dtype=torch.float32, device=self.device)
            td = TensorDict({self.observation_key: batch}, batch_size=[len(active)])
            if start is not None:
                td.set("env_index", torch.tensor(active))
            actions = policy(td).get(self.action_key).cpu().numpy()
            still = []
            for row, i in enumerate(active):
                obs[i], reward, terminated, truncated, _ = self.envs[i].step(self._clip(actions[row]))
                rewards[i].append(reward)
                if observe is not None:
                    observe(i, reward)
                if recording and i == 0:
                    frames.append(self.render())
                if terminated or truncated or len(rewards[i]) >= limit:
                    recording = recording and i != 0
                    order[i].append((_float32_return(rewards[i]), len(rewards[i])))
                    owed[i] -= 1
                    if owed[i]:
                        obs[i], rewards[i] = self.envs[i].reset()[0], []
                        if start is not None:
                            start(i)
                    else:
                        continue
                still.append(i)
            active = still
        return [order[j % self.num_envs][j // self.num_envs] for j in range(num_episodes)]

    def _clip(self, action: np.ndarray) -> np.ndarray:
        space = self.env.action_space
        low, high = getattr(space, "low", None), getattr(space, "high", None)
        return action if low is None else np.clip(action, low, high)

    def close(self) -> None:
        for env in self.envs:
            env.close()


def _episodic(policy) -> tuple:
    """``(start_episode, observe_reward)`` of an episodic policy (``observe_reward`` may be ``None``),
    ``(None, None)`` for any other."""
    start = getattr(policy, "start_episode", None)
    if not callable(start):
        return None, None
    observe = getattr(policy, "observe_reward", None)
    return start, observe if callable(observe) else None


def _float32_return(rewards) -> float:
    """The sum of an episode's rewards as TorchRL's rollout column [T, 1] of float32 rewards sums it."""
    return float(torch.tensor(rewards, dtype=torch.float32).unsqueeze(-1).sum())


def _render_kwargs(name: str, render_size: tuple[int, int] | None) -> dict:
    """``gym.make``'s keyword arguments for a copy that can render frames: ``render_mode="rgb_array"``
    where the env offers it (and ``width`` / ``height`` for a ``render_size``)."""
    import gymnasium as gym
    from gymnasium.envs.registration import load_env_creator

    spec = gym.spec(name)
    creator = load_env_creator(spec.entry_point) if isinstance(spec.entry_point, str) else spec.entry_point
    if "rgb_array" not in (getattr(creator, "metadata", {}) or {}).get("render_modes", ()):
        if render_size is not None:
            raise VideoError(f"{name} cannot render frames, so render_size={render_size} has no use.")
        return {}
    kwargs = {"render_mode": "rgb_array"}
    if render_size is not None:
        from gymnasium.envs.mujoco import MujocoEnv

        if not (isinstance(creator, type) and issubclass(creator, MujocoEnv)):
            raise VideoError(f"render_size sets a MuJoCo env's frame size; {name} renders at its own size.")
        kwargs["width"], kwargs["height"] = (int(v) for v in render_size)
    return kwargs


def offscreen_gl_default() -> None:
    """Set ``MUJOCO_GL=egl`` (MuJoCo's offscreen rendering) when it is unset and there is no display;
    a value already set, or a display, is left as it is."""
    if "MUJOCO_GL" not in os.environ and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        os.environ["MUJOCO_GL"] = "egl"


def check_video_support() -> None:
    """Raise :class:`VideoError` (naming the ``video`` extra) unless imageio and its ffmpeg encoder import."""
    try:
        import imageio  # noqa: F401
        import imageio_ffmpeg
    except ImportError as err:
        raise VideoError(f"Writing an mp4 needs {VIDEO_HELP}; here: {err}.") from None
    try:
        imageio_ffmpeg.get_ffmpeg_exe()
    except RuntimeError as err:
        raise VideoError(f"imageio-ffmpeg finds no ffmpeg executable ({err}); a video needs {VIDEO_HELP}.") from None


def write_video(path: str | os.PathLike, frames, fps: int) -> Path:
    """Write ``frames`` (``[height, width, 3]`` uint8 arrays) to the mp4 ``path`` (H.264, its folder
    made), through a temporary file renamed into place: an interrupted write leaves no partial video.

    Examples:
        >>> import tempfile
        >>> frames = [np.full((16, 16, 3), 10 * i, dtype=np.uint8) for i in range(5)]
        >>> path = write_video(Path(tempfile.mkdtemp()) / "videos" / "a.mp4", frames, fps=10)
        >>> import imageio
        >>> with imageio.get_reader(path) as reader:
        ...     sum(1 for _ in reader)
        5
    """
    path = Path(path)
    if path.suffix != ".mp4":
        raise VideoError(f"A video is written as an .mp4 file, got {str(path)!r}.")
    check_video_support()
    import imageio

    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(f".{path.stem}.partial.mp4")
    # macro_block_size=1: any frame size, unscaled (the frames' width and height as rendered)
    imageio.mimwrite(partial, list(frames), fps=fps, codec="libx264", macro_block_size=1)
    os.replace(partial, path)
    return path


def video_path(run_dir: str | os.PathLike, step: int) -> Path:
    """Where a recipe's evaluation at ``step`` (frames online, updates offline) writes its video:
    ``<run dir>/videos/eval_<step>.mp4`` (written with the ``eval.video`` setting:
    :func:`~torchrl_atq.recipes.factories.eval_video_path`).

    Examples:
        >>> video_path("runs/a", 2000).as_posix()
        'runs/a/videos/eval_2000.mp4'
    """
    return Path(run_dir) / "videos" / f"eval_{int(step)}.mp4"


@torch.no_grad()
def evaluate(
    env, policy, *, num_episodes: int = 10, max_steps: int = 1000, video: str | os.PathLike | None = None
) -> dict:
    """Run ``num_episodes`` episodes of ``policy`` with ``ExplorationType.DETERMINISTIC`` in ``env``, a
    TorchRL env or a :class:`GymnasiumEvalEnv`.

    For a TanhNormal actor that is ``tanh(loc)`` rescaled to the action bounds (TanhNormal has no
    ``mean``). Each episode stops at termination/truncation or after ``max_steps`` steps. ``policy`` is
    any callable from a TensorDict holding the observation to one holding the action (an algorithm's
    evaluation policy: :func:`~torchrl_atq.recipes.trained_models.load_policy`).

    ``video``: an mp4 path for the first episode (a :class:`GymnasiumEvalEnv` only; :func:`write_video`),
    ``length + 1`` frames; the returns are those of the same evaluation without a video.

    Returns:
        ``{"return": mean return, "return_std", "length": mean episode length,
        "returns": list of the episodes' returns, "lengths": their lengths}``.
    """
    if num_episodes < 1:
        raise ValueError(f"num_episodes must be >= 1, got {num_episodes}.")
    frames = None
    if video is not None:
        if not isinstance(env, GymnasiumEvalEnv):
            raise VideoError(f"A video is recorded in a GymnasiumEvalEnv, got {type(env).__name__}.")
        check_video_support()  # before the episodes: a missing encoder is reported at once
        frames = []
    if not isinstance(env, GymnasiumEvalEnv) and _episodic(policy)[0] is not None:
        raise TypeError(
            f"{type(policy).__name__} keeps a state per episode (start_episode), which a GymnasiumEvalEnv "
            f"drives; it cannot run in a {type(env).__name__} rollout."
        )
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        if isinstance(env, GymnasiumEvalEnv):
            episodes = env.episodes(policy, num_episodes, max_steps, frames)
        else:
            episodes = []
            for _ in range(num_episodes):
                td = env.rollout(max_steps, policy, auto_reset=True, break_when_any_done=True, auto_cast_to_device=True)
                episodes.append((float(td["next", "reward"].sum()), int(td.shape[-1])))
    returns, lengths = [ret for ret, _ in episodes], [length for _, length in episodes]
    if frames is not None:
        write_video(video, frames, env.fps)
    mean = sum(returns) / len(returns)
    std = math.sqrt(sum((r - mean) ** 2 for r in returns) / len(returns))
    out = {"return": mean, "return_std": std, "length": sum(lengths) / len(lengths), "returns": returns}
    out["lengths"] = lengths
    return out
