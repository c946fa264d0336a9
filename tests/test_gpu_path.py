"""The GPU path, checked on a CPU: portable sampler streams, memmap replay and the collector's env
on the host for an accelerator run, CUDA-graph updates that keep their counters, and no host sync or
host-made tensor in the project's own part of an update. The ``*cuda*`` tests run a short real
recipe run on a GPU and are skipped where there is none (``benchmarks/gpu_check.sh`` runs them)."""

from __future__ import annotations

import collections
import traceback
import weakref
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf
from tensordict import TensorDict
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils._pytree import tree_flatten
from torchrl.data import Bounded

from torchrl_atq.recipes.factories import collector_devices, make_online_replay_buffer, make_update_step
from torchrl_atq.recipes.training.models import make_atq_loss, make_sac_models, make_seeded_sampler
from torchrl_atq.recipes.training.update import SACUpdate
from torchrl_atq.sampler import SobolNormalSampler

ROOT = Path(__file__).resolve().parents[1]
PROJECT = str(ROOT / "torchrl_atq")
aten = torch.ops.aten
SPEC = Bounded(-torch.ones(2), torch.ones(2), (2,))


def _batch(n=8, seed=0):
    g = torch.Generator().manual_seed(seed)
    return TensorDict(
        {
            "observation": torch.randn(n, 3, generator=g),
            "action": torch.rand(n, 2, generator=g) * 2 - 1,
            ("next", "observation"): torch.randn(n, 3, generator=g),
            ("next", "reward"): torch.randn(n, 1, generator=g),
            ("next", "done"): torch.zeros(n, 1, dtype=torch.bool),
            ("next", "terminated"): torch.zeros(n, 1, dtype=torch.bool),
        },
        [n],
    )


# ------------------------------------------------------------------------------ portable streams
def test_the_recipes_sampler_stream_is_a_cpu_generator_whatever_the_run_device():
    """A GPU run's sampler draws on a CPU generator: its saved state is the CPU format, which loads
    on any device, and a seed gives the same points on every device."""
    sampler = make_seeded_sampler(max_level=4, base_level=2, seed=3, device="cuda")  # builds without a GPU
    assert sampler.generator.device.type == "cpu"
    state = sampler.get_extra_state()["generator_state"]
    assert state.numel() == torch.Generator().get_state().numel()
    # the same stream as a sampler built for the CPU: the same points
    cpu = make_seeded_sampler(max_level=4, base_level=2, seed=3, device="cpu")
    cpu.dim = sampler.dim = 2
    for _ in range(3):
        a, wa = sampler.sample()
        b, wb = cpu.sample()
        assert torch.equal(a, b) and torch.equal(wa, wb)


def test_a_saved_stream_restores_the_same_points(tmp_path):
    """The sampler's stream round-trips through ``torch.save`` / ``torch.load`` (as a checkpoint holds
    it): a sampler of another seed continues with the saved one's points."""
    s = SobolNormalSampler(2, max_level=4, base_level=2, generator=torch.Generator().manual_seed(0))
    s.sample()
    path = tmp_path / "sampler.pt"
    torch.save(s.state_dict(), path)
    expected = s.sample()[0]
    fresh = SobolNormalSampler(2, max_level=4, base_level=2, generator=torch.Generator().manual_seed(99))
    fresh.load_state_dict(torch.load(path, weights_only=True))
    assert torch.equal(fresh.sample()[0], expected)


def test_a_cuda_generators_state_is_refused_by_a_cpu_stream_with_what_to_do():
    """A CUDA generator saves 16 bytes (Philox seed and offset): loading them into a CPU stream says
    which kinds they are, instead of torch's bare RuntimeError."""
    s = SobolNormalSampler(2, max_level=4, base_level=2, generator=torch.Generator().manual_seed(0))
    state = s.get_extra_state()
    seed_and_offset = torch.tensor([7, 0], dtype=torch.int64)
    state["generator_state"] = seed_and_offset.view(torch.uint8)  # what a CUDA generator's get_state() returns
    with pytest.raises(ValueError, match=r"CUDA \(Philox\) generator's state \(16 bytes\).*CPU \(Mersenne Twister\)"):
        s.set_extra_state(state)


# ------------------------------------------------------------------------------ memmap and collector
def _online_cfg(storage="memmap", tmp_path=None):
    return OmegaConf.create(
        {
            "replay_buffer": {"size": 100, "storage": storage, "scratch_dir": str(tmp_path) if tmp_path else None},
            "optim": {"batch_size": 4},
        }
    )


