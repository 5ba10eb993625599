import pytest
import torch

from tests.flow.conftest import A, D, H
from unisteer.flow import FlowDecoder, invert, pi0_time_grid

STEPWISE = [("fixed_point", 16), ("anderson", 8)]


@pytest.mark.parametrize("method,iters", STEPWISE + [("optimize", 300)])
@pytest.mark.parametrize("field_name", ["random_field", "trained_field"])
def test_round_trip(request, field_name, method, iters):
    field = request.getfixturevalue(field_name)
    dec = FlowDecoder(field, num_steps=10)
    g = torch.Generator().manual_seed(3)
    z, cond = torch.randn(16, H, A, generator=g), torch.randn(16, D, generator=g)
    a = dec.decode(z, cond)
    res = invert(dec, a, cond, method=method, iters=iters)
    assert res.noise.shape == (16, H, A)
    assert res.recon_mse.shape == (16,) and res.converged.shape == (16,)
    if method == "optimize":
        # The baseline is slow but must make real progress from z = 0.
        assert res.loss_curve[-1] < 0.01 * res.loss_curve[0]
        assert res.recon_mse.max() < 2e-3, res.recon_mse.max()
    else:
        assert res.recon_mse.max() < 1e-8, res.recon_mse.max()
        torch.testing.assert_close(dec.decode(res.noise, cond), a, atol=1e-3, rtol=0)
        assert res.converged.all()
        assert (res.noise - z).pow(2).mean() < 1e-8
    assert res.seconds > 0 and (res.nfe > 0).all()


def test_fixed_point_is_exactly_the_papers_iteration(trained_field):
    dec = FlowDecoder(trained_field, num_steps=3)
    cond = torch.randn(2, D)
    a = dec.decode(torch.randn(2, H, A), cond)
    M = 4
    y = a.clone()
    for k in reversed(range(3)):
        t, dt = dec.step_times()[k]
        x = y.clone()
        for _ in range(M):
            x = y - dt * trained_field(x, torch.full((2,), t), cond)
        y = x
    res = invert(dec, a, cond, method="fixed_point", iters=M)
    torch.testing.assert_close(res.noise, y, atol=1e-6, rtol=0)
    assert (res.nfe == 3 * M).all()


def test_anderson_beats_fixed_point_at_equal_nfe(trained_field):
    dec = FlowDecoder(trained_field, num_steps=10)
    g = torch.Generator().manual_seed(5)
    cond = torch.randn(64, D, generator=g)
    a = dec.decode(torch.randn(64, H, A, generator=g), cond)
    fp = invert(dec, a, cond, method="fixed_point", iters=4)
    aa = invert(dec, a, cond, method="anderson", iters=4)
    assert torch.equal(fp.nfe, aa.nfe)
    assert aa.recon_mse.median() < fp.recon_mse.median()


def test_both_time_conventions_give_the_same_round_trip(trained_field):
    paper = FlowDecoder(trained_field, num_steps=10)
    pi0 = FlowDecoder(lambda x, tau, c: -trained_field(x, 1 - tau, c), time_grid=pi0_time_grid(10))
    cond = torch.randn(8, D)
    a = paper.decode(torch.randn(8, H, A), cond)
    for method in ("fixed_point", "anderson"):
        r1 = invert(paper, a, cond, method=method, iters=8)
        r2 = invert(pi0, a, cond, method=method, iters=8)
        torch.testing.assert_close(r1.noise, r2.noise, atol=1e-5, rtol=0)
        assert r2.converged.all() and r2.recon_mse.max() < 1e-8


@pytest.mark.parametrize("method", ["fixed_point", "anderson"])
def test_non_contracting_step_is_not_converged(method):
    # v = -c x with dt * c = 1.5 > 1: plain iteration diverges and no solver may claim success.
    dec = FlowDecoder(lambda x, t, c: -15.0 * x, num_steps=10)
    a = torch.randn(4, H, A)
    res = invert(dec, a, None, method=method, iters=16)
    assert not res.converged.any()
    assert (res.step_contraction.nan_to_num(0).amax(1) >= 1).all()


def test_oscillating_field_is_not_converged():
    # dt * L = 1.2 on a bounded, non-monotone field: the step map x + dt v(x) is not invertible.
    dec = FlowDecoder(lambda x, t, c: 12.0 * torch.sin(x), num_steps=10)
    res = invert(dec, torch.randn(8, H, A) * 3, None, method="anderson", iters=16)
    assert not res.converged.any()


def test_nan_from_the_field_is_not_converged():
    dec = FlowDecoder(lambda x, t, c: torch.where(x.abs() > 0.5, torch.nan, x), num_steps=2)
    res = invert(dec, torch.ones(2, H, A), None, method="fixed_point", iters=4)
    assert not res.converged.any()


