"""sota_scripts/evaluate.py: a trained run's deterministic return and an mp4 of one episode, from short
real runs of both recipes (the returns equal the runs' own evaluations where those are a function of
the seed), the recipes' ``eval.video`` setting, every algorithm's policy loaded, and the refusals."""

from __future__ import annotations

import gc
import importlib.util
import json
import math
import os
import re
import shutil
import sys
from pathlib import Path

import imageio
import numpy as np
import pytest
import torch
from conf_dirs import conf_dir
from hydra import compose, initialize_config_dir
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_atq.recipes.algorithms import ALGORITHMS as OFFLINE_ALGORITHMS
from torchrl_atq.recipes.algorithms import ONLINE_ALGORITHMS
from torchrl_atq.recipes.config import RESUMABLE_CHANGES, ConfigError, check_online_config, key_in, resume_metadata
from torchrl_atq.recipes.factories import make_loss_module, make_models
from torchrl_atq.recipes.offline import check_offline_config
from torchrl_atq.recipes.run.checkpoint import Checkpointer
from torchrl_atq.recipes.trained_models import load_policy
from torchrl_atq.recipes.training.envs import env_specs, make_env
from torchrl_atq.recipes.training.evaluation import GymnasiumEvalEnv, evaluate, offscreen_gl_default
from torchrl_atq.recipes.training.models import make_sac_models

ROOT = Path(__file__).resolve().parents[1]


