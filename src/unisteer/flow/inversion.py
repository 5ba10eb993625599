"""Action-to-noise inversion of a :class:`~unisteer.flow.FlowDecoder` (the paper's §4.1).

Given a state's ``cond`` and an action chunk ``a`` (in the decoder's space, usually normalised
actions), find the noise ``z`` with ``G(s, z) = a``. The decoder is K explicit Euler steps
``y = x + dt * v(x, t_k)``; inverting one step is the fixed-point problem
``x = g_y(x) := y - dt * v(x, t_k)``, a contraction when ``|dt| * L < 1`` (Proposition 2). The
steps are inverted from the action end back to the noise end.

Solvers (``method``):

* ``"fixed_point"`` — exactly the paper: ``iters`` = M plain iterations ``x <- g_y(x)`` from
  ``x = y`` per step; returns ``x^(M)``.
* ``"anderson"`` — Anderson acceleration (type II, memory ``memory``) of the same map, with a
  free warm start ``x0 = y - dt * v(y, t_{k+1})`` (that velocity was evaluated while inverting the
  previous step), a safeguard that restarts from the best iterate when the residual grows, and
  per-sample early stopping on ``tol``. Returns ``g_y(x_best)``, the image of the iterate with the
  smallest residual. This is the default.
* ``"optimize"`` — the paper's Table 2 baseline: Adam on ``z`` through the whole decoder,
  minimising ``mean((G(s, z) - a)**2)``; ``iters`` Adam steps.

Units: residuals are RMS over the H x A entries of ``g_y(x) - x`` (the size of the last
fixed-point update), in the decoder's units. ``nfe`` counts forward velocity evaluations spent by
the solver on each sample (``optimize`` also runs a backward pass per evaluation); the diagnostic
decode that measures ``recon_mse`` is not counted, and ``seconds`` excludes it.

Convergence is never assumed: a sample is ``converged`` only when every step's final residual is
finite and at most ``tol * (1 + rms(y))`` (``tol`` defaults to :data:`DEFAULT_TOL`; ``y`` is the
step's output, so the test is relative once the iterates are large) *and* the observed
contraction factor of every step (secant ratio ``|g(x_i) - g(x_j)| / |x_i - x_j|`` between
successive evaluations) stayed below 1. A step with ``|dt| * L >= 1``, an oscillation, or NaN/inf
is therefore reported as not converged, whatever the solver returned.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import torch

from unisteer.flow.batching import check_cond_batch, index_cond
from unisteer.flow.decoder import FlowDecoder

METHODS = ("fixed_point", "anderson", "optimize")
DEFAULT_TOL = 1e-4
"""Relative residual below which a step counts as solved when ``tol`` is None."""


@dataclass
class InversionResult:
    """Noise targets and diagnostics for a batch of B action chunks of shape (H, A).

    Attributes:
        noise: ``(B, H, A)`` recovered noise ``z_hat``.
        recon_mse: ``(B,)`` ``mean((G(s, noise) - actions)**2)`` over H x A.
        nfe: ``(B,)`` int64 forward velocity evaluations spent on each sample.
        converged: ``(B,)`` bool, see the module docstring.
        seconds: wall-clock seconds of the solve (the diagnostic decode excluded).
        step_residuals: ``(B, K)`` final fixed-point residual of each Euler step, indexed in
            decoding order (column k inverts ``x_{k+1} = x_k + dt_k v(x_k, t_k)``); NaN for
            ``optimize``, which is not a stepwise solver.
        step_contraction: ``(B, K)`` largest observed secant ratio of each step's map (>= 1 means
            the step did not contract); NaN where it could not be measured.
        method, iters, tol: the solve's settings.
        loss_curve: ``optimize`` only: mean reconstruction MSE after each Adam step.
    """

    noise: torch.Tensor
    recon_mse: torch.Tensor
    nfe: torch.Tensor
    converged: torch.Tensor
    seconds: float
    step_residuals: torch.Tensor
    step_contraction: torch.Tensor
    method: str
    iters: int
    tol: float | None
    loss_curve: list[float] = field(default_factory=list)

    @property
    def noise_rms(self) -> torch.Tensor:
        """``(B,)`` RMS of each noise target (1.0 on average for N(0, I))."""
        return self.noise.flatten(1).pow(2).mean(1).sqrt()

    def fraction_beyond(self, bound: float) -> torch.Tensor:
        """``(B,)`` fraction of each target's entries with ``|z| > bound`` (unreachable for an actor
        bounded by ``bound``)."""
        return (self.noise.flatten(1).abs() > bound).to(torch.float64).mean(1)

    def summary(self, bound: float | None = None) -> dict[str, float]:
        """Batch statistics as plain floats (keys namespaced ``inversion/...``)."""
        mse = self.recon_mse.double()
        out = {
            "inversion/seconds": self.seconds,
            "inversion/seconds_per_sample": self.seconds / max(1, mse.numel()),
            "inversion/nfe_mean": float(self.nfe.double().mean()),
            "inversion/recon_mse_mean": float(mse.mean()),
            "inversion/recon_mse_median": float(mse.median()),
            "inversion/recon_mse_p90": float(torch.quantile(mse, 0.9)),
            "inversion/converged_fraction": float(self.converged.double().mean()),
            "inversion/noise_rms_mean": float(self.noise_rms.double().mean()),
            "inversion/fraction_beyond_2.5": float(self.fraction_beyond(2.5).mean()),
        }
        if bound is not None:
            out["inversion/fraction_beyond_bound"] = float(self.fraction_beyond(bound).mean())
        return out


def _rms(x: torch.Tensor) -> torch.Tensor:
    """``(b, N) -> (b,)`` root mean square, with non-finite rows mapped to +inf."""
    r = x.pow(2).mean(1).sqrt()
    return torch.where(torch.isfinite(r), r, torch.full_like(r, math.inf))


def _validate(decoder: FlowDecoder, actions: torch.Tensor, cond: Any, method: str, iters: int) -> None:
    if not isinstance(decoder, FlowDecoder):
        raise ValueError(f"decoder must be a FlowDecoder, got {type(decoder).__name__}")
    if not isinstance(actions, torch.Tensor):
        raise ValueError(f"actions must be a torch.Tensor of shape (B, H, A), got {type(actions).__name__}")
    if actions.ndim != 3 or actions.shape[0] == 0:
        raise ValueError(f"actions must have shape (B, H, A) with B >= 1, got {tuple(actions.shape)}")
    if not actions.is_floating_point():
        raise ValueError(f"actions must be floating point, got {actions.dtype}")
    if not torch.isfinite(actions).all():
        bad = (~torch.isfinite(actions)).flatten(1).any(1).nonzero().flatten().tolist()
        raise ValueError(f"actions contain NaN or inf (samples {bad[:10]})")
    check_cond_batch(cond, actions.shape[0])
    if method not in METHODS:
        raise ValueError(f"unknown inversion method {method!r}; choose one of {METHODS}")
    if int(iters) < 1:
        raise ValueError(f"iters must be >= 1, got {iters}")


class _StepMap:
    """``g_y(x) = y - dt * v(x, t, cond)`` for one Euler step, evaluated on a subset of rows."""

    def __init__(self, decoder: FlowDecoder, y: torch.Tensor, t: float, dt: float, cond: Any, shape):
        self.decoder, self.y, self.t, self.dt, self.cond, self.shape = decoder, y, t, dt, cond, shape
        self.full = y.shape[0]

    def __call__(self, x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
        cond = self.cond if idx.numel() == self.full else index_cond(self.cond, idx)
        v = self.decoder.velocity_at(x.view(-1, *self.shape), self.t, cond).reshape(x.shape[0], -1)
        return self.y[idx] - self.dt * v


def _anderson_proposal(X: torch.Tensor, G: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Anderson (type II) extrapolation from a short history.

    X, G: ``(b, L, N)`` past iterates and their images (oldest first); valid: ``(b, L)`` bool.
    Returns ``(b, N)`` ``g_L - dG @ gamma`` where gamma minimises ``|f_L - dF @ gamma|``; columns of
    invalid pairs are zero, so a sample with no valid pair takes the plain step ``g_L``.
    """
    F = G - X
    pair = (valid[:, 1:] & valid[:, :-1]).to(X.dtype).unsqueeze(-1)
    dF = ((F[:, 1:] - F[:, :-1]) * pair).double()
    dG = ((G[:, 1:] - G[:, :-1]) * pair).double()
    f = F[:, -1].double()
    gram = dF @ dF.transpose(1, 2)
    lam = 1e-10 * gram.diagonal(dim1=1, dim2=2).sum(-1).clamp_min(1e-300)
    eye = torch.eye(gram.shape[-1], dtype=gram.dtype, device=gram.device)
    gamma = torch.linalg.solve(gram + lam[:, None, None] * eye, (dF @ f.unsqueeze(-1)))
    out = G[:, -1].double() - (gamma.transpose(1, 2) @ dG).squeeze(1)
    return out.to(X.dtype)