def test_early_stopping_saves_evaluations(trained_field):
    dec = FlowDecoder(trained_field, num_steps=10)
    cond = torch.randn(32, D)
    a = dec.decode(torch.randn(32, H, A), cond)
    full = invert(dec, a, cond, method="anderson", iters=16)
    early = invert(dec, a, cond, method="anderson", iters=16, tol=1e-5)
    assert early.nfe.sum() < full.nfe.sum()
    assert early.converged.all() and early.recon_mse.max() < 1e-7


def test_noise_statistics_show_out_of_reach_targets(trained_field):
    dec = FlowDecoder(trained_field, num_steps=10)
    cond = torch.randn(16, D)
    a = dec.decode(torch.randn(16, H, A) * 3.0, cond)
    res = invert(dec, a, cond)
    assert res.noise_rms.mean() > 2.0
    assert (res.fraction_beyond(1.0) > 0.2).all()
    s = res.summary(bound=1.0)
    assert s["inversion/fraction_beyond_bound"] > 0.2


def test_float64_inversion(trained_field):
    f64 = type(trained_field)(seed=1)
    f64.load_state_dict(trained_field.state_dict())
    f64 = f64.double()
    dec = FlowDecoder(f64)
    cond = torch.randn(4, D, dtype=torch.float64)
    a = dec.decode(torch.randn(4, H, A, dtype=torch.float64), cond)
    res = invert(dec, a, cond, iters=8)
    assert res.noise.dtype == torch.float64 and res.recon_mse.max() < 1e-14


@pytest.mark.parametrize(
    "actions,cond,kwargs,match",
    [
        (torch.randn(H, A), torch.randn(1, D), {}, "shape"),
        (torch.full((2, H, A), float("nan")), torch.randn(2, D), {}, "NaN"),
        (torch.full((2, H, A), float("inf")), torch.randn(2, D), {}, "NaN or inf"),
        (torch.randn(2, H, A), torch.randn(3, D), {}, "batch"),
        (torch.randn(2, H, A), {"x": torch.randn(3, D)}, {}, "batch"),
        (torch.randn(2, H, A), torch.randn(2, D), {"method": "newton"}, "unknown"),
        (torch.randn(2, H, A), torch.randn(2, D), {"iters": 0}, "iters"),
        (torch.zeros(2, H, A, dtype=torch.long), torch.randn(2, D), {}, "floating"),
        ([[0.0]], torch.randn(2, D), {}, "Tensor"),
    ],
)
def test_bad_input_raises(random_field, actions, cond, kwargs, match):
    with pytest.raises(ValueError, match=match):
        invert(FlowDecoder(random_field), actions, cond, **kwargs)


def test_project_to_bound_is_reachable_and_better_than_clamping(trained_field):
    from unisteer.flow import project_to_bound

    dec = FlowDecoder(trained_field, num_steps=10)
    cond = torch.randn(8, D)
    a = dec.decode(torch.randn(8, H, A) * 1.5, cond)  # needs noise beyond 1.0
    z = invert(dec, a, cond).noise
    b = 1.0
    clamped_mse = (dec.decode(z.clamp(-0.98 * b, 0.98 * b), cond) - a).pow(2).flatten(1).mean(1)
    zp, mse = project_to_bound(dec, z, a, cond, b, steps=60)
    assert zp.abs().max() <= 0.98 * b + 1e-6
    assert (mse <= clamped_mse + 1e-9).all() and mse.mean() < 0.7 * clamped_mse.mean()
    torch.testing.assert_close(mse, (dec.decode(zp, cond) - a).pow(2).flatten(1).mean(1))
    # Targets already inside the box are returned unchanged.
    inside = z.clamp(-0.5, 0.5)
    a_in = dec.decode(inside, cond)
    zi, mi = project_to_bound(dec, inside, a_in, cond, b)
    assert torch.equal(zi, inside) and mi.max() < 1e-10


def test_fit_tied_noise_is_in_bound_exactly_measured_and_improves_on_its_start(trained_field):
    from unisteer.flow import fit_tied_noise

    dec = FlowDecoder(trained_field, num_steps=10)
    cond = torch.randn(6, D)
    a = dec.decode(torch.randn(6, H, A), cond)  # a general chunk: no single row reproduces it
    z = invert(dec, a, cond).noise
    b = 1.5
    rows, mse = fit_tied_noise(dec, z, a, cond, b, steps=40)
    assert rows.shape == (6, 1, A) and rows.abs().max() <= 0.98 * b + 1e-6
    torch.testing.assert_close(mse, (dec.decode(rows.expand(-1, H, -1), cond) - a).pow(2).flatten(1).mean(1))
    start, start_mse = fit_tied_noise(dec, z, a, cond, b, steps=0)
    torch.testing.assert_close(start, z.mean(1, keepdim=True).clamp(-0.98 * b, 0.98 * b))
    assert (mse <= start_mse + 1e-9).all() and mse.mean() < start_mse.mean()
    # A chunk that a tied row does produce is recovered almost exactly.
    row = 0.5 * torch.randn(6, 1, A)
    a_tied = dec.decode(row.expand(-1, H, -1), cond)
    _, mse_tied = fit_tied_noise(dec, invert(dec, a_tied, cond).noise, a_tied, cond, b, steps=40)
    assert mse_tied.max() < 1e-4