def _load_script(name):
    spec = importlib.util.spec_from_file_location(f"{name}_evaluate_test", ROOT / "sota_scripts" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


command = _load_script("evaluate")
online = _load_script("atq_sac_online")
offline = _load_script("atq_sac_offline")
make_dataset = _load_script("make_dataset")

#: HalfCheetah-v5 (real-valued returns, no termination: every episode 20 steps), 16x16 networks,
#: evaluations of 3 episodes in 2 envs side by side at 100 and 200 frames, checkpoints at both
ONLINE = [
    "env=halfcheetah",
    "estimator=sac",
    "network.num_cells=16",
    "optim.batch_size=32",
    "collector.total_frames=200",
    "collector.init_random_frames=100",
    "collector.frames_per_batch=100",
    "collector.max_episode_steps=20",
    "replay_buffer.size=1000",
    "eval.interval_frames=100",
    "eval.episodes=3",
    "eval.num_envs=2",
    "checkpoint.interval_frames=100",
    "checkpoint.keep=3",
    "logger.backend=csv",
    "progress_bar=false",
]
STEPS = 20  # collector.max_episode_steps
OFFLINE_STEPS = 15  # eval.max_steps

#: the scripts pass eval.video's path to evaluate() (the recipe setting's wiring)
VIDEO_WIRED = {
    recipe: "eval_video_path" in (ROOT / "sota_scripts" / f"atq_sac_{recipe}.py").read_text()
    for recipe in ("online", "offline")
}
NOT_WIRED = "the recipe script does not yet pass video=eval_video_path(cfg, run.run_dir, step) to evaluate()"


def _cfg(name, *overrides):
    with initialize_config_dir(config_dir=conf_dir(name), version_base="1.3"):
        return compose(config_name=name, overrides=list(overrides))


def _evaluations(run):
    return [json.loads(line) for line in (run / "evaluations.jsonl").read_text().splitlines()]


def _frames(path):
    with imageio.get_reader(path) as reader:
        return [np.asarray(f) for f in reader]


def _step(run, n):
    return run / "checkpoints" / f"step_{n:012d}"


@pytest.fixture(scope="module")
def online_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("evaluate") / "online"
    online.train(_cfg("online", *ONLINE), run)
    return run


@pytest.fixture(scope="module")
def offline_data(tmp_path_factory):
    """A small random HalfCheetah-v5 file, written by make_dataset.py."""
    path = tmp_path_factory.mktemp("evaluate_offline") / "hc-random.hdf5"
    make_dataset.main(["random", "--env", "HalfCheetah-v5", "--steps", "1200", "--out", str(path), "--num-envs", "1"])
    return path


def _offline(data, *overrides):
    """A short IQL run's config: evaluations at 10 (2 episodes) and 20 updates (the final one, 3)."""
    return _cfg(
        "offline",
        "dataset=local_halfcheetah_medium",
        f"dataset.path={data}",
        "algo=iql",
        "network.num_cells=16",
        "dataset.num_qvalue_nets=2",
        "optim.batch_size=32",
        "optim.num_updates=20",
        "eval.interval_updates=10",
        "eval.episodes=2",
        "eval.final_episodes=3",
        "eval.num_envs=2",
        f"eval.max_steps={OFFLINE_STEPS}",
        "checkpoint.interval_updates=10",
        "checkpoint.keep=3",
        "logger.backend=csv",
        "progress_bar=false",
        *overrides,
    )


@pytest.fixture(scope="module")
def offline_run(offline_data):
    run = offline_data.parent / "run"
    offline.train(_offline(offline_data), run)
    return run


# ----------------------------------------------------------------------------- the command, online
@pytest.mark.slow
def test_command_reproduces_the_online_runs_first_evaluation(online_run, tmp_path, capsys):
    """The default seed, seed + 10000, is the evaluation env's seed of a fresh online run: its first
    evaluation (at 100 frames, from the checkpoint written then) comes back to the last digit."""
    first = _evaluations(online_run)[0]
    assert first["frames"] == 100
    out = command.main([str(_step(online_run, 100)), "--json", str(tmp_path / "eval.json")])
    shown = capsys.readouterr().out
    assert (out["seed"], out["episodes"], out["num_envs"], out["max_steps"]) == (10_000, 3, 2, STEPS)
    assert (out["step"], out["unit"], out["algorithm"], out["recipe"]) == (100, "frames", "sac", "online")
    assert out["return"] == first["return"] and out["return_std"] == first["return_std"]
    assert out["length"] == first["length"] == STEPS and out["lengths"] == [STEPS] * 3
    assert out["run_evaluation"] == first and "(reproduced)" in shown
    # three initial states, three returns (HalfCheetah's are real numbers)
    returns = out["returns"]
    assert len(set(returns)) == 3
    mean = sum(returns) / 3
    assert out["return"] == mean and out["return_std"] == math.sqrt(sum((r - mean) ** 2 for r in returns) / 3)
    assert json.loads((tmp_path / "eval.json").read_text()) == json.loads(json.dumps(out))
    for j, ret in enumerate(returns):  # the table: one row per episode, then the mean and std
        assert re.search(rf"^\s+{j}\s+{ret:.4f}\s+{STEPS}$", shown, re.M), shown
    assert re.search(rf"^\s+mean\s+{mean:.4f}\s", shown, re.M) and re.search(
        rf"^\s+std\s+{out['return_std']:.4f}$", shown, re.M
    )


@pytest.mark.slow
def test_a_later_online_evaluation_continues_the_env_stream(online_run, capsys):
    """The online evaluation env is seeded once: the evaluation at 200 frames played the episodes after
    the first evaluation's. The recipes' evaluation code replays that exactly; the command, seeded anew,
    plays other initial states and says whose evaluation it shows."""
    first, last = _evaluations(online_run)
    env = GymnasiumEvalEnv("HalfCheetah-v5", seed=10_000, num_envs=2)
    for ckpt, row in ((100, first), (200, last)):
        policy, _ = load_policy(_step(online_run, ckpt))
        out = evaluate(env, policy, num_episodes=3, max_steps=STEPS)
        assert (out["return"], out["return_std"], out["length"]) == (row["return"], row["return_std"], row["length"])
    env.close()
    out = command.main([str(online_run)])  # the run dir: its latest checkpoint
    assert out["step"] == 200 and out["run_evaluation"] == last
    assert out["return"] != last["return"] and "(reproduced)" not in capsys.readouterr().out


@pytest.mark.slow
def test_command_video_of_the_first_episode(online_run, tmp_path):
    """--video: an mp4 of episode 0, a frame after the reset and one after each step; the returns are
    those of the same evaluation without a video."""
    args = [str(online_run), "--episodes", "2", "--seed", "7"]
    plain = command.main(args)
    video = tmp_path / "out" / "cheetah.mp4"
    out = command.main([*args, "--video", str(video), "--video-size", "64", "48"])
    assert out["returns"] == plain["returns"] and out["video"] == str(video)
    frames = _frames(video)
    assert len(frames) == out["lengths"][0] + 1 == STEPS + 1
    assert frames[0].shape == (48, 64, 3) and frames[0].dtype == np.uint8
    assert not np.array_equal(frames[0], frames[-1])  # the cheetah moved
    assert sorted(p.name for p in video.parent.iterdir()) == ["cheetah.mp4"]  # no partial file left


def test_video_frames_are_the_first_episodes(tmp_path):
    """evaluate(video=...): episodes that end early (InvertedPendulum falls), in one env and in two side
    by side: the video has episode 0's length + 1 frames, and the returns and lengths equal a video-less
    evaluation's."""
    torch.manual_seed(1)
    specs = env_specs(make_env("InvertedPendulum-v5"))
    actor, _ = make_sac_models(specs["obs_dim"], specs["action_spec"], num_cells=8, depth=1)
    for num_envs in (1, 2):
        plain = evaluate(GymnasiumEvalEnv("InvertedPendulum-v5", seed=6, num_envs=num_envs), actor, num_episodes=4)
        env = GymnasiumEvalEnv("InvertedPendulum-v5", seed=6, num_envs=num_envs, render_size=(32, 32))
        path = tmp_path / f"ip{num_envs}.mp4"
        out = evaluate(env, actor, num_episodes=4, max_steps=1000, video=path)
        env.close()
        lengths = out["lengths"]
        assert lengths[0] < 1000 and lengths[0] != lengths[1]  # it fell, and episode 1 has another length
        assert out["returns"] == plain["returns"] and lengths == plain["lengths"]
        assert len(_frames(path)) == lengths[0] + 1, (num_envs, lengths)


def test_offscreen_rendering_is_egl_without_a_display(monkeypatch):
    for var in ("MUJOCO_GL", "DISPLAY", "WAYLAND_DISPLAY"):
        monkeypatch.delenv(var, raising=False)
    offscreen_gl_default()
    assert os.environ["MUJOCO_GL"] == "egl"
    monkeypatch.setenv("MUJOCO_GL", "osmesa")  # a user's choice is kept
    offscreen_gl_default()
    assert os.environ["MUJOCO_GL"] == "osmesa"
    monkeypatch.delenv("MUJOCO_GL")
    monkeypatch.setenv("DISPLAY", ":0")  # a display: MuJoCo picks its backend itself
    offscreen_gl_default()
    assert "MUJOCO_GL" not in os.environ


# ----------------------------------------------------------------------------- the recipes' eval.video
@pytest.mark.slow
@pytest.mark.xfail(not VIDEO_WIRED["online"], strict=True, reason=NOT_WIRED)
def test_eval_video_setting_writes_each_evaluation(online_run, tmp_path):
    """eval.video=true: <run dir>/videos/eval_<frames>.mp4 at each evaluation, of its first episode,
    and evaluations.jsonl the same as the run's without videos."""
    run = tmp_path / "with_videos"
    online.train(_cfg("online", *ONLINE, "eval.video=true"), run)
    assert (run / "evaluations.jsonl").read_text() == (online_run / "evaluations.jsonl").read_text()
    videos = run / "videos"
    assert sorted(p.name for p in videos.iterdir()) == ["eval_100.mp4", "eval_200.mp4"]
    for path in videos.iterdir():
        assert len(_frames(path)) == STEPS + 1  # HalfCheetah runs every episode to the step limit
    assert not (online_run / "videos").exists()


def test_a_video_this_machine_cannot_render_is_refused_before_training(tmp_path, monkeypatch, capsys):
    """eval.video where MuJoCo cannot render offscreen (no EGL): the run stops before it trains, with the
    rendering error as a refusal (exit status 2, no traceback), not at its first evaluation."""
    from torchrl_atq.recipes.run.run_context import exit_on_fault
    from torchrl_atq.recipes.training.evaluation import VideoError

    def no_gl(self):
        raise VideoError(f"Rendering {self.name} offscreen failed (MUJOCO_GL='egl'): no EGL display.")

    evaluations = []
    monkeypatch.setattr(GymnasiumEvalEnv, "render", no_gl)
    monkeypatch.setattr(online, "evaluate", lambda *a, **k: evaluations.append(k) or evaluate(*a, **k))
    run = tmp_path / "run"
    with pytest.raises(SystemExit) as stopped, exit_on_fault():
        online.train(_cfg("online", *ONLINE, "eval.video=true"), run)
    assert stopped.value.code == 2 and evaluations == []  # refused before any training or evaluation
    err = capsys.readouterr().err
    assert "Refused: Rendering" in err and "offscreen failed" in err and "Traceback" not in err
    assert not (run / "evaluations.jsonl").exists() and not (run / "checkpoints").exists()


def test_eval_video_is_a_checked_resumable_setting(monkeypatch):
    for name, extra in (("online", ()), ("offline", ())):
        with pytest.raises(ConfigError, match=r"eval\.video must be true or false, got 'yes'"):
            (check_online_config if name == "online" else check_offline_config)(_cfg(name, "eval.video=yes", *extra))
    cfg_off, cfg_on = _cfg("online"), _cfg("online", "eval.video=true")
    assert cfg_off.eval.video is False
    check_online_config(cfg_on)
    # a checkpoint records no eval.* setting: a run resumes with the video switched on or off
    assert key_in("eval.video", RESUMABLE_CHANGES) and resume_metadata(cfg_on) == resume_metadata(cfg_off)
    real_find_spec = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "imageio_ffmpeg" else real_find_spec(name, *a)
    )
    with pytest.raises(ConfigError, match=r'eval\.video=true writes mp4 files .* pip install -e "\.\[video\]"'):
        check_online_config(cfg_on)


