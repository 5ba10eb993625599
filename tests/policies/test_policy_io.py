"""Save/load round trips, missing statistics, and every bad input raising a clear error."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from policy_helpers import obs_of, tiny_config

from unisteer.policies import (
    FlowMatchingPolicy,
    FlowMatchingPolicyConfig,
    NormalizerNotFittedError,
    presets,
    train_policy,
)
from unisteer.policies.synthetic import make_synthetic_chunks, synthetic_chunk_mean

# --- save / load -----------------------------------------------------------------------------


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_save_load_decodes_bit_identically(config, data, tmp_path, dtype):
    policy = FlowMatchingPolicy(config, seed=0)
    train_policy(policy, data.states, data.actions, steps=20, progress=False)
    policy = policy.to(dtype)
    policy.save(tmp_path / "ckpt")
    assert {p.name for p in (tmp_path / "ckpt").iterdir()} == {"model.safetensors", "config.json"}
    loaded = FlowMatchingPolicy.load(tmp_path / "ckpt")
    assert loaded.config == policy.config and loaded.dtype == dtype
    obs = {"state": torch.as_tensor(data.states[:16], dtype=dtype)}
    z = torch.randn(16, config.horizon, config.action_dim, dtype=dtype)
    assert torch.equal(loaded.sample(obs, noise=z), policy.sample(obs, noise=z))
    d0, d1 = policy.decoder(), loaded.decoder()
    assert torch.equal(d0.decode(z, d0.encode(obs)), d1.decode(z, d1.encode(obs)))
    for name in ("mean", "std", "fitted", "clamped"):
        assert torch.equal(getattr(loaded.action_normalizer, name), getattr(policy.action_normalizer, name))


def test_image_policy_save_load(tmp_path, data):
    config = tiny_config(use_images=True, state_dim=7)
    policy = FlowMatchingPolicy(config, seed=1)
    states = torch.randn(4, 7)
    policy.fit_normalizers(states, torch.as_tensor(data.actions[:4]))
    obs = {
        "state": states,
        **{k: torch.randint(0, 256, (4, 48, 48, 3), dtype=torch.uint8) for k in ("side", "wrist")},
    }
    policy.save(tmp_path)
    z = torch.randn(4, 16, 7)
    assert torch.equal(FlowMatchingPolicy.load(tmp_path).sample(obs, noise=z), policy.sample(obs, noise=z))


def test_load_errors(config, fitted_policy, tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        FlowMatchingPolicy.load(tmp_path / "nope")
    with pytest.raises(FileNotFoundError, match="model.safetensors"):
        FlowMatchingPolicy.load(tmp_path)
    fitted_policy.save(tmp_path)
    cfg_path, weights = tmp_path / "config.json", tmp_path / "model.safetensors"
    good_cfg, good_weights = cfg_path.read_text(), weights.read_bytes()

    cfg_path.write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        FlowMatchingPolicy.load(tmp_path)

    doc = json.loads(good_cfg)
    doc["config"]["velocity_hidden"] = [32, 32]  # config no longer matches the stored weights
    cfg_path.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="does not match"):
        FlowMatchingPolicy.load(tmp_path)

    doc = json.loads(good_cfg)
    doc["config"]["bogus_field"] = 1
    cfg_path.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="does not match|unknown"):
        FlowMatchingPolicy.load(tmp_path)

    cfg_path.write_text(good_cfg)
    weights.write_bytes(b"garbage" * 10)
    with pytest.raises(ValueError, match="safetensors"):
        FlowMatchingPolicy.load(tmp_path)
    weights.write_bytes(good_weights[: len(good_weights) // 2])
    with pytest.raises(ValueError, match="safetensors"):
        FlowMatchingPolicy.load(tmp_path)

    weights.write_bytes(good_weights)
    assert FlowMatchingPolicy.load(tmp_path).config == config


def test_weights_from_another_config_are_rejected(fitted_policy, tmp_path):
    """Swap in weights written by a differently sized policy (with a consistent metadata blob)."""
    other = FlowMatchingPolicy(tiny_config(velocity_hidden=(32,)))
    other.save(tmp_path / "other")
    fitted_policy.save(tmp_path / "mine")
    (tmp_path / "mine" / "config.json").write_text((tmp_path / "other" / "config.json").read_text())
    with pytest.raises(ValueError, match="does not match"):
        FlowMatchingPolicy.load(tmp_path / "mine")


# --- missing normaliser statistics -----------------------------------------------------------


def test_missing_statistics_raise_everywhere(config, data, tmp_path):
    policy = FlowMatchingPolicy(config)
    obs = obs_of(data, 2)
    a = torch.as_tensor(data.actions[:2])
    for call in (
        lambda: policy.normalize_actions(a),
        lambda: policy.unnormalize_actions(a),
        lambda: policy.normalize_state(obs["state"]),
        lambda: policy.encode(obs),
        lambda: policy.sample(obs),
        lambda: policy.loss(obs, a),
    ):
        with pytest.raises(NormalizerNotFittedError, match="no statistics"):
            call()
    policy.save(tmp_path)  # an unfitted checkpoint stays unfitted: no silent identity after load
    with pytest.raises(NormalizerNotFittedError):
        FlowMatchingPolicy.load(tmp_path).sample(obs)


def test_state_only_fit_is_not_enough(config, data):
    policy = FlowMatchingPolicy(config)
    policy.state_normalizer.fit(torch.as_tensor(data.states))
    with pytest.raises(NormalizerNotFittedError, match="action"):
        policy.sample(obs_of(data, 2))


def test_constant_dimension_is_clamped_and_counted(config, data):
    actions = data.actions.copy()
    actions[..., 2] = 0.25
    info = FlowMatchingPolicy(config).fit_normalizers(torch.as_tensor(data.states), torch.as_tensor(actions))
    assert info == {"state_clamped_dims": 0, "action_clamped_dims": 1}


# --- bad inputs ------------------------------------------------------------------------------


def test_bad_observations_raise(fitted_policy, data, config):
    good = torch.as_tensor(data.states[:3])
    bad_obs = [
        {},
        {"state": good[:, :-1]},
        {"state": good[0]},
        {"state": good.clone().index_fill_(1, torch.tensor([0]), float("nan"))},
        {"state": good.clone().index_fill_(1, torch.tensor([0]), float("inf"))},
        {"state": good.numpy().tolist()},
    ]
    for obs in bad_obs:
        with pytest.raises(ValueError):
            fitted_policy.sample(obs)
    with pytest.raises(ValueError, match="noise"):
        fitted_policy.sample({"state": good}, noise=torch.randn(2, config.horizon, config.action_dim))
    with pytest.raises(ValueError, match="NaN"):
        fitted_policy.sample(
            {"state": good}, noise=torch.full((3, config.horizon, config.action_dim), np.nan)
        )


def test_bad_velocity_inputs_raise(fitted_policy, data, config):
    cond = fitted_policy.encode(obs_of(data, 2))
    x = torch.randn(2, config.horizon, config.action_dim)
    with pytest.raises(ValueError):
        fitted_policy.velocity(x[:, :-1], torch.zeros(2), cond)
    with pytest.raises(ValueError):
        fitted_policy.velocity(x, torch.zeros(3), cond)
    with pytest.raises(ValueError):
        fitted_policy.velocity(x, torch.zeros(2), cond[:1])


def test_bad_images_raise(data):
    policy = FlowMatchingPolicy(tiny_config(use_images=True, state_dim=7))
    states = torch.randn(2, 7)
    policy.fit_normalizers(states, torch.as_tensor(data.actions[:2]))
    ok = torch.zeros(2, 48, 48, 3, dtype=torch.uint8)
    for obs in (
        {"state": states, "side": ok},  # wrist missing
        {"state": states, "side": ok, "wrist": ok.float()},  # not uint8
        {"state": states, "side": ok, "wrist": ok[:, :40]},  # wrong size
        {"state": states, "side": ok, "wrist": ok[:1]},  # batch mismatch
    ):
        with pytest.raises(ValueError):
            policy.encode(obs)


def test_bad_training_data_raise(config, data, fitted_policy):
    policy = FlowMatchingPolicy(config)
    s, a = data.states, data.actions
    nan_a = a.copy()
    nan_a[3, 4, 1] = np.nan
    for states, actions, kw in (
        (s[:, :-1], a, {}),
        (s, a[:, :-1], {}),
        (s, a[..., :-1], {}),
        (s[:-1], a, {}),
        (s, nan_a, {}),
        (s[:0], a[:0], {}),
        (s, a, {"images": {"side": np.zeros((len(s), 48, 48, 3), np.uint8)}}),
        (s, a, {"steps": 0}),
        (s, a, {"batch_size": 0}),
        (s, a, {"lr": -1.0}),
    ):
        with pytest.raises(ValueError):
            train_policy(policy, states, actions, progress=False, **{"steps": 1, **kw})
    with pytest.raises(ValueError):
        fitted_policy.loss(obs_of(data, 3), torch.as_tensor(a[:2]))


# --- config and presets ----------------------------------------------------------------------


def test_config_json_round_trip():
    for config in (FlowMatchingPolicyConfig(), presets.get("cpu", state_dim=9), tiny_config(use_images=True)):
        again = FlowMatchingPolicyConfig.from_json(config.to_json())
        assert again == config and isinstance(again.velocity_hidden, tuple)


@pytest.mark.parametrize(
    "bad",
    [
        {"horizon": 0},
        {"action_dim": -1},
        {"num_steps": 0},
        {"state_dim": 2.5},
        {"time_embed_dim": 15},
        {"activation": "relu"},
        {"velocity_hidden": ()},
        {"time_beta_alpha": 0.0},
        {"time_scale": 1.5},
        {"lr": 0.0},
        {"use_images": True, "image_size": 8},
        {"use_images": True, "camera_names": ("side", "side")},
        {"use_images": True, "cnn_strides": (2, 2)},
    ],
)
def test_config_validation(bad):
    with pytest.raises(ValueError):
        FlowMatchingPolicyConfig(**bad)


def test_config_from_dict_rejects_unknown_keys():
    with pytest.raises(ValueError, match="unknown"):
        FlowMatchingPolicyConfig.from_dict({"horizon": 16, "hidden": 3})


def test_presets():
    assert set(presets.PRESETS) == {"cpu", "default", "generalist"}
    assert presets.get("cpu").velocity_hidden == (256, 256, 256)
    assert presets.get("default", horizon=8).horizon == 8
    with pytest.raises(ValueError, match="unknown policy preset"):
        presets.get("paper")


# --- synthetic data --------------------------------------------------------------------------


def test_synthetic_chunks_have_structure():
    d = make_synthetic_chunks(300, state_dim=5, horizon=16, action_dim=7, seed=0)
    assert d.states.shape == (300, 5) and d.actions.shape == (300, 16, 7) and d.modes.shape == (300,)
    assert d.actions.dtype == np.float32 and np.isfinite(d.actions).all()
    assert np.array_equal(d.actions, make_synthetic_chunks(300, state_dim=5, seed=0).actions)
    assert set(np.unique(d.modes)) == {-1, 1}
    assert d.actions[..., -1].min() >= 0.0 and d.actions[..., -1].max() <= 1.0
    # same state, other mode -> another chunk (bimodal); smooth along the chunk

    plus = synthetic_chunk_mean(d.states, np.ones(300))
    minus = synthetic_chunk_mean(d.states, -np.ones(300))
    assert np.abs(plus - minus)[..., :-1].mean() > 5 * np.abs(np.diff(plus, axis=1)).mean() / 16
    # the split with another seed samples the same map
    held = make_synthetic_chunks(10, state_dim=5, seed=1, noise_std=0.0)
    assert np.allclose(held.actions, synthetic_chunk_mean(held.states, held.modes), atol=1e-6)


def test_consistent_metadata_but_wrong_weights_are_rejected(fitted_policy, tmp_path):
    from unisteer.policies import checkpoint

    other = FlowMatchingPolicy(tiny_config(velocity_hidden=(32,)))
    checkpoint.save(tmp_path, other.state_dict(), fitted_policy.config.to_dict(), kind="flow_matching")
    with pytest.raises(ValueError, match="weights do not match the config"):
        FlowMatchingPolicy.load(tmp_path)
