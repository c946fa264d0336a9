"""Offline dataset readers: D4RL-format HDF5 (qlearning_dataset semantics), Minari, fraction
selection, normalized scores, replay buffers and the bad-data errors. All data is made here."""

from __future__ import annotations

import h5py
import numpy as np
import pytest
import torch
from tensordict import TensorDict

from torchrl_atq.recipes.data.readers import _clean_torchrl_d4rl, load_dataset, load_minari, read_d4rl_hdf5
from torchrl_atq.recipes.data.replay import make_replay_buffer, select_fraction
from torchrl_atq.recipes.data.scores import D4RL_REF_SCORES, NoReferenceScores, normalized_score, reference_scores
from torchrl_atq.recipes.data.transitions import DatasetError, OfflineDataset
from torchrl_atq.recipes.data.writers import write_d4rl_hdf5, write_minari


def d4rl_qlearning_reference(dataset, terminate_on_end=False, max_episode_steps=1000):
    """d4rl.qlearning_dataset (d4rl/__init__.py), transcribed loop for loop."""
    n = dataset["rewards"].shape[0]
    obs_, next_obs_, action_, reward_, done_ = [], [], [], [], []
    use_timeouts = "timeouts" in dataset
    episode_step = 0
    for i in range(n - 1):
        obs = dataset["observations"][i].astype(np.float32)
        new_obs = dataset["observations"][i + 1].astype(np.float32)
        action = dataset["actions"][i].astype(np.float32)
        reward = dataset["rewards"][i].astype(np.float32)
        done_bool = bool(dataset["terminals"][i])
        if use_timeouts:
            final_timestep = dataset["timeouts"][i]
        else:
            final_timestep = episode_step == max_episode_steps - 1
        if (not terminate_on_end) and final_timestep:
            episode_step = 0
            continue
        if done_bool or final_timestep:
            episode_step = 0
        obs_.append(obs)
        next_obs_.append(new_obs)
        action_.append(action)
        reward_.append(reward)
        done_.append(done_bool)
        episode_step += 1
    return {
        "observations": np.array(obs_),
        "actions": np.array(action_),
        "next_observations": np.array(next_obs_),
        "rewards": np.array(reward_).reshape(-1),
        "terminals": np.array(done_),
    }


def random_d4rl_fields(n=400, obs_dim=5, act_dim=2, seed=0, column=False, timeouts=True):
    rng = np.random.default_rng(seed)
    fields = {
        "observations": rng.normal(size=(n, obs_dim)).astype(np.float32),
        "actions": rng.uniform(-1, 1, size=(n, act_dim)).astype(np.float32),
        "rewards": rng.normal(size=n).astype(np.float32),
        "terminals": rng.random(n) < 0.02,
    }
    if timeouts:
        tout = np.zeros(n, bool)
        tout[np.arange(37, n, 50)] = True
        fields["timeouts"] = tout & ~fields["terminals"]
    if column:
        for key in ("rewards", "terminals", "timeouts"):
            if key in fields:
                fields[key] = fields[key][:, None]
    return fields


def write_fields(path, fields, metadata=None):
    with h5py.File(path, "w") as f:
        for key, value in fields.items():
            f[key] = value
        for key, value in (metadata or {}).items():
            f[f"metadata/{key}"] = value
    return path


@pytest.mark.parametrize("column", [False, True], ids=["(N,)", "(N,1)"])
def test_hdf5_matches_d4rl_qlearning_dataset(tmp_path, column):
    fields = random_d4rl_fields(column=column)
    path = write_fields(tmp_path / "d.hdf5", fields)
    ds = read_d4rl_hdf5(path)
    ref = d4rl_qlearning_reference(
        {
            k: np.asarray(v).reshape(v.shape[0], -1).squeeze(-1) if v.ndim == 2 and v.shape[1] == 1 else v
            for k, v in fields.items()
        }
    )
    td = ds.data
    assert len(ds) == len(ref["rewards"]) > 300
    np.testing.assert_array_equal(td["observation"].numpy(), ref["observations"])
    np.testing.assert_array_equal(td["action"].numpy(), ref["actions"])
    np.testing.assert_array_equal(td["next", "observation"].numpy(), ref["next_observations"])
    np.testing.assert_array_equal(td["next", "reward"].squeeze(-1).numpy(), ref["rewards"])
    np.testing.assert_array_equal(td["next", "terminated"].squeeze(-1).numpy(), ref["terminals"])
    np.testing.assert_array_equal(td["next", "done"].numpy(), td["next", "terminated"].numpy())
    assert not td["next", "truncated"].any()
    assert td["next", "reward"].shape == (len(ds), 1) and td["next", "done"].dtype == torch.bool