# ----------------------------------------------------------------------------- the command, offline
@pytest.mark.slow
def test_command_reproduces_the_offline_runs_evaluations(offline_run):
    """Offline, each evaluation reseeds with seed + 10000 + updates: the final one (3 episodes) and the
    one at 10 updates (2 episodes) come back to the last digit."""
    mid, final = _evaluations(offline_run)
    for path, row in ((offline_run, final), (_step(offline_run, 10), mid)):
        out = command.main([str(path)])
        assert (out["algorithm"], out["recipe"], out["unit"], out["step"]) == (
            "iql",
            "offline",
            "updates",
            row["updates"],
        )
        assert out["seed"] == 10_000 + row["updates"] and out["episodes"] == row["episodes"]
        assert out["max_steps"] == OFFLINE_STEPS
        assert (out["return"], out["return_std"], out["length"]) == (row["return"], row["return_std"], row["length"])
        assert len(set(out["returns"])) == row["episodes"]


@pytest.mark.slow
@pytest.mark.xfail(not VIDEO_WIRED["offline"], strict=True, reason=NOT_WIRED)
def test_offline_eval_video_setting(offline_data, offline_run):
    run = offline_data.parent / "with_videos"
    offline.train(_offline(offline_data, "eval.video=true"), run)
    assert (run / "evaluations.jsonl").read_text() == (offline_run / "evaluations.jsonl").read_text()
    videos = run / "videos"
    assert sorted(p.name for p in videos.iterdir()) == ["eval_10.mp4", "eval_20.mp4"]
    for path in videos.iterdir():
        assert len(_frames(path)) == OFFLINE_STEPS + 1  # HalfCheetah runs every episode to eval.max_steps