def test_the_batched_sweep_matches_one_solve_per_sample(random_field):
    from unisteer.flow import invert_batched

    dec = FlowDecoder(random_field, num_steps=5)
    g = torch.Generator().manual_seed(11)
    z, cond = torch.randn(5, H, A, generator=g), torch.randn(5, D, generator=g)
    a = dec.decode(z, cond)
    singles = [invert(dec, a[i : i + 1], cond[i : i + 1], method="fixed_point", iters=6) for i in range(5)]
    res = invert_batched(dec, a, cond, batch_size=2, repeats=2, method="fixed_point", iters=6)
    torch.testing.assert_close(res.noise, torch.cat([r.noise for r in singles]), atol=1e-6, rtol=0)
    assert res.nfe.tolist() == [6 * 5] * 5 and res.recon_mse.shape == (5,)
    assert res.seconds > 0 and (res.method, res.iters) == ("fixed_point", 6)
    assert res.summary()["inversion/seconds_per_sample"] == pytest.approx(res.seconds / 5)
    with pytest.raises(ValueError, match="batch_size"):
        invert_batched(dec, a, cond, batch_size=0, method="fixed_point", iters=6)


def test_regularised_target_trades_action_error_for_a_smaller_noise(trained_field):
    """``regularised_target``: in the box, its MSE measured exactly; a larger ``lam`` gives a
    smaller noise and a larger action error; with ``lam = 0`` it reproduces an in-reach chunk (all
    but a few per cent of the start's error gone); the
    second start (the exact inverse) never leaves a row with a worse objective than without it."""
    from unisteer.flow import regularised_target

    dec = FlowDecoder(trained_field, num_steps=10)
    g = torch.Generator().manual_seed(0)  # not the global RNG: its state depends on the test order
    cond = torch.randn(8, D, generator=g)
    a = dec.decode(torch.randn(8, H, A, generator=g), cond)
    b = 2.0
    z_lo, mse_lo = regularised_target(dec, a, cond, b, lam=1e-3, steps=80)
    z_hi, mse_hi = regularised_target(dec, a, cond, b, lam=1e-1, steps=80)
    assert z_lo.abs().max() <= 0.98 * b + 1e-6 and z_hi.abs().max() <= 0.98 * b + 1e-6
    torch.testing.assert_close(mse_lo, (dec.decode(z_lo, cond) - a).pow(2).flatten(1).mean(1))
    assert z_hi.pow(2).mean() < z_lo.pow(2).mean() and mse_hi.mean() > mse_lo.mean()
    _, mse_free = regularised_target(dec, a, cond, b, lam=0.0, steps=150)
    mse_zero = (dec.decode(torch.zeros_like(z_lo), cond) - a).pow(2).flatten(1).mean(1)  # the start's
    # lam = 0 removes almost all of the start's error on every row (measured over 8 seeds of these
    # inputs: at most 1.2 % of it left on any row; an absolute bound of 1e-3 sat at the median and
    # failed in a fresh clone, where the test order left the global RNG in another state)
    assert (mse_free / mse_zero).max() < 0.03 and mse_free.median() < mse_lo.median()
    # Two starts: the objective of each row is no worse than the search from z_ref alone.
    exact = invert(dec, a, cond).noise
    z_two, _ = regularised_target(dec, a, cond, b, lam=1e-2, steps=40, start=exact)
    z_one, _ = regularised_target(dec, a, cond, b, lam=1e-2, steps=40)

    def objective(z):
        return (dec.decode(z, cond) - a).pow(2).flatten(1).mean(1) + 1e-2 * z.pow(2).flatten(1).mean(1)

    assert (objective(z_two) <= objective(z_one) + 1e-7).all()
    # Weights: a zero-weight dimension is left to the penalty (pulled to z_ref's decode).
    w = torch.ones(A)
    w[0] = 0.0
    z_w, _ = regularised_target(dec, a, cond, b, lam=1e-2, weights=w, steps=80)
    err_w = (dec.decode(z_w, cond) - a).pow(2)
    err = (dec.decode(z_lo, cond) - a).pow(2)
    assert err_w[..., 1:].mean() < 2 * err[..., 1:].mean() + 1e-4
    assert err_w[..., 0].mean() > err[..., 0].mean()
    with pytest.raises(ValueError, match="weights"):
        regularised_target(dec, a, cond, b, weights=torch.ones(A + 1))
    with pytest.raises(ValueError, match="lam"):
        regularised_target(dec, a, cond, b, lam=-1.0)
