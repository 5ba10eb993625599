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
    return torch.nan_to_num(x.pow(2).mean(1).sqrt(), nan=math.inf)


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
    """``g_y(x) = y - dt * v(x, t, cond)`` for one Euler step, on all rows or a subset ``idx``."""

    def __init__(self, decoder: FlowDecoder, y: torch.Tensor, t: float, dt: float, cond: Any, shape):
        self.decoder, self.y, self.t, self.dt, self.cond, self.shape = decoder, y, t, dt, cond, shape

    def __call__(self, x: torch.Tensor, idx: torch.Tensor | slice) -> torch.Tensor:
        cond = self.cond if isinstance(idx, slice) else index_cond(self.cond, idx)
        v = self.decoder.velocity_at(x.view(-1, *self.shape), self.t, cond).reshape(x.shape[0], -1)
        return self.y[idx] - self.dt * v


class _Active:
    """The rows still iterating: a full slice (cheap views) until early stopping removes some."""

    def __init__(self, n: int, device: torch.device) -> None:
        self.mask = torch.ones(n, dtype=torch.bool, device=device)
        self.idx: torch.Tensor | slice = slice(None)

    def drop(self, done: torch.Tensor) -> None:
        """Remove the rows of the current index where ``done`` is True."""
        if bool(done.any()):
            self.mask[self.idx] = ~done
            self.idx = self.mask.nonzero().flatten()

    @property
    def empty(self) -> bool:
        return not isinstance(self.idx, slice) and self.idx.numel() == 0


@dataclass
class _StepOut:
    """One step's solution ``x (B, N)`` and per-row residual, contraction estimate and nfe."""

    x: torch.Tensor
    residual: torch.Tensor
    contraction: torch.Tensor
    nfe: torch.Tensor


def _solve_fixed_point(gmap: _StepMap, x0: torch.Tensor, iters: int, tol: float | None) -> _StepOut:
    """The paper's iteration ``x <- g_y(x)`` (M = ``iters``), returning ``x^(M)``.

    The residual of ``x^(m)`` is ``|x^(m+1) - x^(m)|``; the secant ratio of two successive plain
    iterates is ``r_m / r_{m-1}``, so the contraction estimate costs nothing extra.
    """
    B = x0.shape[0]
    x = x0.clone()
    resid = torch.full((B,), math.inf, dtype=x.dtype, device=x.device)
    contraction = torch.full_like(resid, math.nan)
    nfe = torch.zeros(B, dtype=torch.long, device=x.device)
    floor = 100 * torch.finfo(x.dtype).eps * (1 + _rms(gmap.y))
    stop = None if tol is None else tol * (1 + _rms(gmap.y))
    act = _Active(B, x.device)
    for m in range(iters):
        idx = act.idx
        g = gmap(x[idx], idx)
        r = _rms(g - x[idx])
        nfe[idx] += 1
        if m > 0:
            prev = resid[idx]
            ratio = torch.where(prev > floor[idx], r / prev, torch.nan)
            contraction[idx] = torch.fmax(contraction[idx], torch.where(torch.isfinite(r), ratio, torch.inf))
        x[idx], resid[idx] = g, r
        if stop is not None:
            act.drop(r <= stop[idx])
            if act.empty:
                break
    return _StepOut(x, resid, contraction, nfe)