# ----------------------------------------------------------------------------- every algorithm, refusals
ALGORITHMS = [
    ("online", ["loss=sac"]),
    ("online", ["loss=crossq", "loss.critic_num_cells=16"]),
    ("online", ["loss=tqc"]),
    # every one of the registry that evaluates its actor (DT's context policy: tests/test_dt.py)
    *[("offline", [f"algo={name}"]) for name, algo in OFFLINE_ALGORITHMS.items() if algo.make_eval_policy is None],
]


@pytest.mark.parametrize(("recipe", "overrides"), ALGORITHMS, ids=[o[0].split("=")[1] for _, o in ALGORITHMS])
def test_every_algorithm_gives_its_trained_actor(recipe, overrides, tmp_path):
    """A checkpoint of each algorithm the recipes train (its loss built by the recipes' factories):
    load_policy gives back its actor, with the saved weights, and the actor acts."""
    env = "env=inverted_pendulum" if recipe == "online" else "dataset.num_qvalue_nets=2"
    cfg = _cfg(recipe, env, "network.num_cells=8", *overrides)
    specs = env_specs(make_env(cfg.env.name))
    torch.manual_seed(1)
    actor, qvalue = make_models(cfg, specs)
    loss = make_loss_module(cfg, actor, qvalue, specs=specs)
    Checkpointer(tmp_path / "checkpoints", metadata=resume_metadata(cfg, specs, recipe=recipe)).save(7, {"loss": loss})
    policy, ckpt = load_policy(tmp_path)
    assert ckpt.step == 7 and type(policy) is type(actor)
    mine, saved = policy.state_dict(), actor.state_dict()
    assert mine.keys() == saved.keys() and all(torch.equal(mine[k], saved[k]) for k in saved)
    obs = TensorDict({"observation": torch.zeros(specs["obs_dim"])})
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        assert torch.equal(policy(obs.clone())["action"], actor(obs.clone())["action"])