def test_hdf5_episode_ids_follow_terminals_and_timeouts(tmp_path):
    fields = random_d4rl_fields()
    ds = read_d4rl_hdf5(write_fields(tmp_path / "d.hdf5", fields))
    ends = fields["terminals"] | fields["timeouts"]
    expected_episodes = int(ends[:-1].sum()) + 1
    ep = ds.data["episode"]
    assert (ep[1:] >= ep[:-1]).all()
    # every terminal row closes its episode: the next kept row has a larger id
    term_rows = torch.nonzero(ds.data["next", "terminated"].squeeze(-1)).squeeze(-1)
    term_rows = term_rows[term_rows < len(ds) - 1]
    assert (ep[term_rows + 1] == ep[term_rows] + 1).all()
    assert ds.num_episodes <= expected_episodes


@pytest.mark.parametrize("terminate_on_end", [False, True])
def test_hdf5_with_next_observations_keeps_d4rl_rows_and_rewards(tmp_path, terminate_on_end):
    """A file with next_observations (a Hopper-sized one, as in the report of 347 vs 346 rows):
    qlearning_dataset's loop stops at N - 2, so the last row is dropped here too."""
    fields = random_d4rl_fields(n=347, obs_dim=11, act_dim=3, seed=4)
    fields["terminals"][-1] = False
    fields["timeouts"][-1] = False  # the last row is an ordinary row: only the loop bound drops it
    fields["next_observations"] = np.concatenate([fields["observations"][1:], fields["observations"][:1]]) + 0.5
    ds = read_d4rl_hdf5(write_fields(tmp_path / "hopper.hdf5", fields), terminate_on_end=terminate_on_end)
    ref = d4rl_qlearning_reference(fields, terminate_on_end=terminate_on_end)
    assert len(ds) == len(ref["rewards"]) == 346 - (0 if terminate_on_end else int(fields["timeouts"].sum()))
    assert float(ds.data["next", "reward"].double().sum()) == pytest.approx(
        float(ref["rewards"].astype(np.float64).sum()), rel=0, abs=1e-9
    )
    np.testing.assert_array_equal(ds.data["next", "reward"].squeeze(-1).numpy(), ref["rewards"])
    np.testing.assert_array_equal(ds.data["observation"].numpy(), ref["observations"])
    np.testing.assert_array_equal(ds.data["action"].numpy(), ref["actions"])
    np.testing.assert_array_equal(ds.data["next", "terminated"].squeeze(-1).numpy(), ref["terminals"])
    # s' comes from the file's next_observations; d4rl's observations[i + 1] differs only where the
    # file says so (here: everywhere, by 0.5)
    kept = np.nonzero(~fields["timeouts"][:-1] | terminate_on_end)[0]
    np.testing.assert_array_equal(ds.data["next", "observation"].numpy(), fields["next_observations"][kept])
    plain = read_d4rl_hdf5(tmp_path / "hopper.hdf5", use_next_observations=False, terminate_on_end=terminate_on_end)
    np.testing.assert_array_equal(plain.data["next", "observation"].numpy(), ref["next_observations"])


def test_hdf5_single_row_has_no_transition(tmp_path):
    fields = random_d4rl_fields(n=1, timeouts=False)
    fields["next_observations"] = fields["observations"]
    with pytest.raises(DatasetError, match="no usable transition"):
        read_d4rl_hdf5(write_fields(tmp_path / "one.hdf5", fields))