@pytest.mark.parametrize("device", ["cuda", "cuda:1", "mps"])
def test_memmap_replay_stays_on_the_host_for_an_accelerator_run(tmp_path, device):
    """TorchRL's memmap storage lives on the CPU only: with a GPU run device the storage is on the
    CPU, its batches are pinned, and the loop moves each to the device without blocking."""
    rb = make_online_replay_buffer(_online_cfg("memmap", tmp_path), device=device)
    assert rb.storage.device == torch.device("cpu")
    assert rb._pin_memory is (torch.device(device).type == "cuda")
    tensor_rb = make_online_replay_buffer(_online_cfg("tensor"), device="cpu")
    assert tensor_rb.storage.device == torch.device("cpu") and not tensor_rb._pin_memory


def test_memmap_replay_on_the_cpu_round_trips(tmp_path):
    rb = make_online_replay_buffer(_online_cfg("memmap", tmp_path), device="cpu")
    rb.extend(_batch(10))
    assert len(rb) == 10 and rb.sample()["observation"].shape == (4, 3)


def test_two_memmap_buffers_in_one_scratch_dir_do_not_collide(tmp_path):
    """TorchRL names memmap files by entry: a second buffer in the same ``scratch_dir`` (a relaunched
    run loading its checkpoint, a sweep sharing the setting) found the first one's files and
    refused to start ("The file .../observation.memmap already exists")."""
    first = make_online_replay_buffer(_online_cfg("memmap", tmp_path), device="cpu")
    second = make_online_replay_buffer(_online_cfg("memmap", tmp_path), device="cpu")
    first.extend(_batch(6))
    second.extend(_batch(4))
    assert len(first) == 6 and len(second) == 4
    assert len(list(tmp_path.glob("replay-*"))) == 2


def test_the_scratch_dirs_of_ended_processes_are_removed_and_live_ones_kept(tmp_path, capsys):
    import subprocess
    import sys

    code = (
        "import sys; from omegaconf import OmegaConf; from torchrl_atq.recipes.factories import own_scratch_dir;"
        "d = own_scratch_dir(sys.argv[1]); open(d + '/observation.memmap', 'wb').write(b'0' * 4096);"
        "import os; os._exit(0)"  # ends without its exit handlers, as a killed process does
    )
    subprocess.run([sys.executable, "-c", code, str(tmp_path)], check=True)
    (dead,) = tmp_path.glob("replay-*")
    live = make_online_replay_buffer(_online_cfg("memmap", tmp_path), device="cpu")
    live.extend(_batch(2))
    assert not dead.exists()
    assert f"Removed {dead}" in capsys.readouterr().out
    make_online_replay_buffer(_online_cfg("memmap", tmp_path), device="cpu")
    assert len(list(tmp_path.glob("replay-*"))) == 2  # the live one kept beside the new one


@pytest.mark.parametrize(
    ("device", "storage", "expected"),
    [
        ("cpu", "tensor", {"device": "cpu", "storing_device": "cpu"}),
        ("cuda", "tensor", {"env_device": "cpu", "policy_device": "cuda", "storing_device": "cuda"}),
        ("cuda", "memmap", {"env_device": "cpu", "policy_device": "cuda", "storing_device": "cpu"}),
    ],
)
def test_the_collectors_env_runs_on_the_host_when_the_policy_is_on_an_accelerator(device, storage, expected):
    """TorchRL's convention: the env on the CPU, the policy on the GPU, the batch stored where the
    replay buffer keeps it (not the env on the GPU and two copies a frame)."""
    got = collector_devices(device, storage)
    assert {k: str(v) for k, v in got.items()} == expected


# ------------------------------------------------------------------------------ CUDA graphs
def test_capturable_adam_when_the_update_is_captured():
    """torch's Adam refuses a graph capture of ``step()`` unless built ``capturable``."""
    actor, q = make_sac_models(3, SPEC, num_cells=8)
    loss = make_atq_loss(actor, q, estimator="sac", max_level=2, seed=0)
    assert SACUpdate(loss, capturable=True).optimizer.defaults["capturable"] is True
    assert SACUpdate(loss).optimizer.defaults["capturable"] is False