def _refused(capsys, *args) -> str:
    with pytest.raises(SystemExit) as exc:
        command.main([str(a) for a in args])
    assert exc.value.code == command.EXIT_REFUSED == 2
    return capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")  # gymnasium's half-made viewer
def test_refusals_say_what_is_wrong(online_run, tmp_path, capsys, monkeypatch):
    (tmp_path / "empty").mkdir()
    assert "No checkpoint found at" in _refused(capsys, tmp_path / "empty")
    assert "does not exist" in _refused(capsys, tmp_path / "nothing")
    # a checkpoint of an algorithm with no evaluation policy
    run = tmp_path / "redq_run"
    shutil.copytree(online_run, run)
    manifest = _step(run, 200) / "manifest.json"
    data = json.loads(manifest.read_text())
    data["metadata"]["loss.name"] = "redq"
    manifest.write_text(json.dumps(data))
    err = _refused(capsys, run)
    assert "was trained by algorithm 'redq', which has no evaluation policy here; known: " in err
    known = err.split("known: ")[1].split(" (")[0].split(", ")
    every = {"sac", "crossq", "tqc", *OFFLINE_ALGORITHMS, *ONLINE_ALGORITHMS}
    assert sorted(known) == sorted(every) and "register_eval_policy" in err
    # no encoder: refused before anything is loaded, naming the extra and the system library
    with monkeypatch.context() as m:
        m.setitem(sys.modules, "imageio_ffmpeg", None)
        err = _refused(capsys, tmp_path / "nothing", "--video", tmp_path / "v.mp4")
    assert 'pip install -e ".[video]"' in err and "libegl1" in err and "does not exist" not in err
    # no EGL: the renderer's import fails
    monkeypatch.setenv("MUJOCO_GL", "egl")
    monkeypatch.setitem(sys.modules, "mujoco.egl", None)
    err = _refused(capsys, online_run, "--episodes", "1", "--video", tmp_path / "v.mp4")
    assert "Rendering HalfCheetah-v5 offscreen failed (MUJOCO_GL='egl')" in err and "libegl1" in err
    assert not (tmp_path / "v.mp4").exists()
    gc.collect()  # the viewer whose GL context failed is collected here, its __del__'s error ignored
