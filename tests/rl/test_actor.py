"""The noise actor: bound, log-density (independent and numerical checks), deterministic output."""

from __future__ import annotations

import math

import pytest
import torch
from torch.distributions import AffineTransform, Normal, TanhTransform, TransformedDistribution

from unisteer.rl import NoiseActor


def make_actor(bound: float = 1.5, shape: tuple[int, int] = (4, 3), feat: int = 5) -> NoiseActor:
    torch.manual_seed(0)
    return NoiseActor(feat, shape, [16, 16], noise_bound=bound)


@pytest.mark.parametrize("bound", [0.5, 1.5, 2.5])
def test_samples_and_mean_respect_bound(bound: float) -> None:
    actor = make_actor(bound)
    with torch.no_grad():
        for layer in actor.net:  # blow the pre-tanh mean and std up: outputs must still be in (-b, b)
            if isinstance(layer, torch.nn.Linear):
                layer.weight.mul_(50.0)
    feats = 10.0 * torch.randn(512, 5)
    out = actor(feats)
    assert out.z.shape == (512, 4, 3) and out.mean_z.shape == (512, 4, 3) and out.log_prob.shape == (512,)
    assert out.z.abs().max() <= bound and out.mean_z.abs().max() <= bound
    assert out.z.abs().max() > 0.9 * bound  # saturated, so the check above was not vacuous


def test_log_prob_matches_torch_distributions() -> None:
    actor = make_actor(2.0)
    feats = 0.3 * torch.randn(64, 5)
    g = torch.Generator().manual_seed(1)
    out = actor(feats, generator=g)
    mu, log_std = actor.dist_params(feats)
    ref = TransformedDistribution(
        Normal(mu.double(), log_std.double().exp()), [TanhTransform(), AffineTransform(0.0, 2.0)]
    )
    expected = ref.log_prob(out.z.reshape(64, -1).double()).sum(-1)
    torch.testing.assert_close(out.log_prob.double(), expected, rtol=1e-4, atol=1e-3)


def test_deterministic_output_is_bounded_tanh_of_the_gaussian_mean() -> None:
    actor = make_actor(1.5)
    feats = torch.randn(8, 5)
    mu, _ = actor.dist_params(feats)
    torch.testing.assert_close(actor.mean(feats), 1.5 * torch.tanh(mu).reshape(8, 4, 3))
    torch.testing.assert_close(actor(feats).mean_z, actor.mean(feats))


def test_log_std_is_clamped() -> None:
    actor = make_actor()
    with torch.no_grad():
        actor.net[-1].bias.fill_(-1000.0)
    _, log_std = actor.dist_params(torch.randn(4, 5))
    assert log_std.min().item() == pytest.approx(-20.0)
    with torch.no_grad():
        actor.net[-1].bias.fill_(1000.0)
    _, log_std = actor.dist_params(torch.randn(4, 5))
    assert log_std.max().item() == pytest.approx(2.0)
    assert math.isfinite(actor(torch.randn(4, 5)).log_prob.sum().item())


def test_generator_makes_sampling_reproducible() -> None:
    actor = make_actor()
    feats = torch.randn(4, 5)
    a = actor(feats, generator=torch.Generator().manual_seed(3)).z
    b = actor(feats, generator=torch.Generator().manual_seed(3)).z
    torch.testing.assert_close(a, b)