def _twin_losses(estimator):
    """Two losses with equal parameters and samplers that share nothing (TorchRL's losses share the
    actor's parameters with the module they were built from)."""
    losses = []
    for _ in range(2):
        torch.manual_seed(0)
        actor, q = make_sac_models(3, SPEC, num_cells=8)
        losses.append(make_atq_loss(actor, q, estimator=estimator, max_level=3, base_level=2, seed=0))
    losses[1].load_state_dict(losses[0].state_dict())
    return losses


class _PassThroughGraph:
    """Stands for :class:`tensordict.nn.CudaGraphModule` without CUDA (which runs every call eagerly
    and, once built, takes tensordicts out of torch's pytree for the whole process)."""

    def __init__(self, module, in_keys=None, out_keys=None, warmup=2):
        self.module, self.counter, self._warmup = module, 0, warmup

    def __call__(self, batch):
        return self.module(batch)


class _ReplayingGraph(_PassThroughGraph):
    """Stands for a captured graph being replayed: the step's Python does not run, the captured
    output comes back."""

    def __init__(self, module, in_keys=None, out_keys=None, warmup=2):
        super().__init__(module, warmup=warmup)
        self.counter = warmup
        self.out = None

    def __call__(self, batch):
        if self.out is None:  # the capture, which runs the step once
            self.out = self.module(batch)
        return self.out


@pytest.mark.parametrize("estimator", ["sac", "qmc"])
def test_a_captured_update_computes_the_eager_update(monkeypatch, estimator):
    """Around the graph, the wrapper draws the one-level point set into the static tensors the
    captured actor term reads: the same points and losses as the eager update, step after step."""
    monkeypatch.setattr("tensordict.nn.CudaGraphModule", _PassThroughGraph)
    loss, eager_loss = _twin_losses(estimator)
    graphed = make_update_step(OmegaConf.create({"compile": {"cudagraphs": True}}), SACUpdate(loss, lr=1e-3))
    eager = SACUpdate(eager_loss, lr=1e-3)
    for step in range(4):
        torch.manual_seed(step)
        out_g = graphed(_batch(seed=step))
        torch.manual_seed(step)
        out_e = eager(_batch(seed=step))
        for key in ("loss_actor", "loss_qvalue", "loss_alpha"):
            assert torch.equal(out_g[key], out_e[key]), (step, key)
    assert graphed.update.num_updates == eager.num_updates == 4
    assert loss.sampler.num_draws == eager_loss.sampler.num_draws == 4
    assert loss.sampler.total_evaluated == eager_loss.sampler.total_evaluated


@pytest.mark.parametrize("estimator", ["sac", "qmc"])
def test_a_replayed_update_keeps_its_counters_and_draws_fresh_points(monkeypatch, estimator):
    """Under replay the wrapper advances what the skipped Python would have: ``num_updates``, the
    sampler's draw statistics, and a fresh point set in the static tensors every update."""
    monkeypatch.setattr("tensordict.nn.CudaGraphModule", _ReplayingGraph)
    loss, _ = _twin_losses(estimator)
    graphed = make_update_step(OmegaConf.create({"compile": {"cudagraphs": True}}), SACUpdate(loss, lr=1e-3))
    seen = []
    for step in range(3):
        graphed(_batch(seed=step))
        if estimator == "qmc":
            seen.append(loss.external_points[0].clone())
    assert graphed.update.num_updates == 3
    # the capture's own draw (sac: recorded by the actor term while captured) plus one per replay
    assert loss.sampler.num_draws == 3 + (estimator == "sac")
    if estimator == "qmc":
        assert loss.sampler.total_evaluated == 3 * 2**2
        assert not torch.equal(seen[0], seen[1]) and not torch.equal(seen[1], seen[2])
        assert seen[0].shape == seen[2].shape == (4, 2)


def test_a_captured_update_refuses_what_a_graph_cannot_replay(monkeypatch):
    monkeypatch.setattr("tensordict.nn.CudaGraphModule", _PassThroughGraph)
    actor, q = make_sac_models(3, SPEC, num_cells=8)
    cfg = OmegaConf.create({"compile": {"cudagraphs": True}})
    atq = make_atq_loss(actor, q, estimator="atq", max_level=3, base_level=1, seed=0)
    with pytest.raises(ValueError, match="estimator 'atq'.*point count changes"):
        make_update_step(cfg, SACUpdate(atq))


