"""The LeRobot pi0 adapter against a fake with LeRobot's exact signatures and layouts (no lerobot here)."""

from __future__ import annotations

import pytest
import torch
from test_adapters_fakes import (
    ACTION_DIM,
    ACTION_MEAN,
    ACTION_STD,
    CHUNK,
    MAX_ACTION,
    FakePI0Policy,
    FakePI05Pytorch,
    FakePipeline,
    FakeUnnormalizer,
    make_obs,
    make_preprocessor,
)

from unisteer.flow import invert
from unisteer.policies.adapters import LeRobotFlowPolicy

B = 6


def _adapter(policy=None, **kwargs) -> LeRobotFlowPolicy:
    policy = FakePI0Policy().double() if policy is None else policy
    post = FakePipeline(FakeUnnormalizer(ACTION_MEAN, ACTION_STD))
    return LeRobotFlowPolicy(policy, preprocessor=make_preprocessor(), postprocessor=post, **kwargs)


def _noise(*shape, seed=1):
    return torch.randn(*shape, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)


def test_noise_injection_gives_the_policys_own_chunk():
    """predict_action_chunk(batch, noise=z padded to 32) + the post-processor == our G(s, z) in real
    units; the encoder ran the prefix once and no denoising step."""
    ad = _adapter()
    obs, z = make_obs(B), _noise(B, CHUNK, ACTION_DIM)
    assert ad.noise_shape == (CHUNK, ACTION_DIM) and ad.num_steps == 10
    dec = ad.decoder()
    cond = dec.encode(obs)
    assert ad.model.call_count == 0 and cond["rows"].tolist() == list(range(B))
    ours = dec.decode(z, cond)
    assert ad.model.call_count == 10  # K velocity calls, one per Euler step
    batch = make_preprocessor()(obs)
    theirs = ad.policy.predict_action_chunk(batch, noise=ad.padded_noise(z))
    assert theirs.shape == (B, CHUNK, ACTION_DIM)
    torch.testing.assert_close(ours, theirs, atol=1e-12, rtol=0)
    real = ad.predict(obs, z)
    torch.testing.assert_close(real, FakePipeline(FakeUnnormalizer(ACTION_MEAN, ACTION_STD))(theirs),
                               atol=1e-12, rtol=0)
    # A different noise gives a different chunk: the noise really is injected.
    assert (ad.predict(obs, _noise(B, CHUNK, ACTION_DIM, seed=2)) - real).abs().max() > 1e-2


def test_velocity_is_denoise_step_on_the_cached_prefix():
    ad = _adapter()
    cond = ad.encode(make_obs(B))
    prefix = cond["prefix"].arguments
    assert set(prefix) == {"state", "prefix_pad_masks", "past_key_values"}
    assert prefix["state"].shape == (B, 32)  # padded to max_state_dim
    cache_len = prefix["past_key_values"].get_seq_length()
    x, t = _noise(B, CHUNK, ACTION_DIM), torch.full((B,), 0.7, dtype=torch.float64)
    v = ad.velocity(x, t, cond)
    ref = ad.model.denoise_step(prefix["state"], prefix["prefix_pad_masks"], prefix["past_key_values"],
                                ad.padded_noise(x), t.float())
    assert v.shape == (B, CHUNK, ACTION_DIM) and v.dtype == torch.float64
    torch.testing.assert_close(v, ref[..., :ACTION_DIM], atol=0, rtol=0)
    torch.testing.assert_close(ad.velocity(x, t, cond), v, atol=0, rtol=0)  # repeatable: the cache is intact
    assert prefix["past_key_values"].get_seq_length() == cache_len
    assert (ad.velocity(x, torch.full((B,), 0.2, dtype=torch.float64), cond) - v).abs().max() > 1e-3
    with pytest.raises(ValueError, match=r"x must be \(B, 50, 7\)"):
        ad.velocity(_noise(B, CHUNK, MAX_ACTION), t, cond)


@pytest.mark.parametrize("method,iters,tol", [("fixed_point", 16, None), ("anderson", 8, None),
                                              ("anderson", 30, 1e-10)])
def test_inversion_round_trip(method, iters, tol):
    """float64: median in-range reconstruction error <= 1e-8 and the noise recovered (tol: per-sample
    early stopping, which selects rows of the captured KV cache)."""
    ad = _adapter()
    dec = ad.decoder()
    cond = dec.encode(make_obs(B))
    z = _noise(B, CHUNK, ACTION_DIM)
    a = dec.decode(z, cond)
    res = invert(dec, a, cond, method=method, iters=iters, tol=tol)
    assert res.recon_mse.median() <= 1e-8, res.recon_mse
    assert res.converged.all() and (res.noise - z).abs().max() < 1e-4


def test_pi05_and_smolvla_step_without_state():
    """pi05 / smolvla call ``denoise_step(prefix_pad_masks, past_key_values, x_t, timestep)``
    positionally: the capture binds it by its signature, the velocity hands back exactly those
    arguments, and injection and the round trip (with per-sample early stopping) hold as for pi0."""
    ad = _adapter(FakePI0Policy(model_cls=FakePI05Pytorch).double())
    dec = ad.decoder()
    cond = dec.encode(make_obs(B))
    assert set(cond["prefix"].arguments) == {"prefix_pad_masks", "past_key_values"}
    z = _noise(B, CHUNK, ACTION_DIM)
    a = dec.decode(z, cond)
    theirs = ad.policy.predict_action_chunk(make_preprocessor()(make_obs(B)), noise=ad.padded_noise(z))
    torch.testing.assert_close(a, theirs, atol=1e-12, rtol=0)
    res = invert(dec, a, cond, method="anderson", iters=30, tol=1e-10)
    assert res.recon_mse.median() <= 1e-8 and res.converged.all() and (res.noise - z).abs().max() < 1e-4


