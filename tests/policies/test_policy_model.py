"""FlowMatchingPolicy: decoder contract, sampling, units, dtype, images, time distribution."""

from __future__ import annotations

import pytest
import torch
from policy_helpers import obs_of, tiny_config

from unisteer.flow import FlowDecoder
from unisteer.nets import conv_output_size
from unisteer.policies import FlowMatchingPolicy, ImageEncoder, train_policy


def test_decoder_uses_the_policy_encoder_and_decodes_chunks(fitted_policy, data, config):
    dec = fitted_policy.decoder()
    assert isinstance(dec, FlowDecoder)
    assert dec.num_steps == config.num_steps
    assert dec.encoder == fitted_policy.encode and dec.velocity == fitted_policy.velocity
    obs = obs_of(data, 5)
    cond = dec.encode(obs)
    assert torch.equal(cond, fitted_policy.encode(obs))
    z = torch.randn(5, config.horizon, config.action_dim)
    x = dec.decode(z, cond)
    assert x.shape == (5, config.horizon, config.action_dim)
    # sample() is exactly decode() followed by de-normalisation.
    assert torch.equal(fitted_policy.sample(obs, noise=z), fitted_policy.unnormalize_actions(x))


def test_num_steps_is_configurable(data):
    policy = FlowMatchingPolicy(tiny_config(num_steps=4, horizon=8, action_dim=3))
    assert policy.decoder().num_steps == 4
    states = torch.as_tensor(data.states)
    policy.fit_normalizers(states, torch.randn(len(states), 8, 3))
    assert policy.sample({"state": states[:2]}).shape == (2, 8, 3)


def test_sample_with_explicit_noise_is_deterministic(fitted_policy, data, config):
    obs = obs_of(data, 4)
    z = torch.randn(4, config.horizon, config.action_dim)
    assert torch.equal(fitted_policy.sample(obs, noise=z), fitted_policy.sample(obs, noise=z))
    g = [torch.Generator().manual_seed(5) for _ in range(2)]
    assert torch.equal(fitted_policy.sample(obs, generator=g[0]), fitted_policy.sample(obs, generator=g[1]))
    assert not torch.equal(fitted_policy.sample(obs, noise=z), fitted_policy.sample(obs, noise=z + 1.0))


def test_sample_returns_original_units(config, data):
    """A trained policy's samples live at the data's scale, not at the unit scale of the noise."""
    policy = FlowMatchingPolicy(config, seed=0)
    train_policy(policy, data.states, data.actions, steps=300, progress=False)
    out = policy.sample({"state": torch.as_tensor(data.states)}, generator=torch.Generator().manual_seed(0))
    real = torch.as_tensor(data.actions)
    ratio = out.std(dim=(0, 1)) / real.std(dim=(0, 1))
    assert torch.all((ratio > 0.5) & (ratio < 2.0)), ratio
    assert torch.allclose(out.mean(dim=(0, 1)), real.mean(dim=(0, 1)), atol=0.3 * float(real.std()))


def test_normalize_roundtrip(fitted_policy, data):
    a = torch.as_tensor(data.actions[:10])
    x = fitted_policy.normalize_actions(a)
    assert torch.allclose(fitted_policy.unnormalize_actions(x), a, atol=1e-5)
    flat = fitted_policy.normalize_actions(torch.as_tensor(data.actions)).reshape(-1, a.shape[-1])
    assert torch.allclose(flat.mean(0), torch.zeros(a.shape[-1]), atol=1e-4)
    assert torch.allclose(flat.std(0), torch.ones(a.shape[-1]), atol=1e-3)


def test_float64_policy(fitted_policy, data, config):
    policy = fitted_policy.double()
    assert policy.dtype == torch.float64
    obs = {"state": torch.as_tensor(data.states[:3], dtype=torch.float64)}
    out = policy.sample(obs)
    assert out.dtype == torch.float64 and out.shape == (3, config.horizon, config.action_dim)
    dec = policy.decoder()
    z = torch.randn(3, config.horizon, config.action_dim, dtype=torch.float64, requires_grad=True)
    x = dec.decode(z, dec.encode(obs), grad=True)  # optimisation-based inversion needs this graph
    x.square().sum().backward()
    assert z.grad is not None and z.grad.dtype == torch.float64
    with pytest.raises(ValueError, match="float32"):
        dec.decode(z.detach().float(), dec.encode(obs))
    loss = policy.loss(obs, torch.as_tensor(data.actions[:3], dtype=torch.float64))
    assert loss.dtype == torch.float64


def test_velocity_does_not_reject_nan_values(fitted_policy, data, config):
    """Solvers detect divergence themselves; the velocity must pass NaN through, not raise."""
    cond = fitted_policy.encode(obs_of(data, 2))
    x = torch.full((2, config.horizon, config.action_dim), float("nan"))
    assert torch.isnan(fitted_policy.velocity(x, torch.zeros(2), cond)).all()


def test_training_times_follow_pi0_beta_in_our_convention(fitted_policy):
    torch.manual_seed(0)
    t = fitted_policy.sample_times(200_000).double()
    assert float(t.min()) >= 0.0 and float(t.max()) <= 0.999
    # t = 0.999 (1 - u), u ~ Beta(1.5, 1): E[t] = 0.999 * 0.4; more mass at the noise end t = 0.
    assert float(t.mean()) == pytest.approx(0.999 * 0.4, abs=3e-3)
    assert float((t < 0.2).double().mean()) > 2 * float((t > 0.8).double().mean())


def test_image_encoder_output_dim():
    enc = ImageEncoder((32, 32, 32, 32), (3, 2, 2, 2), image_size=84, num_cameras=2)
    assert conv_output_size(84, (3, 2, 2, 2)) == 2 and enc.output_dim == 32 * 2 * 2
    ims = [torch.randint(0, 256, (3, 84, 84, 3), dtype=torch.uint8) for _ in range(2)]
    assert enc(ims).shape == (3, 128)
    assert ImageEncoder(image_size=84, latent_dim=50)(ims).shape == (3, 50)
    with pytest.raises(ValueError, match="too small"):
        ImageEncoder(image_size=8)


def test_image_policy_forward_backward(data):
    config = tiny_config(use_images=True, state_dim=7)
    policy = FlowMatchingPolicy(config, seed=0)
    n = 16
    gen = torch.Generator().manual_seed(0)
    images = {
        k: torch.randint(0, 256, (n, 48, 48, 3), dtype=torch.uint8, generator=gen) for k in ("side", "wrist")
    }
    states = torch.randn(n, 7)
    actions = torch.as_tensor(data.actions[:n])
    policy.fit_normalizers(states, actions)
    obs = {"state": states, **images}
    assert policy.encode(obs).shape == (n, config.cond_dim)
    loss = policy.loss(obs, actions)
    loss.backward()
    conv = policy.image_encoder.convs[0].weight
    assert conv.grad is not None and conv.grad.abs().sum() > 0
    assert policy.sample(obs).shape == (n, config.horizon, config.action_dim)
    result = train_policy(policy, states, actions, images=images, steps=3, batch_size=8, progress=False)
    assert result.num_grad_steps == 3
    # the cameras matter: other images give another cond
    other = {**obs, "side": torch.zeros_like(images["side"])}
    assert not torch.allclose(policy.encode(other), policy.encode(obs))
