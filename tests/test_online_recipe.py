"""Integration tests of the online recipe: real short runs on MuJoCo envs through Hydra.

In-process runs compose the config with Hydra's compose API and call the script's ``train``;
the SIGTERM and multirun tests start the script as a subprocess. Runs are tiny (a few hundred
frames, 16-unit networks, batch 16) but go through the whole pipeline: env + transforms,
Collector, replay buffer, ATQSACLoss, scheduler, evaluation, CSV logs, checkpoints.
"""

from __future__ import annotations

import importlib.util
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from conf_dirs import ONLINE_CONF
from hydra import compose, initialize_config_dir
from hydra.errors import MissingConfigException
from omegaconf import OmegaConf

from torchrl_atq.estimators import ESTIMATORS
from torchrl_atq.recipes.config import ConfigError, check_online_config
from torchrl_atq.recipes.run.checkpoint import CheckpointError, read_manifest
from torchrl_atq.recipes.run.logging import read_scalars
from torchrl_atq.recipes.run.run_state import EXIT_INTERRUPTED
from torchrl_atq.scheduler import base_level_for_return

ROOT = Path(__file__).resolve().parents[1]
CONF = ONLINE_CONF
SCRIPT = ROOT / "sota_scripts" / "atq_sac_online.py"
PLOT = ROOT / "sota_scripts" / "plot.py"

# a tiny but complete run: 200 frames, updates from frame 100, checkpoints every 100 frames
TINY = [
    "collector.total_frames=200",
    "collector.init_random_frames=100",
    "collector.frames_per_batch=50",
    "collector.max_episode_steps=200",
    "replay_buffer.size=10000",
    "optim.batch_size=16",
    "network.num_cells=16",
    "eval.interval_frames=100",
    "eval.episodes=1",
    "checkpoint.interval_frames=100",
    "logger.log_interval_frames=50",
    "progress_bar=false",
    "estimator.max_level=4",
]


def expected_updates(total_frames, init=100, fpb=50):
    """utd 1 from the batch that reaches init_random_frames (included) to the end."""
    return total_frames - init + fpb