def _anderson_next(
    Fa: torch.Tensor,
    Ga: torch.Tensor,
    g: torch.Tensor,
    use: torch.Tensor,
    slot: int,
    eye: torch.Tensor,
    best: torch.Tensor,
    restart: torch.Tensor,
) -> torch.Tensor:
    """The next Anderson iterate ``(b, N)`` from the ring ``Fa, Ga: (b, L, N)``.

    ``use: (b, L)`` marks the past pairs to combine (never the newest, at ``slot``). Uses Gram
    identities so that no ``(b, L, N)`` difference tensor is formed:
    ``dF_i . dF_j = F_i.F_j - F_i.f - F_j.f + f.f`` with ``f = Fa[:, slot]``, so one batched matmul
    gives every dot product. Rows with ``restart`` (or a non-finite proposal) take ``best``.
    """
    FF = (Fa @ Fa.transpose(1, 2)).double()
    Ff, ff = FF[:, :, slot], FF[:, slot, slot]
    w = use.double()
    rhs = (Ff - ff[:, None]) * w
    gram = (FF - Ff[:, :, None] - Ff[:, None, :] + ff[:, None, None]) * (w[:, :, None] * w[:, None, :])
    lam = 1e-10 * gram.diagonal(dim1=1, dim2=2).sum(-1).clamp_min(1e-300)
    gamma = torch.linalg.solve(gram + lam[:, None, None] * eye, rhs.unsqueeze(-1)).squeeze(-1)
    gamma = (gamma * w).to(g.dtype)
    # x_next = g - sum_i gamma_i (G_i - g) = (1 + sum gamma) g - gamma @ G
    prop = (1 + gamma.sum(1, keepdim=True)) * g - (gamma.unsqueeze(1) @ Ga).squeeze(1)
    fallback = restart | ~torch.isfinite(prop.sum(1))
    return torch.where(fallback[:, None], best, prop)


def _solve_anderson(
    gmap: _StepMap, x0: torch.Tensor, iters: int, tol: float | None, memory: int, safeguard: float
) -> _StepOut:
    """Safeguarded Anderson acceleration (type II, ``memory`` past pairs) of ``x <- g_y(x)``.

    History is a ring of the last ``memory + 1`` pairs ``(f_j = g(x_j) - x_j, g(x_j))``; the next
    iterate is ``g - dG @ gamma`` with ``gamma = argmin |f - dF @ gamma|`` and ``dF_j = f_j - f``,
    ``dG_j = g_j - g`` relative to the newest pair. A residual above ``safeguard`` x the best so far
    drops the history and restarts with a plain step from the best point. Returns ``g(x_best)``.
    """
    B, N = x0.shape
    dev, dty = x0.device, x0.dtype
    L = memory + 1
    x = x0.clone()
    best = x0.clone()  # g(x_best)
    resid = torch.full((B,), math.inf, dtype=dty, device=dev)
    contraction = torch.full_like(resid, math.nan)
    nfe = torch.zeros(B, dtype=torch.long, device=dev)
    Fh = torch.zeros(B, L, N, dtype=dty, device=dev)
    Gh = torch.zeros_like(Fh)
    valid = torch.zeros(B, L, dtype=torch.bool, device=dev)
    y_scale = 1 + _rms(gmap.y)
    floor = 100 * torch.finfo(dty).eps * y_scale
    stop = None if tol is None else tol * y_scale
    eye = torch.eye(L, dtype=torch.float64, device=dev)
    others = ~torch.eye(L, dtype=torch.bool, device=dev)  # others[j]: every slot but j
    act = _Active(B, dev)
    for m in range(iters):
        idx = act.idx
        xa = x[idx]
        g = gmap(xa, idx)
        f = g - xa
        r = _rms(f)
        nfe[idx] += 1
        slot, prev = m % L, (m - 1) % L
        if m > 0:
            # Secant ratio against the previous evaluation (the contraction actually observed).
            dx = _rms(xa - (Gh[idx, prev] - Fh[idx, prev]))
            ratio = torch.where(dx > floor[idx], _rms(g - Gh[idx, prev]) / dx, torch.nan)
            contraction[idx] = torch.fmax(contraction[idx], torch.where(torch.isfinite(r), ratio, torch.inf))
        r_best = resid[idx]
        improved = r < r_best
        restart = ~improved & (r > safeguard * r_best)
        resid[idx] = torch.where(improved, r, r_best)
        best[idx] = torch.where(improved[:, None], g, best[idx])
        Fh[idx, slot], Gh[idx, slot] = f, g
        v = valid[idx]
        v[:, slot] = torch.isfinite(r)
        v[restart] = False
        valid[idx] = v
        if m == 0:  # no other pair yet: the plain step
            x[idx] = g
        else:
            x[idx] = _anderson_next(Fh[idx], Gh[idx], g, v & others[slot], slot, eye, best[idx], restart)
        if stop is not None:
            act.drop(resid[idx] <= stop[idx])
            if act.empty:
                break
    return _StepOut(best, resid, contraction, nfe)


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
        if memory > 0:
            out = _solve_anderson(gmap, x0, iters, tol, memory, safeguard)
        else:
            out = _solve_fixed_point(gmap, x0, iters, tol)
        x = out.x
        residuals[:, k], contraction[:, k] = out.residual, out.contraction
        nfe += out.nfe
        solved &= out.residual <= conv_tol * (1 + _rms(y))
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


