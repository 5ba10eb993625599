"""Velocity fields for the flow tests: a random MLP and a small field trained by flow matching."""

from __future__ import annotations

import pytest
import torch

H, A, D = 16, 7, 12


class MLPVelocity(torch.nn.Module):
    """``v(x: (B, H, A), t: (B,), cond: (B, D)) -> (B, H, A)``."""

    def __init__(self, hidden: int = 256, seed: int = 0) -> None:
        super().__init__()
        g = torch.Generator().manual_seed(seed)
        self.net = torch.nn.Sequential(
            torch.nn.Linear(H * A + D + 1, hidden), torch.nn.SiLU(),
            torch.nn.Linear(hidden, hidden), torch.nn.SiLU(),
            torch.nn.Linear(hidden, H * A),
        )
        for p in self.net.parameters():
            p.data = torch.randn(p.shape, generator=g) * (1.0 / max(1, p.shape[-1]) ** 0.5)

    def forward(self, x: torch.Tensor, t: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        B = x.shape[0]
        inp = torch.cat([x.reshape(B, -1), cond.to(x.dtype), t[:, None].to(x.dtype)], 1)
        return self.net(inp).reshape(B, H, A)


def _target_chunks(cond: torch.Tensor) -> torch.Tensor:
    """A smooth, state-dependent, bimodal chunk (B, H, A) in roughly [-1, 1]."""
    s = torch.linspace(0, 1, H)[None, :, None]
    phase = cond[:, :A, None].transpose(1, 2)  # (B, 1, A)
    mode = torch.sign(cond[:, -1:, None])  # two modes
    return 0.6 * torch.sin(3 * s + phase) * mode + 0.2 * cond[:, A : A + 1, None]


@pytest.fixture(scope="session")
def random_field() -> MLPVelocity:
    torch.manual_seed(0)
    return MLPVelocity(seed=0).eval()


@pytest.fixture(scope="session")
def trained_field() -> MLPVelocity:
    """A field fitted for 400 Adam steps with the flow-matching loss (a few seconds on CPU)."""
    torch.manual_seed(1)
    field = MLPVelocity(seed=1)
    opt = torch.optim.Adam(field.parameters(), lr=2e-3)
    for _ in range(400):
        cond = torch.randn(128, D)
        a = _target_chunks(cond)
        z = torch.randn_like(a)
        t = torch.rand(128)
        xt = (1 - t[:, None, None]) * z + t[:, None, None] * a
        loss = (field(xt, t, cond) - (a - z)).pow(2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.item() < 0.8, "the test field did not train"
    return field.eval()


@pytest.fixture(scope="session")
def target_chunks():
    return _target_chunks