def _load_script():
    spec = importlib.util.spec_from_file_location("atq_sac_online", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def script():
    return _load_script()


def make_cfg(overrides):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose("online", overrides=list(overrides))


def run_inprocess(script, run_dir, overrides):
    cfg = make_cfg(overrides)
    return script.train(cfg, Path(run_dir))


def _subprocess_env():
    """The scripts import the installed package (``pip install -e .``): no PYTHONPATH, no sys.path shim."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["HYDRA_FULL_ERROR"] = "1"
    return env


@pytest.fixture(scope="module")
def estimator_runs(script, tmp_path_factory):
    """One tiny Hopper-v5 run per estimator (b fixed for the one-level kinds)."""
    root = tmp_path_factory.mktemp("estimators")
    out = {}
    for kind in ESTIMATORS:
        extra = [f"estimator={kind}", "env=hopper", "seed=0"]
        if kind in ("qmc", "mc"):
            extra.append("estimator.base_level=2")
        out[kind] = run_inprocess(script, root / kind, TINY + extra)
    return root, out


# ------------------------------------------------------------------------------------ runs
@pytest.mark.slow
@pytest.mark.parametrize("kind", ESTIMATORS)
def test_every_estimator_runs_to_the_end(estimator_runs, kind):
    _, runs = estimator_runs
    summary = runs[kind]
    run_dir = Path(summary["run_dir"])
    assert summary["finished"] and summary["frames"] == 200
    assert summary["replay_buffer_len"] == 200
    assert summary["updates"] == expected_updates(200)
    scalars = read_scalars(run_dir / "logs")
    for name in (
        "train_loss_actor",
        "train_loss_qvalue",
        "train_loss_alpha",
        "train_alpha",
        "train_entropy",
        "train_num_points",
        "train_cum_points",
        "train_frames_per_s",
        "train_updates_per_s",
        "eval_return",
    ):
        assert scalars.get(name), f"{name} was not logged; logged: {sorted(scalars)}"
    assert [s for s, _ in scalars["eval_return"]] == [100, 200]
    points = [v for _, v in scalars["train_num_points"]]
    if kind == "sac":
        assert set(points) == {1.0} and "train_base_level" not in scalars
    elif kind in ("qmc", "mc"):
        assert set(points) == {4.0}  # 2^b with b = 2 on every update
    else:
        assert all(1 <= p <= 16 for p in points)  # two-level, M = 4
    # the cumulative count is the sum over updates, also restored from the sampler's state
    assert scalars["train_cum_points"][-1][1] == pytest.approx(summary["mean_points_per_update"] * summary["updates"])
    manifest = read_manifest(run_dir)
    assert manifest["step"] == 200 and manifest["buffers"] == {"replay_buffer": 200}


def test_sac_estimator_is_sacloss_forward(script):
    """estimator=sac goes through ATQSACLoss, whose actor term is SACLoss's own."""
    from torchrl.objectives import SACLoss

    from torchrl_atq.recipes.training.envs import env_specs, make_env
    from torchrl_atq.recipes.training.models import make_atq_loss, make_sac_models

    env = make_env("Hopper-v5", seed=0)
    s = env_specs(env)
    td = env.rollout(8)
    env.close()
    actor, qvalue = make_sac_models(s["obs_dim"], s["action_spec"], num_cells=8)
    loss = make_atq_loss(actor, qvalue, estimator="sac", max_level=4)
    ref = SACLoss(actor, qvalue, num_qvalue_nets=2, loss_function="l2", delay_qvalue=True)
    ref.load_state_dict({k: v for k, v in loss.state_dict().items() if not k.startswith("sampler")}, strict=False)
    torch.manual_seed(3)
    a = loss.actor_loss(td)[0]
    torch.manual_seed(3)
    b = ref.actor_loss(td)[0]
    torch.testing.assert_close(a, b)


@pytest.mark.slow
def test_scheduler_changes_base_level_during_a_run(script, tmp_path):
    # InvertedPendulum returns of random-ish policies are 2..40: with beta=0.05 and M=4, eq. 11
    # gives b = 3 for R < ~6, 2 up to ~16, then 1 and 0: b must move during the run.
    summary = run_inprocess(
        script, tmp_path / "run", TINY + ["env=inverted_pendulum", "estimator=atq", "estimator.beta=0.05"]
    )
    scalars = read_scalars(Path(summary["run_dir"]) / "logs")
    levels = {v for _, v in scalars["train_base_level"]}
    assert len(levels) >= 2, f"b never changed: {levels}"
    state = torch.load(Path(summary["checkpoint"]) / "state.pt", weights_only=True)
    sched = state["scheduler"]
    # eq. 11 uses the latest return: one observation per batch that finished an episode
    assert 0 < sched["num_returns"] <= summary["episodes"]
    assert sched["base_level"] == base_level_for_return(sched["last_return"], 4, 0.05)
    assert state["loss"]["sampler._extra_state"]["base_level"] == sched["base_level"]


def test_fixed_base_level_has_no_scheduler(script, tmp_path):
    summary = run_inprocess(
        script,
        tmp_path / "run",
        TINY
        + [
            "env=inverted_pendulum",
            "estimator=atq",
            "estimator.base_level=1",
            "collector.total_frames=150",
            "eval.interval_frames=0",
        ],
    )
    scalars = read_scalars(Path(summary["run_dir"]) / "logs")
    assert {v for _, v in scalars["train_base_level"]} == {1.0}
    state = torch.load(Path(summary["checkpoint"]) / "state.pt", weights_only=True)
    assert "scheduler" not in state


# ------------------------------------------------------------------------------------ kill and resume
def _wait_for(proc, path, needle, timeout=240):
    t0 = time.time()
    while time.time() - t0 < timeout:
        if path.exists() and needle in path.read_text():
            return True
        if proc.poll() is not None:
            return False
        time.sleep(0.3)
    return False


@pytest.mark.slow
def test_sigterm_then_resume_ends_at_total_frames(script, tmp_path):
    run_dir = tmp_path / "run"
    overrides = TINY + [
        "env=inverted_pendulum",
        "estimator=atq",
        "collector.total_frames=400",
        "checkpoint.interval_frames=0",
    ]
    log = tmp_path / "stdout.txt"
    with open(log, "w") as f:
        proc = subprocess.Popen(
            [sys.executable, str(SCRIPT), *overrides, f"hydra.run.dir={run_dir}"],
            stdout=f,
            stderr=subprocess.STDOUT,
            env=_subprocess_env(),
            cwd=tmp_path,
        )
    try:
        assert _wait_for(proc, log, "frames=200"), log.read_text()[-3000:]
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    out = log.read_text()
    assert rc == EXIT_INTERRUPTED, out[-3000:]
    assert "Stopped by SIGTERM" in out
    manifest = read_manifest(run_dir)
    stopped_at = manifest["step"]
    assert 200 <= stopped_at < 400
    assert manifest["buffers"]["replay_buffer"] == stopped_at
    # the killed run logged nothing past its checkpoint; fake a straggler row to check it is dropped
    with open(run_dir / "logs" / "scalars" / "train_updates.csv", "a") as f:
        f.write(f"{stopped_at + 50},12345.0\n")

    summary = run_inprocess(script, tmp_path / "unused", overrides + [f"resume={run_dir}"])
    assert summary["finished"]
    assert summary["frames"] == 400
    assert summary["replay_buffer_len"] == 400  # = an uninterrupted run's: nothing lost or duplicated
    assert summary["updates"] == expected_updates(400)
    assert Path(summary["run_dir"]) == run_dir
    scalars = read_scalars(run_dir / "logs")
    steps = [s for s, _ in scalars["train_updates"]]
    assert steps == sorted(steps) and steps[-1] == 400
    assert 12345.0 not in [v for _, v in scalars["train_updates"]]
    assert scalars["train_updates"][-1][1] == expected_updates(400)

    config_before = (run_dir / "config.yaml").read_text()
    # resuming a finished run is refused with a clear message
    with pytest.raises(CheckpointError, match="already >= collector.total_frames=400"):
        run_inprocess(script, tmp_path / "unused", overrides + [f"resume={run_dir}"])
    # and a run with another estimator cannot resume this checkpoint
    with pytest.raises(CheckpointError, match=r"estimator.kind: checkpoint 'atq', this run 'sac'"):
        run_inprocess(
            script,
            tmp_path / "unused",
            [o for o in overrides if o != "collector.total_frames=400"]
            + ["collector.total_frames=600", "estimator=sac", "estimator.max_level=4", f"resume={run_dir}"],
        )
    assert (run_dir / "config.yaml").read_text() == config_before  # refused resumes leave the record alone


@pytest.mark.slow
def test_evaluating_side_by_side_changes_the_evaluations_not_the_training(script, tmp_path):
    """eval.num_envs (default: all eval.episodes side by side) only changes which initial states the
    evaluation draws: the same seed gives the same weights, frames and episodes as evaluating in one
    env, and every evaluation averages eval.episodes episodes."""
    overrides = TINY + ["env=hopper", "estimator=atq", "eval.episodes=3", "checkpoint.keep=1"]
    side = run_inprocess(script, tmp_path / "side", overrides)
    one = run_inprocess(script, tmp_path / "one", overrides + ["eval.num_envs=1"])
    assert OmegaConf.load(tmp_path / "side" / "config.yaml").eval.num_envs == 3
    for key in ("frames", "updates", "episodes", "replay_buffer_len"):
        assert side[key] == one[key], key
    weights = [
        torch.load(next((tmp_path / name / "checkpoints").glob("step_*")) / "state.pt", weights_only=True)["loss"]
        for name in ("side", "one")
    ]
    for key, value in weights[0].items():
        if isinstance(value, torch.Tensor):
            assert torch.equal(value, weights[1][key]), key
    evals = [
        [json.loads(line) for line in (tmp_path / name / "evaluations.jsonl").read_text().splitlines()]
        for name in ("side", "one")
    ]
    assert [e["frames"] for e in evals[0]] == [e["frames"] for e in evals[1]] == [100, 200]
    assert all(e["length"] > 0 and math.isfinite(e["return"]) for e in evals[0])


@pytest.mark.slow
def test_resume_restores_state_exactly(script, tmp_path):
    """A checkpoint restores networks, target networks, alpha, optimizers, the sampler's stream and
    the scheduler bit for bit, and a run resumed from it ends like the uninterrupted one."""
    import shutil

    from torchrl_atq import BaseLevelScheduler
    from torchrl_atq.recipes.config import resume_metadata
    from torchrl_atq.recipes.run.checkpoint import Checkpointer
    from torchrl_atq.recipes.training.envs import env_specs, make_env
    from torchrl_atq.recipes.training.models import make_atq_loss, make_sac_models
    from torchrl_atq.recipes.training.update import SACUpdate

    overrides = TINY + [
        "env=inverted_pendulum",
        "estimator=atq",
        "collector.total_frames=200",
        "checkpoint.keep=5",
        "eval.interval_frames=0",
    ]
    full = run_inprocess(script, tmp_path / "run", overrides)
    ckpts = sorted((tmp_path / "run" / "checkpoints").glob("step_*"))
    assert [c.name for c in ckpts] == ["step_000000000100", "step_000000000200"]
    saved = torch.load(ckpts[0] / "state.pt", weights_only=True)
    assert saved["counters"]["frames"] == 100 and saved["counters"]["updates"] == expected_updates(100)

    cfg = make_cfg(overrides)
    env = make_env("InvertedPendulum-v5")
    specs = env_specs(env)
    env.close()
    actor, qvalue = make_sac_models(specs["obs_dim"], specs["action_spec"], num_cells=16)
    loss = make_atq_loss(actor, qvalue, estimator="atq", max_level=4, seed=123)  # other seed: other stream
    update = SACUpdate(loss, lr=3e-4)
    sched = BaseLevelScheduler(loss, beta=cfg.estimator.beta)
    ckpt = Checkpointer(tmp_path / "x", metadata=resume_metadata(cfg, specs))
    counters = ckpt.load(ckpts[0], {"loss": loss, "update": update, "scheduler": sched})
    assert counters == saved["counters"]
    for key, value in saved["loss"].items():
        mine = loss.state_dict()[key]
        if isinstance(value, torch.Tensor):
            assert torch.equal(mine, value), key
    assert torch.equal(loss.sampler.generator.get_state(), saved["loss"]["sampler._extra_state"]["generator_state"])
    assert loss.sampler.total_evaluated == saved["loss"]["sampler._extra_state"]["total_evaluated"] > 0
    assert update.optimizer.state_dict()["state"][0]["step"] == expected_updates(100)
    assert [g["name"] for g in update.optimizer.param_groups] == ["actor", "critic", "alpha"]
    assert sched.state_dict() == saved["scheduler"]

    # resume a copy of the run from its 100-frame checkpoint: same frames, updates, buffer size
    shutil.copytree(tmp_path / "run", tmp_path / "copy")
    resumed = run_inprocess(
        script, tmp_path / "unused", overrides + [f"resume={tmp_path / 'copy' / 'checkpoints' / ckpts[0].name}"]
    )
    for key in ("frames", "updates", "replay_buffer_len"):
        assert resumed[key] == full[key], key
    assert resumed["episodes"] > saved["counters"]["episodes"]


@pytest.mark.slow
def test_compiled_loss_trains_resumes_and_repeats(script, tmp_path):
    """compile.compile=true (inductor, the loss scope): the run records its draws as the eager one does,
    the same seed gives the same weights, and its checkpoint resumes without compiling."""
    import shutil

    overrides = TINY + ["env=inverted_pendulum", "estimator=sac", "compile.compile=true", "checkpoint.keep=5"]
    first = run_inprocess(script, tmp_path / "a", overrides)
    again = run_inprocess(script, tmp_path / "b", overrides)
    assert again["best_eval"] == first["best_eval"]
    assert first["updates"] == expected_updates(200) and first["mean_points_per_update"] == 1.0

    def final_loss(run):
        ckpt = sorted((tmp_path / run / "checkpoints").glob("step_*"))[-1]
        return torch.load(ckpt / "state.pt", weights_only=True)["loss"]

    a, b = final_loss("a"), final_loss("b")
    tensors = [k for k, v in a.items() if isinstance(v, torch.Tensor)]
    assert tensors and all(torch.equal(a[k], b[k]) for k in tensors)

    shutil.copytree(tmp_path / "a", tmp_path / "copy")
    mid = tmp_path / "copy" / "checkpoints" / "step_000000000100"
    resumed = run_inprocess(script, tmp_path / "unused", [*overrides[:-2], "compile.compile=false", f"resume={mid}"])
    assert resumed["frames"] == 200 and resumed["updates"] == first["updates"]


# ------------------------------------------------------------------------------------ corrupt checkpoints
@pytest.mark.slow
def test_corrupt_and_missing_checkpoints(script, tmp_path):
    overrides = TINY + [
        "env=inverted_pendulum",
        "estimator=sac",
        "collector.total_frames=100",
        "eval.interval_frames=0",
    ]
    summary = run_inprocess(script, tmp_path / "run", overrides)
    ckpt = Path(summary["checkpoint"])
    more = [o for o in overrides if not o.startswith("collector.total_frames")] + ["collector.total_frames=200"]
    # truncated state file
    data = (ckpt / "state.pt").read_bytes()
    (ckpt / "state.pt").write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="is corrupt"):
        run_inprocess(script, tmp_path / "x", more + [f"resume={ckpt}"])
    (ckpt / "state.pt").write_bytes(data)
    # a damaged replay buffer: a file cut short, then one of the right size that does not parse
    meta = ckpt / "replay_buffer" / "buffer_metadata.json"
    good = meta.read_bytes()
    meta.write_bytes(good[:-5])
    with pytest.raises(CheckpointError, match=r"replay buffer 'replay_buffer' is corrupt \(buffer_metadata.json"):
        run_inprocess(script, tmp_path / "x", more + [f"resume={ckpt}"])
    meta.write_bytes(b"{not json".ljust(len(good)))
    with pytest.raises(CheckpointError, match="replay buffer 'replay_buffer' cannot be loaded"):
        run_inprocess(script, tmp_path / "x", more + [f"resume={ckpt}"])
    # no manifest / not a checkpoint
    (ckpt / "manifest.json").unlink()
    with pytest.raises(CheckpointError, match="No checkpoint found"):
        run_inprocess(script, tmp_path / "x", more + [f"resume={ckpt}"])
    with pytest.raises(CheckpointError, match="does not exist"):
        run_inprocess(script, tmp_path / "x", more + [f"resume={tmp_path / 'nowhere'}"])