# ------------------------------------------------------------------------------ host syncs
class _DeviceSyncCounter(TorchDispatchMode):
    """Counts, per caller, what would stall or copy on an accelerator in one update run on the CPU.

    Tensors derived from the run's own (the parameters, the buffers, the batch) stand for device
    tensors: an op with such an input marks its outputs. Counted:
      - ``sync``: ``_local_scalar_dense`` (``.item()``, ``float()``, ``bool()``) of a marked tensor:
        a device-to-host sync on a GPU;
      - ``host_tensor``: a tensor made from Python data (``torch.tensor``) during the update that
        meets a marked one: a host-to-device copy on a GPU.
    Host-side draws (the CPU generator's ``xi``) and host tensors that never meet the device are not
    counted: they cost no sync on a GPU either. Each event is charged to the innermost caller outside
    torch: ``project`` (torchrl_atq) or ``torchrl`` (TorchRL and tensordict)."""

    def __init__(self, roots):
        super().__init__()
        self.marked = {}  # id -> weakref of the tensor (tensors compare elementwise: no WeakSet)
        self.fresh = {}  # id -> (weakref, caller)
        for t in roots:
            self._mark(t)
        self.events = collections.Counter()

    def _mark(self, t):
        self.marked[id(t)] = weakref.ref(t)

    def _is_marked(self, t):
        ref = self.marked.get(id(t))
        return ref is not None and ref() is t

    def _pop_fresh(self, t):
        entry = self.fresh.get(id(t))
        if entry is None or entry[0]() is not t:
            return None
        del self.fresh[id(t)]
        return entry[1]

    def _owner(self):
        for frame in reversed(traceback.extract_stack()[:-2]):
            name = frame.filename
            if "/torch/" in name or name == __file__:
                continue
            where = "project" if name.startswith(PROJECT) else "torchrl"
            return where, f"{Path(name).name}:{frame.lineno} {frame.name}"
        return "torchrl", "?"

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        inputs = [t for t in tree_flatten((args, kwargs))[0] if isinstance(t, torch.Tensor)]
        marked = any(self._is_marked(t) for t in inputs)
        if func is aten._local_scalar_dense.default and marked:
            self.events[("sync", *self._owner())] += 1
        if marked:
            for t in inputs:
                owner = self._pop_fresh(t)
                if owner is not None:
                    self.events[("host_tensor", *owner)] += 1
        out = func(*args, **kwargs)
        outputs = [t for t in tree_flatten(out)[0] if isinstance(t, torch.Tensor)]
        if func in (aten.lift_fresh.default, aten.lift_fresh_copy.default):
            for t in outputs:
                self.fresh[id(t)] = (weakref.ref(t), self._owner())
        elif marked:
            for t in outputs:
                self._mark(t)
        return out

    def count(self, kind, where):
        return sum(v for (k, w, _), v in self.events.items() if k == kind and w == where)


def _count_one_update(estimator):
    actor, q = make_sac_models(3, SPEC, num_cells=16)
    loss = make_atq_loss(actor, q, estimator=estimator, max_level=4, base_level=1, seed=0)
    update = SACUpdate(loss, lr=1e-3, max_grad_norm=10.0)
    for seed in range(12):  # the optimizer's state and the weights of every (b, xi) cached
        update(_batch(seed=seed))
    batch = _batch(seed=100)
    roots = [*loss.parameters(), *loss.buffers(), *batch.values(True, True)]
    modules = [*loss.modules(), *loss.actor_network.modules(), *loss.qvalue_network.modules()]
    for module in modules:  # tensors a module holds outside its state (the actor's action bounds)
        for value in vars(module).values():
            if isinstance(value, dict):
                roots += [v for v in value.values() if isinstance(v, torch.Tensor)]
    roots += [t for state in update.optimizer.state.values() for k, t in state.items() if k != "step"]
    counter = _DeviceSyncCounter(roots)
    with counter:
        update(batch)
    return counter


@pytest.mark.parametrize("estimator", ["atq", "qmc", "sac"])
def test_one_update_makes_no_host_sync_or_host_copy_of_its_own(estimator):
    counter = _count_one_update(estimator)
    own = {k: v for k, v in counter.events.items() if k[1] == "project"}
    assert own == {}, own
    # the counter sees syncs where they are: TorchRL's TanhNormal checks its bounds with .item()
    assert counter.count("sync", "torchrl") > 0, counter.events