def test_padded_action_dims():
    """With the full padded noise the padded channels decode to ~0 whatever their noise (pi0's
    trained target), and their noise cannot be recovered: the last Euler step does not contract
    there. With the real-width noise (the default) everything is recovered."""
    ad = _adapter(noise_width="padded")
    assert ad.noise_shape == (CHUNK, MAX_ACTION)
    dec = ad.decoder()
    cond = dec.encode(make_obs(B))
    z = _noise(B, CHUNK, MAX_ACTION)
    a = dec.decode(z, cond)
    assert a[..., ACTION_DIM:].abs().max() < 1e-7 and z[..., ACTION_DIM:].abs().max() > 2
    theirs = ad.policy.predict_action_chunk(make_preprocessor()(make_obs(B)), noise=z)
    torch.testing.assert_close(a[..., :ACTION_DIM], theirs, atol=1e-12, rtol=0)
    res = invert(dec, a, cond, method="fixed_point", iters=16)
    assert res.step_contraction[:, -1].max() >= 0.99  # t = 0.1, dt = -0.1: v = x / t has |dt| L = 1
    assert (res.noise - z)[..., ACTION_DIM:].abs().max() > 1.0  # padded noise not identifiable
    # The real-width decoder holds the padded channels at 0: exact, and its inverse is the noise.
    real = _adapter()
    rdec = real.decoder()
    rz = z[..., :ACTION_DIM].contiguous()
    ra = rdec.decode(rz, rdec.encode(make_obs(B)))
    rres = invert(rdec, ra, rdec.encode(make_obs(B)), method="fixed_point", iters=16)
    assert (rres.noise - rz).abs().max() < 1e-6 and rres.converged.all()


def test_a_correction_inverts_to_a_noise_that_reproduces_it():
    """A human chunk for the first R executed steps (real units) + the policy's proposal elsewhere:
    the inverted noise decodes to the correction on the executed steps and to the proposal after."""
    ad = _adapter()
    obs = make_obs(B)
    dec = ad.decoder()
    cond = dec.encode(obs)
    z0 = _noise(B, CHUNK, ACTION_DIM)
    proposal = dec.decode(z0, cond)
    R = 16
    correction = ad.unnormalize_actions(proposal[:, :R]) + 0.05 * _noise(B, R, ACTION_DIM, seed=4)
    res = ad.invert_correction(correction, cond, proposal, method="anderson", iters=30, tol=None)
    got = ad.predict(obs, res.noise)
    assert (got[:, :R] - correction).abs().max() < 1e-6
    assert (dec.decode(res.noise, cond)[:, R:] - proposal[:, R:]).abs().max() < 1e-6
    assert (res.noise - z0).abs().max() > 1e-3  # it moved
    # LeRobot divides by std + eps but multiplies by std: a relative round-trip error of eps / std.
    torch.testing.assert_close(ad.normalize_actions(ad.unnormalize_actions(proposal)), proposal,
                               atol=0, rtol=1e-8 / float(ACTION_STD.min()) * 1.01)
    with pytest.raises(ValueError, match="correction must be"):
        ad.complete_target(correction[..., :3], proposal)


def test_a_cache_that_grows_needs_clone_cache():
    """LeRobot before 0.6.1 runs denoise_step on the cache itself (transformers' cache grows on each
    call): without clone_cache the second velocity call sees a longer prefix; with it, it matches."""
    new = _adapter()
    old_policy = FakePI0Policy(clones_cache=False).double()
    old_policy.load_state_dict(new.policy.state_dict())
    x, t = _noise(B, CHUNK, ACTION_DIM), torch.full((B,), 0.5, dtype=torch.float64)
    ref = new.velocity(x, t, new.encode(make_obs(B)))
    bare = _adapter(old_policy)
    cond = bare.encode(make_obs(B))
    torch.testing.assert_close(bare.velocity(x, t, cond), ref, atol=1e-12, rtol=0)
    assert (bare.velocity(x, t, cond) - ref).abs().max() > 1e-6  # the grown cache changed the answer
    cloned = _adapter(old_policy, clone_cache=True)
    cond = cloned.encode(make_obs(B))
    for _ in range(3):
        torch.testing.assert_close(cloned.velocity(x, t, cond), ref, atol=1e-12, rtol=0)


def test_bad_policies_and_processors():
    policy = FakePI0Policy().double()
    with pytest.raises(ValueError, match="_normalize_action"):
        LeRobotFlowPolicy(policy, postprocessor=FakePipeline(object()))
    with pytest.raises(ValueError, match="noise_width"):
        LeRobotFlowPolicy(policy, noise_width="half")

    class NotFlow:
        config, model = policy.config, torch.nn.Module()

        def predict_action_chunk(self, batch, noise=None):
            return noise

    NotFlow.model.denoise_step = lambda state, prefix_pad_masks, past_key_values, x_t, timestep: x_t

    with pytest.raises(RuntimeError, match="never called model.denoise_step"):
        LeRobotFlowPolicy(NotFlow()).encode(make_preprocessor()(make_obs(2)))
    assert NotFlow.model.denoise_step(1, 2, 3, "x", 5) == "x"  # its own denoise_step is put back
    with pytest.raises(ValueError, match="observation.state"):
        LeRobotFlowPolicy(policy).encode({"observation.images.base": torch.zeros(1, 3, 8, 8)})
