import pytest
import torch

from tests.flow.conftest import A, D, H
from unisteer.flow import FlowDecoder, pi0_time_grid


def test_decode_is_k_euler_steps(random_field):
    dec = FlowDecoder(random_field, num_steps=5)
    z, cond = torch.randn(3, H, A), torch.randn(3, D)
    x = z.clone()
    for k in range(5):
        t = torch.full((3,), k / 5)
        x = x + 0.2 * random_field(x, t, cond)
    torch.testing.assert_close(dec.decode(z, cond), x)


def test_trace_returns_every_state(random_field):
    dec = FlowDecoder(random_field, num_steps=4)
    z, cond = torch.randn(2, H, A), torch.randn(2, D)
    tr = dec.decode(z, cond, trace=True)
    assert len(tr.states) == 5
    assert torch.equal(tr.states[0], z)
    assert torch.equal(tr.actions, dec.decode(z, cond))


def test_no_autograd_unless_asked(random_field):
    dec = FlowDecoder(random_field)
    z = torch.randn(2, H, A, requires_grad=True)
    assert not dec.decode(z, torch.randn(2, D)).requires_grad
    assert dec.decode(z, torch.randn(2, D), grad=True).requires_grad


def test_float64(random_field):
    field64 = type(random_field)(seed=0).double()
    out = FlowDecoder(field64).decode(torch.randn(2, H, A, dtype=torch.float64), torch.randn(2, D))
    assert out.dtype == torch.float64 and torch.isfinite(out).all()


def test_pi0_convention_gives_the_same_decode(random_field):
    paper = FlowDecoder(random_field, num_steps=10)
    pi0 = FlowDecoder(lambda x, tau, c: -random_field(x, 1 - tau, c), time_grid=pi0_time_grid(10))
    z, cond = torch.randn(4, H, A), torch.randn(4, D)
    torch.testing.assert_close(pi0.decode(z, cond), paper.decode(z, cond), atol=1e-5, rtol=1e-5)


def test_decode_reuses_the_given_cond_for_every_euler_step(random_field):
    """``encode`` runs the encoder once; ``decode`` then makes K velocity calls on that very cond
    (never re-encoding, never copying it)."""
    encodes, seen = [], []

    def encoder(obs):
        encodes.append(1)
        return obs["state"] * 1.0

    def velocity(x, t, cond):
        seen.append(cond)
        return random_field(x, t, cond)

    dec = FlowDecoder(velocity, num_steps=7, encoder=encoder)
    cond = dec.encode({"state": torch.randn(2, D)})
    dec.decode(torch.randn(2, H, A), cond)
    dec.decode(torch.randn(2, H, A), cond)  # a second decode of the same state: still no encode
    assert len(encodes) == 1
    assert len(seen) == 2 * 7 and all(c is cond for c in seen)


@pytest.mark.parametrize(
    "kwargs",
    [{"num_steps": 0}, {"time_grid": torch.tensor([0.0])}, {"time_grid": torch.tensor([0.0, 0.5, 0.2, 1.0])},
     {"time_grid": torch.tensor([0.0, float("nan")])}],
)
def test_bad_grids_raise(random_field, kwargs):
    with pytest.raises(ValueError):
        FlowDecoder(random_field, **kwargs)


def test_encode_without_encoder_raises(random_field):
    with pytest.raises(ValueError, match="encoder"):
        FlowDecoder(random_field).encode({})