def test_the_sync_counter_catches_a_sync_and_a_host_copy_in_the_projects_code(monkeypatch):
    """The counter is not blind: a ``float()`` of the loss and a ``torch.tensor`` scalar in the
    actor term's statistics (what the code had before) are charged to the project."""
    from torchrl_atq.actor_term import SharedPointActorTerm as cls

    original = cls._draw_stats

    def host_made_stats(self, record_sac_draw=False, device=None):
        stats = original(self, record_sac_draw, device)
        if device is None:
            return stats
        return {k: torch.tensor(float(v), device=device) + self.log_alpha.detach() * 0 for k, v in stats.items()}

    monkeypatch.setattr(cls, "_draw_stats", host_made_stats)
    counter = _count_one_update("atq")
    assert counter.count("host_tensor", "project") == 3, counter.events
    assert counter.count("sync", "project") == 0

    def syncing_stats(self, record_sac_draw=False, device=None):
        stats = original(self, record_sac_draw, device)
        float(self.log_alpha.detach())  # a host sync
        return stats

    monkeypatch.setattr(cls, "_draw_stats", syncing_stats)
    assert _count_one_update("atq").count("sync", "project") == 1


# ------------------------------------------------------------------------------ real runs on a GPU
needs_cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")


@needs_cuda
@pytest.mark.slow
@pytest.mark.parametrize("storage", ["tensor", "memmap"])
def test_online_recipe_runs_on_cuda(tmp_path, storage):
    import subprocess
    import sys

    cmd = [
        sys.executable,
        str(ROOT / "sota_scripts" / "atq_sac_online.py"),
        "env=pendulum",
        "estimator=atq",
        "device=cuda",
        f"replay_buffer.storage={storage}",
        "collector.total_frames=400",
        "collector.init_random_frames=100",
        "collector.frames_per_batch=100",
        "eval.interval_frames=200",
        "eval.episodes=1",
        "progress_bar=false",
        f"hydra.run.dir={tmp_path / 'run'}",
    ]
    subprocess.run(cmd, check=True, cwd=ROOT)
    from torchrl_atq.recipes.trained_models import load_actor

    actor, _ = load_actor(tmp_path / "run")  # a GPU checkpoint loads on the CPU
    assert next(actor.parameters()).device.type == "cpu"


@needs_cuda
@pytest.mark.slow
def test_offline_recipe_runs_on_cuda(tmp_path):
    import subprocess
    import sys

    from torchrl_atq.recipes.trained_models import load_actor

    data = tmp_path / "hc-random.hdf5"
    make = [sys.executable, str(ROOT / "sota_scripts" / "make_dataset.py"), "random", "--env", "HalfCheetah-v5"]
    subprocess.run([*make, "--steps", "1200", "--out", str(data), "--seed", "1", "--num-envs", "1"], check=True)
    run_dir = tmp_path / "offline"
    cmd = [
        sys.executable,
        str(ROOT / "sota_scripts" / "atq_sac_offline.py"),
        "dataset=local_halfcheetah_medium",
        f"dataset.path={data}",
        "device=cuda",
        "optim.num_updates=200",
        "eval.interval_updates=100",
        "eval.episodes=1",
        "eval.final_episodes=1",
        "eval.max_steps=50",
        "checkpoint.interval_updates=100",
        "progress_bar=false",
        f"hydra.run.dir={run_dir}",
    ]
    subprocess.run(cmd, check=True, cwd=ROOT)
    actor, _ = load_actor(run_dir)  # a GPU checkpoint loads on the CPU
    assert next(actor.parameters()).device.type == "cpu"


def test_the_gpu_wheel_set_is_what_the_recipes_need_without_torch():
    """benchmarks/gpu_wheels.py pins what the GPU image lacks: the recipes' packages and their
    requirements at the versions installed here, never torch or what torch brings."""
    import importlib.util
    from importlib import metadata

    spec = importlib.util.spec_from_file_location("gpu_wheels", ROOT / "benchmarks" / "gpu_wheels.py")
    gpu_wheels = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gpu_wheels)
    pins = gpu_wheels.closure(["torchrl", "hydra-core"])
    assert pins["torchrl"] == metadata.version("torchrl") and pins["tensordict"] == metadata.version("tensordict")
    assert {"omegaconf", "pyvers", "cloudpickle"} <= set(pins)  # requirements of requirements
    assert "torch" not in pins and not any(name.startswith("nvidia-") for name in pins)
