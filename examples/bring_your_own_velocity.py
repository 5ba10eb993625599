"""Bring your own flow policy: a velocity v(x, t, cond) + an encoder -> decode, invert, a noise actor step."""

import torch

from unisteer.policies.adapters import VelocityPolicy
from unisteer.rl import NoiseActor

H, A, S = 16, 7, 12  # chunk horizon, action width, state width
torch.manual_seed(0)
net = torch.nn.Sequential(torch.nn.Linear(H * A + S + 1, 128), torch.nn.Tanh(), torch.nn.Linear(128, H * A))


def velocity(x, t, cond):  # x: (B, H, A), t: (B,), cond: (B, S) -> (B, H, A); pi0's t = 1 noise -> 0 action
    return 0.3 * net(torch.cat([x.flatten(1), cond, t[:, None]], 1)).view_as(x)


policy = VelocityPolicy(velocity, encoder=lambda obs: obs["state"], noise_shape=(H, A), convention="pi0")
with torch.no_grad():
    cond = policy.encode({"state": torch.randn(4, S)})
    correction = policy.decode(torch.randn(4, H, A), cond) + 0.05  # a human's chunk, in the decoder's units
    target = policy.invert(correction, cond, method="anderson", iters=8)  # the noise that decodes to it
actor = NoiseActor(S, (H, A), [64, 64], noise_bound=2.5)
opt = torch.optim.Adam(actor.parameters(), lr=1e-3)
loss = (actor.mean(cond) - target.noise.clamp(-2.4, 2.4)).pow(2).mean()  # one SFT step toward the target
opt.zero_grad()
loss.backward()
opt.step()
print(f"inversion median MSE {target.recon_mse.median():.2e}, converged {bool(target.converged.all())}, "
      f"SFT loss {loss.item():.3f}")