def test_hdf5_without_timeouts_uses_max_episode_steps_like_d4rl(tmp_path):
    fields = random_d4rl_fields(n=300, timeouts=False)
    fields["terminals"][:] = False
    fields["terminals"][[20, 130]] = True
    path = write_fields(tmp_path / "d.hdf5", fields)
    ds = read_d4rl_hdf5(path, max_episode_steps=50)
    ref = d4rl_qlearning_reference(fields, max_episode_steps=50)
    np.testing.assert_array_equal(ds.data["next", "reward"].squeeze(-1).numpy(), ref["rewards"])
    np.testing.assert_array_equal(ds.data["observation"].numpy(), ref["observations"])
    kept = read_d4rl_hdf5(path, max_episode_steps=50, terminate_on_end=True)
    ref_kept = d4rl_qlearning_reference(fields, terminate_on_end=True, max_episode_steps=50)
    np.testing.assert_array_equal(kept.data["next", "reward"].squeeze(-1).numpy(), ref_kept["rewards"])
    assert kept.data["next", "truncated"].any()


def test_hdf5_metadata_and_reference_scores(tmp_path):
    fields = random_d4rl_fields(n=60, obs_dim=17, act_dim=6)
    path = write_fields(
        tmp_path / "walker_or_not.hdf5",
        fields,
        {"env_id": "HalfCheetah-v5", "ref_min_score": -1.0, "ref_max_score": 3.0, "policy_return": 2.5},
    )
    ds = read_d4rl_hdf5(path, expected_obs_dim=17, expected_action_dim=6)
    assert ds.metadata["env_id"] == "HalfCheetah-v5" and ds.metadata["policy_return"] == 2.5
    assert reference_scores(ds.name, metadata=ds.metadata) == (-1.0, 3.0, "metadata")
    assert reference_scores(ds.name, metadata=ds.metadata, ref_min_score=0.0, ref_max_score=10.0) == (
        0.0,
        10.0,
        "override",
    )
    assert reference_scores("hopper-medium-replay-v2") == (*D4RL_REF_SCORES["hopper"], "d4rl:hopper")
    assert reference_scores("x.hdf5", metadata={"env_id": "Walker2d-v5"})[2] == "d4rl:walker2d"
    # the first name that names a family wins; None entries (unset config keys) are skipped
    assert reference_scores(None, "data/x.hdf5", "hopper-medium-v2", "walker2d")[2] == "d4rl:hopper"
    with pytest.raises(NoReferenceScores, match="No reference scores for 'pen-human-v1'"):
        reference_scores("pen-human-v1")
    with pytest.raises(ValueError, match="max > min"):
        reference_scores("hopper", ref_min_score=2.0, ref_max_score=1.0)
    with pytest.raises(ValueError, match="both"):
        reference_scores("hopper", ref_min_score=1.0)


def test_normalized_score_values():
    lo, hi = D4RL_REF_SCORES["halfcheetah"]
    assert normalized_score(lo, lo, hi) == 0.0
    assert normalized_score(hi, lo, hi) == pytest.approx(100.0)
    # CORL's SAC-N halfcheetah-medium score 68.2 corresponds to a return of about 8187
    assert normalized_score(8187.3, lo, hi) == pytest.approx(68.2, abs=0.01)
    arr = normalized_score(np.array([lo, hi]), lo, hi)
    np.testing.assert_allclose(arr, [0.0, 100.0])
    t = normalized_score(torch.tensor([hi]), lo, hi)
    assert t.dtype == torch.float64 and float(t) == pytest.approx(100.0)


# ------------------------------------------------------------------ errors
def test_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.hdf5"):
        read_d4rl_hdf5(tmp_path / "nope.hdf5")
    with pytest.raises(FileNotFoundError, match="nope.hdf5"):
        load_dataset("hdf5", path=str(tmp_path / "nope.hdf5"))


def test_not_hdf5(tmp_path):
    bad = tmp_path / "bad.hdf5"
    bad.write_text("not an hdf5 file")
    with pytest.raises(DatasetError, match="bad.hdf5.*not a readable HDF5"):
        read_d4rl_hdf5(bad)


def _corrupt(path, start, stop):
    data = bytearray(path.read_bytes())
    assert stop <= len(data), (len(data), stop)
    data[start:stop] = b"\xab" * (stop - start)
    path.write_bytes(bytes(data))
    return path