# ------------------------------------------------------------------------------------ config errors
@pytest.mark.parametrize(
    "override, message",
    [
        ("env.name=Hoper-v5", "env.name='Hoper-v5' is not a registered Gymnasium environment"),
        ("estimator.max_level=0", "estimator.max_level must be an integer in [1, 30], got 0"),
        ("estimator.beta=-0.1", "estimator.beta must be a finite number >= 0, got -0.1"),
        ("estimator.kind=atqq", "estimator.kind must be one of 'atq', 'atq_mc', 'qmc', 'mc', 'stochastic_qmc', 'sac'"),
        ("estimator.base_level=12", "estimator.base_level must satisfy 0 <= b < max_level=10, got 12"),
        ("estimator.base_level=fast", "estimator.base_level must be 'adaptive' or an integer"),
        ("collector.total_frames=1001", "must be a multiple of collector.frames_per_batch=1000"),
        ("optim.lr=0", "optim.lr must be a finite number > 0"),
        ("eval.num_envs=0", "eval.num_envs must be an integer >= 1, got 0"),
        ("replay_buffer.storage=disk", "replay_buffer.storage must be one of 'tensor', 'memmap'"),
        ("logger.backend=mlflow", "logger.backend must be one of 'csv', 'tensorboard', 'wandb', 'none'"),
        ("device=cuda:7" if not torch.cuda.is_available() else "device=tpu", "device="),
    ],
)
def test_config_errors_list_what_is_accepted(override, message):
    cfg = make_cfg([override])
    with pytest.raises(ConfigError) as err:
        check_online_config(cfg)
    assert message in str(err.value)