def _judge(
    decoder: FlowDecoder,
    noise: torch.Tensor,
    actions: torch.Tensor,
    cond: Any,
    conv_tol: float,
    stepwise: tuple[torch.Tensor, torch.Tensor] | None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(recon_mse (B,), converged (B,))`` of a solve (the module docstring's rule). ``stepwise``:
    ``(solved, step_contraction)`` of a stepwise solver; ``None`` for ``optimize``, judged on the
    decoded reconstruction alone."""
    with torch.no_grad():
        recon_mse = (decoder.decode(noise, cond) - actions).pow(2).flatten(1).mean(1)
        finite = torch.isfinite(noise).flatten(1).all(1) & torch.isfinite(recon_mse)
        if stepwise is None:
            scale = 1 + actions.flatten(1).pow(2).mean(1).sqrt()
            return recon_mse, finite & (recon_mse.sqrt() <= conv_tol * scale)
        solved, contraction = stepwise
        contracts = ~(contraction >= 1.0).any(1)  # NaN (unmeasured) counts as contracting
        return recon_mse, finite & solved & contracts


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
        # inference_mode trims per-op overhead (the solvers are small-op bound on CPU); the
        # outputs are cloned so callers get ordinary tensors usable as training targets.
        with torch.inference_mode():
            outs = _invert_stepwise(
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
        noise, residuals, contraction, nfe, solved = (o.clone() for o in outs)
    seconds = time.perf_counter() - start
    recon_mse, converged = _judge(decoder, noise, actions, cond, conv_tol,
                                  None if method == "optimize" else (solved, contraction))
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


def concat_results(results: list[InversionResult]) -> InversionResult:
    """One :class:`InversionResult` for the samples of ``results`` (solved with the same settings),
    in order; ``seconds`` is the sum of their solve times."""
    if not results:
        raise ValueError("no inversion results to concatenate")
    first = results[0]
    if any((r.method, r.iters, r.tol) != (first.method, first.iters, first.tol) for r in results):
        raise ValueError("cannot concatenate inversion results of different solver settings")

    def cat(name: str) -> torch.Tensor:
        return torch.cat([getattr(r, name) for r in results])

    return InversionResult(
        noise=cat("noise"), recon_mse=cat("recon_mse"), nfe=cat("nfe"), converged=cat("converged"),
        seconds=sum(r.seconds for r in results), step_residuals=cat("step_residuals"),
        step_contraction=cat("step_contraction"), method=first.method, iters=first.iters, tol=first.tol,
    )


def invert_batched(
    decoder: FlowDecoder,
    actions: torch.Tensor,
    cond: Any,
    *,
    batch_size: int | None = None,
    repeats: int = 1,
    **solver: Any,
) -> InversionResult:
    """:func:`invert` over ``actions: (N, H, A)`` in batches of ``batch_size`` (all at once if
    None; 1 is the online setting), each solve repeated ``repeats`` times keeping the fastest wall
    time (the solvers are deterministic: on a shared machine the minimum is the least disturbed
    measurement). ``solver``: :func:`invert`'s settings (``method``, ``iters``, ``tol``, ...).
    This is the one solver sweep of the inversion benchmark and of Table 3."""
    n = actions.shape[0]
    step = n if batch_size is None else int(batch_size)
    if step < 1 or repeats < 1:
        raise ValueError(f"batch_size and repeats must be >= 1, got {batch_size} and {repeats}")
    parts = []
    for lo in range(0, n, step):
        idx = torch.arange(lo, min(lo + step, n))
        a, c = actions[idx], index_cond(cond, idx)
        parts.append(min((invert(decoder, a, c, **solver) for _ in range(repeats)), key=lambda r: r.seconds))
    return concat_results(parts)