@pytest.mark.parametrize("writer", ["h5py", "write_d4rl_hdf5"])
def test_corrupted_hdf5_is_a_dataset_error_on_every_read(tmp_path, writer):
    """Bytes 200-800 overwritten (the file's object headers): h5py raises RuntimeError('bad local
    heap signature'); every read, by any entry point, gives the DatasetError naming the file."""
    fields = random_d4rl_fields(n=300)
    path = tmp_path / "damaged.hdf5"
    if writer == "h5py":
        write_fields(path, fields, {"env_id": "Hopper-v5"})
    else:
        write_d4rl_hdf5(path, metadata={"env_id": "Hopper-v5"}, **fields)
    read_d4rl_hdf5(path)  # readable before
    _corrupt(path, 200, 800)
    for read in (
        lambda: read_d4rl_hdf5(path),
        lambda: load_dataset("hdf5", path=str(path)),
        lambda: read_d4rl_hdf5(path, terminate_on_end=True, use_next_observations=False),
    ):
        with pytest.raises(
            DatasetError,
            match=r"damaged\.hdf5: not a readable HDF5 file: could not read .*"
            r"\(RuntimeError: .*\)\. The file is damaged",
        ) as err:
            read()
        assert err.value.__cause__ is None and err.value.__suppress_context__  # no h5py traceback chained


def test_corrupted_compressed_data_names_the_field(tmp_path):
    """Damage inside a gzip chunk (past the headers) is found when the field is read; the error
    says which field."""
    fields = random_d4rl_fields(n=3000, obs_dim=40)
    path = write_d4rl_hdf5(tmp_path / "chunks.hdf5", **fields)
    with h5py.File(path) as f:
        offset = f["observations"].id.get_chunk_info(0).byte_offset
    _corrupt(path, offset + 100, offset + 400)
    for _ in range(2):
        with pytest.raises(
            DatasetError,
            match=r"chunks\.hdf5: not a readable HDF5 file: could not read field "
            r"'observations' \(OSError: ",
        ):
            read_d4rl_hdf5(path)


def test_d4rl_source_without_network_says_it_downloads(tmp_path, monkeypatch):
    """No network (name resolution and connections fail): one clear error, no 80-line URLError."""
    import socket

    def no_dns(*args, **kwargs):
        raise socket.gaierror(socket.EAI_NONAME, "Name or service not known (network disabled by the test)")

    def no_connect(self, *args, **kwargs):
        raise OSError(101, "Network is unreachable (network disabled by the test)")

    monkeypatch.setattr(socket, "getaddrinfo", no_dns)
    monkeypatch.setattr(socket.socket, "connect", no_connect)
    cache = tmp_path / "d4rl_cache"
    with pytest.raises(DatasetError) as err:
        load_dataset("d4rl", dataset_id="hopper-medium-v2", root=str(cache))
    msg = str(err.value)
    assert msg.startswith("d4rl:hopper-medium-v2: dataset.source=d4rl downloads the dataset")
    assert "download failed: URLError: " in msg and "network disabled by the test" in msg
    assert "dataset.source=hdf5 dataset.path=" in msg and "sota_scripts/make_dataset.py" in msg
    assert err.value.__cause__ is None and err.value.__suppress_context__
    assert not cache.exists() or not any(cache.rglob("*"))  # nothing half-written in the cache
    with pytest.raises(DatasetError, match=r"d4rl:hopper-meduim-v2: not a D4RL dataset id .*'hopper-medium-v2'"):
        load_dataset("d4rl", dataset_id="hopper-meduim-v2", root=str(cache))


@pytest.mark.parametrize("key", ["observations", "actions", "rewards", "terminals"])
def test_missing_key_names_file_and_field(tmp_path, key):
    fields = random_d4rl_fields(n=20)
    del fields[key]
    path = write_fields(tmp_path / "d.hdf5", fields)
    with pytest.raises(DatasetError, match=rf"d\.hdf5: missing field '{key}'"):
        read_d4rl_hdf5(path)


@pytest.mark.parametrize("key", ["actions", "rewards", "terminals", "timeouts", "next_observations"])
def test_length_mismatch_names_field(tmp_path, key):
    fields = random_d4rl_fields(n=20)
    fields["next_observations"] = fields["observations"].copy()
    fields[key] = fields[key][:-3]
    path = write_fields(tmp_path / "d.hdf5", fields)
    with pytest.raises(DatasetError, match=rf"d\.hdf5: field '{key}' has 17 rows but 'observations' has 20"):
        read_d4rl_hdf5(path)