@pytest.mark.parametrize("kind", ["qmc", "mc"])
def test_one_level_kinds_accept_base_level_equal_to_max_level(kind):
    check_online_config(make_cfg([f"estimator={kind}", "estimator.max_level=5", "estimator.base_level=5"]))
    with pytest.raises(ConfigError, match="0 <= b <= max_level=5 for estimator.kind"):
        check_online_config(make_cfg([f"estimator={kind}", "estimator.max_level=5", "estimator.base_level=6"]))
    with pytest.raises(ConfigError, match="accepted only by the one-level kinds"):
        check_online_config(make_cfg(["estimator=atq", "estimator.max_level=5", "estimator.base_level=5"]))


def test_study_preset_takes_a_32_point_qmc_arm():
    # the matched QMC arm at 2^M points (M=5 in the presets) is accepted
    for preset in ("cpu_study_hopper", "cpu_study_halfcheetah"):
        cfg = make_cfg([f"experiment={preset}", "estimator=qmc", "study.qmc_base_level=5"])
        check_online_config(cfg)
        assert cfg.estimator.base_level == 5 and cfg.estimator.max_level == 5


def test_config_errors_are_reported_together():
    # one refusal listing each bad key with its value and what is accepted, in the config's order, nothing else
    cfg = make_cfg(["estimator.max_level=0", "estimator.beta=-1", "optim.batch_size=0"])
    with pytest.raises(ConfigError) as err:
        check_online_config(cfg)
    header, *bullets = str(err.value).split("\n")
    assert header == "Invalid configuration:"
    assert bullets == [
        "  - estimator.max_level must be an integer in [1, 30], got 0.",
        "  - estimator.beta must be a finite number >= 0, got -1.",
        "  - optim.batch_size must be an integer >= 1, got 0.",
    ]