def _solve_step(
    gmap: _StepMap,
    x0: torch.Tensor,
    iters: int,
    tol: float | None,
    conv_tol: float,
    *,
    memory: int,
    safeguard: float,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Solve ``x = g_y(x)`` for every row of ``x0: (B, N)``.

    ``memory = 0`` is the paper's plain iteration (returns the last image ``x^(M)``); ``memory > 0``
    is safeguarded Anderson acceleration (returns the image of the best iterate). ``tol`` (relative,
    or None) stops a sample early; ``conv_tol`` (relative) decides ``solved``.
    Returns ``(x, residual (B,), contraction (B,), nfe (B,), solved (B,) bool)``.
    """
    B, N = x0.shape
    dev, dt_ = x0.device, x0.dtype
    accelerate = memory > 0
    x = x0.clone()
    resid = torch.full((B,), math.inf, dtype=dt_, device=dev)
    contraction = torch.full((B,), math.nan, dtype=dt_, device=dev)
    nfe = torch.zeros(B, dtype=torch.long, device=dev)
    active = torch.ones(B, dtype=torch.bool, device=dev)
    prev_x = torch.zeros_like(x0)
    prev_g = torch.zeros_like(x0)
    has_prev = torch.zeros(B, dtype=torch.bool, device=dev)
    out = x0.clone()
    y_scale = 1 + _rms(gmap.y)
    scale = 100 * torch.finfo(dt_).eps * y_scale
    stop = None if tol is None else tol * y_scale
    if accelerate:
        L = memory + 1
        Xh = torch.zeros(B, L, N, dtype=dt_, device=dev)
        Gh = torch.zeros_like(Xh)
        valid = torch.zeros(B, L, dtype=torch.bool, device=dev)
    for _ in range(iters):
        idx = active.nonzero().flatten()
        if idx.numel() == 0:
            break
        xa = x[idx]
        ga = gmap(xa, idx)
        nfe[idx] += 1
        ra = _rms(ga - xa)
        # Observed contraction: secant ratio between this and the previous evaluation.
        hp = has_prev[idx]
        den = _rms(xa - prev_x[idx])
        ok = hp & (den > scale[idx]) & torch.isfinite(ra)
        ratio = torch.where(ok, _rms(ga - prev_g[idx]) / den.clamp_min(1e-300), torch.nan)
        c_old = contraction[idx]
        contraction[idx] = torch.where(
            torch.isnan(c_old), ratio, torch.where(torch.isnan(ratio), c_old, torch.maximum(c_old, ratio))
        )
        contraction[idx] = torch.where(torch.isfinite(ra), contraction[idx], torch.inf)
        prev_x[idx], prev_g[idx] = xa, ga
        has_prev[idx] = True
        if not accelerate:
            out[idx], resid[idx] = ga, ra
            x[idx] = ga
        else:
            best = ra < resid[idx]
            restart = ~best & (ra > safeguard * resid[idx])
            sel = idx[best]
            out[sel], resid[sel] = ga[best], ra[best]
            # Shift the history left and append (x, g(x)); a restart drops the history.
            Xh[idx] = torch.cat([Xh[idx, 1:], xa.unsqueeze(1)], 1)
            Gh[idx] = torch.cat([Gh[idx, 1:], ga.unsqueeze(1)], 1)
            v_new = torch.cat([valid[idx, 1:], torch.isfinite(ra).unsqueeze(1)], 1)
            v_new[restart] = False
            valid[idx] = v_new
            prop = _anderson_proposal(Xh[idx], Gh[idx], valid[idx])
            # Restarted samples take the plain step from the best point so far.
            prop = torch.where(restart.unsqueeze(1), out[idx], prop)
            prop = torch.where(torch.isfinite(prop).all(1, keepdim=True), prop, out[idx])
            x[idx] = prop
        if stop is not None:
            active[idx] = ~(resid[idx] <= stop[idx])
    solved = resid <= conv_tol * y_scale
    return out, resid, contraction, nfe, solved


def _invert_stepwise(
    decoder: FlowDecoder,
    actions: torch.Tensor,
    cond: Any,
    iters: int,
    tol: float | None,
    conv_tol: float,
    *,
    memory: int,
    warm_start: bool,
    safeguard: float,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    B, H, A = actions.shape
    K = decoder.num_steps
    y = actions.reshape(B, -1)
    residuals = torch.zeros(B, K, dtype=actions.dtype, device=actions.device)
    contraction = torch.zeros_like(residuals)
    solved = torch.ones(B, dtype=torch.bool, device=actions.device)
    nfe = torch.zeros(B, dtype=torch.long, device=actions.device)
    v_prev: torch.Tensor | None = None  # v(x_{k+1}, t_{k+1}) from inverting the later step
    steps = decoder.step_times()
    for k in reversed(range(K)):
        t, dt = steps[k]
        gmap = _StepMap(decoder, y, t, dt, cond, (H, A))
        x0 = y - dt * v_prev if (warm_start and v_prev is not None) else y
        x, r, c, n, ok = _solve_step(gmap, x0, iters, tol, conv_tol, memory=memory, safeguard=safeguard)
        residuals[:, k], contraction[:, k] = r, c
        nfe += n
        solved &= ok
        # x = y - dt * v(x_best, t_k): recover that velocity for the next step's warm start.
        v_prev = (y - x) / dt
        y = x
    return y.reshape(B, H, A), residuals, contraction, nfe, solved


def _invert_optimize(
    decoder: FlowDecoder, actions: torch.Tensor, cond: Any, iters: int, lr: float
) -> tuple[torch.Tensor, torch.Tensor, list[float]]:
    z = torch.zeros_like(actions, requires_grad=True)
    opt = torch.optim.Adam([z], lr=lr)
    curve: list[float] = []
    for _ in range(iters):
        opt.zero_grad(set_to_none=True)
        per_sample = (decoder.decode(z, cond, grad=True) - actions).pow(2).flatten(1).mean(1)
        per_sample.sum().backward()
        opt.step()
        curve.append(float(per_sample.detach().mean()))
    nfe = torch.full((actions.shape[0],), iters * decoder.num_steps, dtype=torch.long, device=actions.device)
    return z.detach(), nfe, curve


def invert(
    decoder: FlowDecoder,
    actions: torch.Tensor,
    cond: Any,
    method: str = "anderson",
    iters: int = 8,
    tol: float | None = None,
    *,
    memory: int = 3,
    warm_start: bool = True,
    safeguard: float = 2.0,
    lr: float = 0.05,
) -> InversionResult:
    """Recover noise ``z_hat: (B, H, A)`` with ``decoder.decode(z_hat, cond) ~= actions``.

    Args:
        decoder: the frozen :class:`FlowDecoder`.
        actions: ``(B, H, A)`` float32/float64 action chunks in the decoder's (normalised) units.
        cond: the encoder output for the B states (batch-first tensors, or a dict/tuple of them).
        method: ``"anderson"`` (default), ``"fixed_point"`` (the paper's) or ``"optimize"``.
        iters: fixed-point iterations per Euler step (M), or Adam steps for ``optimize``.
        tol: per-sample early stop on the relative step residual ``rms(g(x) - x) / (1 + rms(y))``;
            also the convergence threshold (for ``optimize``: on ``rms(G(z) - a) / (1 + rms(a))``).
            None runs exactly ``iters`` iterations and judges convergence at :data:`DEFAULT_TOL`.
        memory: Anderson memory (past pairs used); ignored by other methods.
        warm_start: Anderson's free first guess from the previous step's velocity.
        safeguard: Anderson restarts from its best iterate when the residual exceeds
            ``safeguard`` times the best so far.
        lr: Adam learning rate for ``optimize``.

    Raises:
        ValueError: wrong shapes, non-float or non-finite actions, a cond batch that does not
            match, an unknown method or ``iters < 1``.
    """
    _validate(decoder, actions, cond, method, iters)
    iters = int(iters)
    conv_tol = DEFAULT_TOL if tol is None else float(tol)
    B, K = actions.shape[0], decoder.num_steps
    start = time.perf_counter()
    curve: list[float] = []
    if method == "optimize":
        noise, nfe, curve = _invert_optimize(decoder, actions, cond, iters, lr)
        residuals = torch.full((B, K), math.nan, dtype=actions.dtype, device=actions.device)
        contraction = residuals.clone()
    else:
        with torch.no_grad():
            noise, residuals, contraction, nfe, solved = _invert_stepwise(
                decoder,
                actions,
                cond,
                iters,
                tol,
                conv_tol,
                memory=memory if method == "anderson" else 0,
                warm_start=warm_start and method == "anderson",
                safeguard=safeguard,
            )
    seconds = time.perf_counter() - start
    with torch.no_grad():
        recon = decoder.decode(noise, cond)
        recon_mse = (recon - actions).pow(2).flatten(1).mean(1)
        finite = torch.isfinite(noise).flatten(1).all(1) & torch.isfinite(recon_mse)
        if method == "optimize":
            scale = 1 + actions.flatten(1).pow(2).mean(1).sqrt()
            converged = finite & (recon_mse.sqrt() <= conv_tol * scale)
        else:
            contracts = ~(contraction >= 1.0).any(1)  # NaN (unmeasured) counts as contracting
            converged = finite & solved & contracts
    return InversionResult(
        noise=noise,
        recon_mse=recon_mse,
        nfe=nfe,
        converged=converged,
        seconds=seconds,
        step_residuals=residuals,
        step_contraction=contraction,
        method=method,
        iters=iters,
        tol=tol,
        loss_curve=curve,
    )