@pytest.mark.parametrize("key", ["observations", "actions", "rewards", "next_observations"])
@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_nan_inf_names_field_and_row(tmp_path, key, bad):
    fields = random_d4rl_fields(n=20)
    fields["next_observations"] = fields["observations"].copy()
    fields[key] = fields[key].copy()
    fields[key][7] = bad
    path = write_fields(tmp_path / "d.hdf5", fields)
    with pytest.raises(DatasetError, match=rf"d\.hdf5: field '{key}' has NaN/inf values \(first at index \(7"):
        read_d4rl_hdf5(path)


def test_observation_and_action_size_must_match_env(tmp_path):
    path = write_fields(tmp_path / "d.hdf5", random_d4rl_fields(n=20, obs_dim=11, act_dim=3))
    with pytest.raises(
        DatasetError,
        match=r"d\.hdf5: field 'observations' has observation size 11 but the "
        r"environment of HalfCheetah-v5 observes 17",
    ):
        read_d4rl_hdf5(path, expected_obs_dim=17, expected_action_dim=6, env_id="HalfCheetah-v5")
    with pytest.raises(DatasetError, match="field 'actions' has action size 3 .* takes 6"):
        read_d4rl_hdf5(path, expected_obs_dim=11, expected_action_dim=6)


def test_bad_field_shape(tmp_path):
    fields = random_d4rl_fields(n=20)
    fields["rewards"] = np.zeros((20, 2), np.float32)
    with pytest.raises(DatasetError, match=r"field 'rewards' must have shape \(N,\) or \(N, 1\)"):
        read_d4rl_hdf5(write_fields(tmp_path / "d.hdf5", fields))


def test_write_d4rl_hdf5_round_trip_and_rejects_nan(tmp_path):
    f = random_d4rl_fields(n=50)
    f["next_observations"] = f["observations"] + 1
    path = write_d4rl_hdf5(tmp_path / "out.hdf5", metadata={"env_id": "Hopper-v5", "policy_return": 3.0}, **f)
    ds = read_d4rl_hdf5(path)
    keep = ~f["timeouts"]
    keep[-1] = False
    np.testing.assert_array_equal(ds.data["next", "reward"].squeeze(-1).numpy(), f["rewards"][keep])
    assert ds.metadata["env_id"] == "Hopper-v5"
    f["rewards"][3] = np.nan
    with pytest.raises(DatasetError, match="field 'rewards' has NaN/inf"):
        write_d4rl_hdf5(tmp_path / "bad.hdf5", **f)
    assert not (tmp_path / "bad.hdf5").exists()


# ------------------------------------------------------------------ fraction, buffer
def _episodic(num_episodes=20, seed=0):
    rng = np.random.default_rng(seed)
    lengths = rng.integers(3, 12, size=num_episodes)
    ep = np.repeat(np.arange(num_episodes), lengths)
    n = len(ep)
    td = TensorDict(
        {
            "observation": torch.randn(n, 3),
            "action": torch.rand(n, 2),
            "episode": torch.as_tensor(ep),
            "next": {
                "observation": torch.randn(n, 3),
                "reward": torch.as_tensor(ep, dtype=torch.float32)[:, None],
                "done": torch.zeros(n, 1, dtype=torch.bool),
                "terminated": torch.zeros(n, 1, dtype=torch.bool),
                "truncated": torch.zeros(n, 1, dtype=torch.bool),
            },
        },
        [n],
    )
    return OfflineDataset(td, "hdf5", "toy"), lengths


@pytest.mark.parametrize("fraction", [0.1, 0.3, 0.5])
def test_fraction_keeps_whole_episodes_chosen_by_seed(fraction):
    ds, lengths = _episodic(40)
    sub = select_fraction(ds, fraction, seed=3)
    chosen = torch.unique(sub.data["episode"])
    assert chosen.numel() == round(fraction * 40)
    # whole episodes: every row of each chosen episode is kept, in order
    assert len(sub) == int(lengths[chosen.numpy()].sum())
    assert torch.equal(sub.data["episode"], ds.data["episode"][torch.isin(ds.data["episode"], chosen)])
    assert torch.equal(select_fraction(ds, fraction, seed=3).data["episode"], sub.data["episode"])
    others = [torch.unique(select_fraction(ds, fraction, seed=s).data["episode"]) for s in range(4, 9)]
    assert any(not torch.equal(o, chosen) for o in others)
    assert sub.metadata["fraction_episodes"] == f"{chosen.numel()}/40"