def test_adaptive_base_level_rejected_for_sac():
    cfg = make_cfg(["estimator=sac", "estimator.base_level=adaptive"])
    with pytest.raises(ConfigError, match="meaningless for estimator.kind='sac'"):
        check_online_config(cfg)


@pytest.mark.slow
def test_every_config_group_option_validates():
    for env in ("hopper", "halfcheetah", "ant", "walker2d", "humanoidstandup", "humanoid", "inverted_pendulum"):
        for kind in ESTIMATORS:
            extra = ["estimator.base_level=2"] if (kind in ("qmc", "mc") and env == "inverted_pendulum") else []
            check_online_config(make_cfg([f"env={env}", f"estimator={kind}", *extra]))
    for exp in ("quickstart", "fig2", "fig4a_atq_vs_mc", "fig4b_atq_vs_stochastic", "fig4c_atq_vs_qmc"):
        check_online_config(make_cfg([f"experiment={exp}"]))
    cfg = make_cfg([])
    assert (cfg.env.name, cfg.estimator.max_level, cfg.estimator.beta) == ("HalfCheetah-v5", 10, 0.00015)
    assert (cfg.collector.total_frames, cfg.optim.batch_size, cfg.optim.lr) == (1_000_000, 256, 3e-4)
    hopper = make_cfg(["env=hopper"])
    assert hopper.estimator.beta == pytest.approx(0.0003333)