def test_fraction_one_and_invalid():
    ds, _ = _episodic(5)
    assert select_fraction(ds, 1.0, seed=0) is ds
    assert select_fraction(ds, 0.01, seed=0).num_episodes == 1
    for bad in (0.0, -0.5, 1.5):
        with pytest.raises(ValueError, match="dataset.fraction must be in"):
            select_fraction(ds, bad)


def test_fraction_of_hdf5_file_is_whole_d4rl_episodes(tmp_path):
    fields = random_d4rl_fields(n=400)
    ds = select_fraction(load_dataset("hdf5", path=str(write_fields(tmp_path / "d.hdf5", fields))), 0.3, seed=1)
    full = read_d4rl_hdf5(tmp_path / "d.hdf5")
    for e in torch.unique(ds.data["episode"]):
        assert (ds.data["episode"] == e).sum() == (full.data["episode"] == e).sum()
    assert ds.num_episodes == round(0.3 * full.num_episodes)


def test_replay_buffer_holds_every_transition():
    ds, _ = _episodic(10)
    rb = make_replay_buffer(ds, batch_size=7)
    assert len(rb) == len(ds)
    stored = rb[: len(rb)]
    assert torch.equal(stored["next", "reward"], ds.data["next", "reward"])
    assert torch.equal(stored["observation"], ds.data["observation"])
    batch = rb.sample()
    assert batch.batch_size == torch.Size([7]) and ("next", "terminated") in batch.keys(True)


def test_torchrl_d4rl_layout_drops_zeroed_timeout_rows():
    # what D4RLExperienceReplay returns: zero next observations wherever done (timeouts included)
    n = 8
    term = torch.tensor([0, 0, 1, 0, 0, 0, 0, 0], dtype=torch.bool)[:, None]
    trunc = torch.tensor([0, 0, 0, 0, 1, 0, 0, 0], dtype=torch.bool)[:, None]
    next_obs = torch.arange(1, n + 1, dtype=torch.float32)[:, None].repeat(1, 2)
    next_obs[(term | trunc).squeeze(-1)] = 0.0
    td = TensorDict(
        {
            "observation": torch.arange(n, dtype=torch.float32)[:, None].repeat(1, 2),
            "action": torch.zeros(n, 1),
            "next": {
                "observation": next_obs,
                "reward": torch.arange(n, dtype=torch.float32)[:, None],
                "terminated": term,
                "truncated": trunc,
                "done": term | trunc,
            },
        },
        [n],
    )
    out = _clean_torchrl_d4rl(td, "d4rl:test")
    assert out["next", "reward"].squeeze(-1).tolist() == [0, 1, 2, 3, 5, 6, 7]
    assert out["episode"].tolist() == [0, 0, 0, 1, 2, 2, 2]
    assert not out["next", "truncated"].any()
    assert out["next", "terminated"].squeeze(-1).tolist() == [False, False, True, False, False, False, False]


# ------------------------------------------------------------------ minari
def _minari_episodes(seed=0, obs_dim=17, act_dim=6):
    rng = np.random.default_rng(seed)
    episodes = []
    for i, t in enumerate((9, 14, 6, 11)):
        term = np.zeros(t, bool)
        trunc = np.zeros(t, bool)
        if i % 2 == 0:
            term[-1] = True
        else:
            trunc[-1] = True
        episodes.append(
            {
                "observations": rng.normal(size=(t + 1, obs_dim)),
                "actions": rng.uniform(-1, 1, (t, act_dim)),
                "rewards": rng.normal(size=t),
                "terminations": term,
                "truncations": trunc,
            }
        )
    return episodes


def test_minari_round_trip_rewards_and_terminations_equal_source(tmp_path, monkeypatch):
    minari = pytest.importorskip("minari")
    import gymnasium as gym

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "store"))
    episodes = _minari_episodes()
    obs_space = gym.spaces.Box(-np.inf, np.inf, (17,), np.float64)
    act_space = gym.spaces.Box(-1.0, 1.0, (6,), np.float32)
    write_minari(
        "test/cheetah/tiny-v0",
        episodes,
        observation_space=obs_space,
        action_space=act_space,
        ref_min_score=-280.0,
        ref_max_score=12135.0,
    )
    ds = load_minari("test/cheetah/tiny-v0", expected_obs_dim=17, expected_action_dim=6)
    td = ds.data
    # equal to what was written ...
    np.testing.assert_allclose(
        td["next", "reward"].squeeze(-1).numpy(), np.concatenate([e["rewards"] for e in episodes]), rtol=1e-6
    )
    np.testing.assert_array_equal(
        td["next", "terminated"].squeeze(-1).numpy(), np.concatenate([e["terminations"] for e in episodes])
    )
    np.testing.assert_array_equal(
        td["next", "truncated"].squeeze(-1).numpy(), np.concatenate([e["truncations"] for e in episodes])
    )
    np.testing.assert_allclose(
        td["next", "observation"].numpy(), np.concatenate([e["observations"][1:] for e in episodes]), rtol=1e-6
    )
    # ... and to what minari itself reads back from its store
    source = minari.load_dataset("test/cheetah/tiny-v0")
    src_eps = list(source.iterate_episodes())
    np.testing.assert_array_equal(
        td["next", "reward"].squeeze(-1).numpy(), np.concatenate([e.rewards for e in src_eps]).astype(np.float32)
    )
    np.testing.assert_array_equal(
        td["next", "terminated"].squeeze(-1).numpy(), np.concatenate([e.terminations for e in src_eps])
    )
    np.testing.assert_array_equal(
        td["observation"].numpy(), np.concatenate([e.observations[:-1] for e in src_eps]).astype(np.float32)
    )
    assert float(td["next", "reward"].abs().sum()) > 0  # not MinariExperienceReplay's all-zero data
    assert ds.num_episodes == 4 and td["episode"].tolist()[:10] == [0] * 9 + [1]
    assert reference_scores(ds.name, metadata=ds.metadata) == (-280.0, 12135.0, "metadata")
    # the same dataset through an explicit store root, and the dispatcher with a fraction
    monkeypatch.delenv("MINARI_DATASETS_PATH")
    again = select_fraction(
        load_dataset("minari", dataset_id="test/cheetah/tiny-v0", root=str(tmp_path / "store")), 0.5, seed=0
    )
    assert again.num_episodes == 2
    with pytest.raises(DatasetError, match="observation size 17 but the environment observes 11"):
        load_minari("test/cheetah/tiny-v0", root=str(tmp_path / "store"), expected_obs_dim=11)


def test_minari_damaged_file_is_a_dataset_error(tmp_path):
    pytest.importorskip("minari")
    import gymnasium as gym

    root = tmp_path / "store"
    write_minari(
        "test/cheetah/damaged-v0",
        _minari_episodes(obs_dim=3, act_dim=2),
        root=root,
        observation_space=gym.spaces.Box(-np.inf, np.inf, (3,)),
        action_space=gym.spaces.Box(-1, 1, (2,)),
    )
    assert len(load_minari("test/cheetah/damaged-v0", root=str(root))) == 40
    _corrupt(root / "test/cheetah/damaged-v0/data/main_data.hdf5", 200, 800)
    for _ in range(2):
        with pytest.raises(
            DatasetError,
            match=r"damaged-v0/data: Minari cannot read this dataset: could not read "
            r"its episodes \(KeyError: .*\)\. Make the dataset again",
        ):
            load_minari("test/cheetah/damaged-v0", root=str(root))


def test_minari_missing_dataset(tmp_path, monkeypatch):
    pytest.importorskip("minari")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    with pytest.raises(FileNotFoundError, match="not in the local Minari store"):
        load_minari("nothing/here-v0")
    with pytest.raises(FileNotFoundError, match="not found under"):
        load_minari("nothing/here-v0", root=str(tmp_path))


def test_dispatcher_errors():
    with pytest.raises(ValueError, match="Unknown dataset.source 'csv'"):
        load_dataset("csv", path="x")
    with pytest.raises(ValueError, match="needs dataset.path"):
        load_dataset("hdf5")
    with pytest.raises(ValueError, match="needs dataset.dataset_id"):
        load_dataset("minari")