def test_unknown_group_option_lists_the_available_ones():
    with pytest.raises(MissingConfigException) as err:
        make_cfg(["estimator=bogus"])
    assert "atq_mc" in str(err.value) and "stochastic_qmc" in str(err.value)


@pytest.mark.slow
def test_bad_config_fails_before_training(tmp_path):
    proc = subprocess.run(
        [sys.executable, str(SCRIPT), "estimator.max_level=0", f"hydra.run.dir={tmp_path / 'run'}"],
        capture_output=True,
        text=True,
        env=_subprocess_env(),
        cwd=tmp_path,
        timeout=180,
    )
    assert proc.returncode != 0
    assert "estimator.max_level must be an integer in [1, 30], got 0" in proc.stderr + proc.stdout
    assert not (tmp_path / "run" / "checkpoints").exists() and not (tmp_path / "run" / "logs").exists()


# ------------------------------------------------------------------------------------ many runs, plots
@pytest.mark.slow
def test_multirun_two_jobs_through_joblib(tmp_path):
    pytest.importorskip("hydra_plugins.hydra_joblib_launcher")
    sweep = tmp_path / "sweep"
    overrides = [o for o in TINY if not o.startswith("collector.total_frames")] + [
        "collector.total_frames=150",
        "eval.interval_frames=0",
        "env=inverted_pendulum",
        "num_threads=1",
    ]
    proc = subprocess.run(
        [
            sys.executable,
            str(SCRIPT),
            "-m",
            "hydra/launcher=joblib_local",
            "hydra.launcher.n_jobs=2",
            "estimator=atq,sac",
            *overrides,
            f"hydra.sweep.dir={sweep}",
        ],
        capture_output=True,
        text=True,
        env=_subprocess_env(),
        cwd=tmp_path,
        timeout=400,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    assert "Joblib.Parallel(n_jobs=2" in proc.stdout + proc.stderr  # the joblib launcher ran the sweep
    summaries = [json.loads(p.read_text()) for p in sorted(sweep.rglob("summary.json"))]
    assert sorted(s["estimator"] for s in summaries) == ["atq", "sac"]
    assert all(s["finished"] and s["frames"] == 150 for s in summaries)


@pytest.mark.slow
def test_plot_on_produced_logs(estimator_runs, tmp_path):
    spec = importlib.util.spec_from_file_location("plot", PLOT)
    plot = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(plot)
    root, runs = estimator_runs
    out = tmp_path / "fig"
    assert plot.main([str(root), "--out", str(out), "--solved=-1e9"]) == 0
    for name in ("returns.png", "points.png"):
        assert (out / name).stat().st_size > 5000
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    table = (out / "summary.md").read_text()
    for kind in ESTIMATORS:
        assert f"| Hopper-v5 | {kind} | 1 |" in table
    assert "| Hopper-v5 | sac | 1 |" in table and "| 1.00 |" in table
    # frames-to-threshold: every run reached -1e9 at its first evaluation (100 frames)
    assert table.count("| 100 |") == len(ESTIMATORS)
    # --max-frames cuts every run at the same length: the final return becomes the 100-frame one
    assert plot.main([str(root), "--out", str(tmp_path / "cut"), "--max-frames", "100"]) == 0
    first_eval = {k: read_scalars(Path(r["run_dir"]) / "logs")["eval_return"][0][1] for k, r in runs.items()}
    cut = (tmp_path / "cut" / "summary.md").read_text()
    for kind, value in first_eval.items():
        assert f"| Hopper-v5 | {kind} | 1 | {value:.1f} [{value:.1f}, {value:.1f}] |" in cut
    # SAC runs alone: the returns figure, no points figure
    assert plot.main([runs["sac"]["run_dir"], "--out", str(tmp_path / "sac_only")]) == 0
    assert (tmp_path / "sac_only" / "returns.png").exists() and not (tmp_path / "sac_only" / "points.png").exists()
    with pytest.raises(SystemExit, match="no run directories"):
        plot.main([str(tmp_path / "fig"), "--out", str(tmp_path / "o2")])
    with pytest.raises(SystemExit, match="logged metrics"):
        plot.main([str(root), "--out", str(tmp_path / "o3"), "--metric", "eval/nope"])


@pytest.mark.slow
@pytest.mark.parametrize(
    "layout",
    [
        ["collector.num_workers=2"],
        ["collector.num_envs=2"],
        ["collector.num_workers=2", "collector.num_envs=2", "collector.frames_per_batch=100"],
    ],
    ids=["2 workers", "2 envs side by side", "2 workers x 2 envs"],
)
def test_collector_layouts_collect_every_frame_and_feed_the_scheduler(script, tmp_path, layout):
    """collector.num_workers=2 goes through MultiSyncCollector (one env per worker process),
    collector.num_envs=2 through TorchRL's batched GymWrapper over Gymnasium's SyncVectorEnv, and both
    together: every frame stored once, the updates owed, finished episodes counted and fed to eq. 11."""
    overrides = TINY + ["env=inverted_pendulum", "estimator=atq", "eval.interval_frames=0", *layout]
    summary = run_inprocess(script, tmp_path / "run", overrides)
    fpb = make_cfg(overrides).collector.frames_per_batch
    assert summary["finished"] and summary["frames"] == 200 and summary["replay_buffer_len"] == 200
    assert summary["updates"] == expected_updates(200, fpb=fpb)
    assert summary["episodes"] > 0
    state = torch.load(next((tmp_path / "run" / "checkpoints").glob("step_*")) / "state.pt", weights_only=False)
    assert state["scheduler"]["num_returns"] > 0


def test_a_run_with_envs_side_by_side_is_refused_as_a_medium_replay_source(script, tmp_path):
    from torchrl_atq.recipes.config import ConfigError

    with pytest.raises(ConfigError, match="must be a multiple of collector.num_workers x collector.num_envs = 3"):
        check_online_config(make_cfg(TINY + ["collector.num_envs=3"]))
    run_inprocess(script, tmp_path / "run", TINY + ["env=inverted_pendulum", "estimator=sac", "collector.num_envs=2"])
    spec = importlib.util.spec_from_file_location("make_dataset", ROOT / "sota_scripts" / "make_dataset.py")
    make_dataset = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(make_dataset)
    with pytest.raises(SystemExit, match="collector.num_envs=2: its replay buffer interleaves"):
        make_dataset.main(["medium-replay", "--buffer", str(tmp_path / "run"), "--out", str(tmp_path / "x.hdf5")])


@pytest.mark.slow
def test_tensorboard_backend(script, tmp_path):
    """The event file holds what the run logged: each evaluation at its frame (evaluations.jsonl's rows), the
    update count at each log interval, and every scalar but the timings equal to those a CSV-logged twin run
    (same seed, same run) writes."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator  # the test extra has it

    overrides = TINY + ["env=inverted_pendulum", "estimator=sac", "collector.total_frames=150"]
    summary = run_inprocess(script, tmp_path / "run", [*overrides, "logger.backend=tensorboard"])
    assert summary["finished"] and summary["updates"] == expected_updates(150)
    (events,) = (tmp_path / "run" / "logs").rglob("events.out.tfevents.*")
    acc = EventAccumulator(str(events.parent), size_guidance={"scalars": 0})
    acc.Reload()
    logged = {tag: {e.step: e.value for e in acc.Scalars(tag)} for tag in acc.Tags()["scalars"]}  # last per step
    rows = [json.loads(line) for line in (tmp_path / "run" / "evaluations.jsonl").read_text().splitlines()]
    assert [row["frames"] for row in rows] == [100, 150]
    for tag, field in (("eval_return", "return"), ("eval_episode_length", "length")):
        assert logged[tag] == {row["frames"]: pytest.approx(row[field], rel=1e-6) for row in rows}, tag
    # logged every 50 frames; updates from the batch reaching init_random_frames=100 on
    assert logged["train_updates"] == {50: 0, 100: expected_updates(100), 150: expected_updates(150)}
    assert set(logged["train_loss_actor"]) == set(logged["train_loss_qvalue"]) == {100, 150}
    run_inprocess(script, tmp_path / "csv", [*overrides, "logger.backend=csv"])
    twin = {tag: dict(values) for tag, values in read_scalars(tmp_path / "csv" / "logs").items()}
    timings = {tag for tag in logged if tag.endswith("_per_s") or "elapsed" in tag}
    assert set(twin) == set(logged) and len(logged) - len(timings) >= 15
    for tag in sorted(set(logged) - timings):
        assert logged[tag] == {step: pytest.approx(v, rel=1e-6, abs=1e-6) for step, v in twin[tag].items()}, tag


def test_figure_presets_sweep_the_paper_grid():
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        fig2 = compose("online", overrides=["experiment=fig2"], return_hydra_config=True)
        fig4c = compose("online", overrides=["experiment=fig4c_atq_vs_qmc"], return_hydra_config=True)
    params = fig2.hydra.sweeper.params
    assert params.env.split(",") == ["hopper", "halfcheetah", "ant", "walker2d", "humanoidstandup", "humanoid"]
    assert params.arm.split(",") == ["sac", "atq", "td3", "ddpg", "ppo", "rpo"] and params.seed == "0,1,2"
    assert fig4c.hydra.sweeper.params.estimator == "atq,qmc" and fig4c.env.name == "HalfCheetah-v5"
    qmc = make_cfg(["experiment=fig4c_atq_vs_qmc", "estimator=qmc"])
    assert 2**qmc.estimator.base_level == 256 and qmc.estimator.max_level == 10  # the paper's plain QMC


@pytest.mark.parametrize("backend", ["tensorboard", "wandb"])
def test_missing_logger_package_fails_before_anything_is_built(script, tmp_path, monkeypatch, backend):
    """Without the backend's package the run stops at config time with the install command
    (TorchRL's own ImportError would only come after the envs and models are built)."""
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == backend else real(name, *a))
    with pytest.raises(ConfigError) as err:
        run_inprocess(script, tmp_path / "run", TINY + ["env=inverted_pendulum", f"logger.backend={backend}"])
    assert f"logger.backend='{backend}' needs the '{backend}' package" in str(err.value)
    assert f'pip install -e ".[{backend}]"' in str(err.value)
    assert not (tmp_path / "run").exists()
