"""The inversion benchmark (the paper's Table 3 on a synthetic policy).

    OMP_NUM_THREADS=1 python benchmarks/inversion.py [--quick] --json docs/results/inversion.json \
        --md docs/results/inversion.md

For each solver and M in {4, 8, 16, 32} it measures time per sample, velocity evaluations (NFE),
mean / median / P90 reconstruction MSE, noise RMS, the fraction of noise entries beyond 2.5 and the
fraction converged, on two kinds of targets for the same trained policy:

* ``in_range``: chunks decoded from ``z ~ N(0, I)`` (the policy could produce them);
* ``correction``: another state's chunk paired with this state (a correction the policy would not
  produce here), the regime of human takeovers.

and at batch sizes 1 and 256. A third section runs plain and accelerated iteration on a stiffened
field (the trained velocity scaled until ``|dt| L`` approaches 1) to check the safeguard: the
accelerated solver must never return a worse answer labelled converged.

All MSEs are in the decoder's (normalised) action units.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from machine import cpu_model  # beside this script
from unisteer.errors import positive_int, writable_file
from unisteer.flow import FlowDecoder, InversionResult, invert, invert_batched
from unisteer.policies import FlowMatchingPolicy, presets, train_policy
from unisteer.policies.synthetic import make_synthetic_chunks

SOLVERS: dict[str, dict[str, Any]] = {
    "fixed_point": {"method": "fixed_point"},  # the paper's iteration
    "anderson": {"method": "anderson"},  # accelerated, exactly M evaluations per step
    "anderson_tol": {"method": "anderson", "tol": 1e-6},  # accelerated, M is a cap (early stop)
    "optimize": {"method": "optimize"},  # Adam on z through the decoder, M Adam steps
}
ITERS = (4, 8, 16, 32)
ROUNDOFF = 1e-12
"""MSE (normalised units) below which float32 decodes differ only by round-off."""


@dataclass(frozen=True)
class BenchConfig:
    """Sizes of one benchmark run (``quick`` for ``make demo`` and CI, ``full`` for the record)."""

    batch: int = 256
    single_samples: int = 16  # samples inverted one at a time for the batch-1 timings
    train_steps: int = 3000
    train_pairs: int = 8192
    state_dim: int = 32
    stiff_scales: tuple[float, ...] = (1.0, 2.0, 3.0, 4.0)
    # Policy presets to benchmark: velocity cost sets how much solver bookkeeping matters.
    presets: tuple[str, ...] = ("cpu", "default")
    repeats: int = 3  # timings keep the fastest of this many identical solves
    seed: int = 0


QUICK = BenchConfig(
    batch=64,
    single_samples=4,
    train_steps=600,
    train_pairs=4096,
    stiff_scales=(1.0, 3.0),
    presets=("cpu",),
    repeats=1,
)
FULL = BenchConfig()


def trained_policy(cfg: BenchConfig, cache_dir: Path | None, preset: str = "cpu", *, progress: bool = True):
    """A :class:`FlowMatchingPolicy` of ``preset`` fitted on synthetic chunks (cached on disk)."""
    path = None
    if cache_dir is not None:
        name = f"synthetic_{preset}_d{cfg.state_dim}_n{cfg.train_pairs}_s{cfg.train_steps}_seed{cfg.seed}"
        path = Path(cache_dir) / name
        if (path / "config.json").exists():
            try:
                return FlowMatchingPolicy.load(path)
            except ValueError as err:  # written by an older version of the policy: retrain
                print(f"note: retraining the cached benchmark policy ({err})")
    data = make_synthetic_chunks(cfg.train_pairs, state_dim=cfg.state_dim, seed=cfg.seed)
    policy = FlowMatchingPolicy(presets.get(preset, state_dim=cfg.state_dim), seed=cfg.seed)
    train_policy(policy, data.states, data.actions, steps=cfg.train_steps, seed=cfg.seed, progress=progress)
    if path is not None:
        policy.save(path)
    return policy


def _targets(policy, cfg: BenchConfig) -> dict[str, tuple[torch.Tensor, torch.Tensor]]:
    """``{regime: (cond (B, C), actions (B, H, A) normalised)}`` for held-out states."""
    data = make_synthetic_chunks(cfg.batch, state_dim=cfg.state_dim, seed=cfg.seed + 1000)
    dec = policy.decoder()
    g = torch.Generator().manual_seed(cfg.seed + 1)
    cond = dec.encode({"state": torch.as_tensor(data.states)})
    z = torch.randn((cfg.batch, policy.config.horizon, policy.config.action_dim), generator=g)
    in_range = dec.decode(z, cond)
    other = torch.roll(torch.as_tensor(data.actions), shifts=1, dims=0)  # another state's chunk
    correction = policy.normalize_actions(other)
    return {"in_range": (cond, in_range), "correction": (cond, correction)}


ROW_KEYS = {
    "nfe_per_sample": "inversion/nfe_mean",
    "seconds_per_sample": "inversion/seconds_per_sample",
    "mse_mean": "inversion/recon_mse_mean",
    "mse_median": "inversion/recon_mse_median",
    "mse_p90": "inversion/recon_mse_p90",
    "noise_rms": "inversion/noise_rms_mean",
    "frac_beyond_2.5": "inversion/fraction_beyond_2.5",
    "converged": "inversion/converged_fraction",
}
"""The benchmark's row keys, from :meth:`InversionResult.summary`."""


def _row(res: InversionResult, **keys: Any) -> dict[str, Any]:
    summary = res.summary()
    return {**keys, **{k: summary[v] for k, v in ROW_KEYS.items()}}


def _run_solver(
    dec: FlowDecoder, cond, actions, solver: str, iters: int, batch1: int, repeats: int
) -> list[dict]:
    """The whole batch at once, then the first ``batch1`` samples one at a time."""
    kw = {**SOLVERS[solver], "iters": iters}
    big = invert_batched(dec, actions, cond, repeats=repeats, **kw)
    idx = torch.arange(batch1)
    single = invert_batched(dec, actions[idx], cond[idx], batch_size=1, repeats=repeats, **kw)
    return [_row(big, method=solver, M=iters, batch=actions.shape[0]),
            _row(single, method=solver, M=iters, batch=1)]


def _stiff_section(policy, cond, actions, scales, iters=(8, 16)) -> list[dict]:
    """Plain vs accelerated iteration on ``s * v``: count wrong answers labelled converged."""
    rows = []
    for s in scales:
        K = policy.config.num_steps
        dec = FlowDecoder(lambda x, t, c, s=s: s * policy.velocity(x, t, c), num_steps=K)
        with torch.no_grad():
            # In-range targets for the stiffened field itself, so an exact inverse exists.
            g = torch.Generator().manual_seed(7)
            z = torch.randn(actions.shape, generator=g)
            a = dec.decode(z, cond)
        for M in iters:
            fp = invert(dec, a, cond, method="fixed_point", iters=M)
            aa = invert(dec, a, cond, method="anderson", iters=M)
            worse = aa.converged & (aa.recon_mse > fp.recon_mse) & (aa.recon_mse > 1e-8)
            rows.append(
                {
                    "scale": s,
                    "M": M,
                    "max_observed_contraction": float(fp.step_contraction.nan_to_num(0).max()),
                    "fp_converged": float(fp.converged.double().mean()),
                    "aa_converged": float(aa.converged.double().mean()),
                    "fp_mse_median": float(fp.recon_mse.double().median()),
                    "aa_mse_median": float(aa.recon_mse.double().median()),
                    "aa_worse_but_labelled_converged": int(worse.sum()),
                    "aa_converged_with_mse_above_1e-6": int((aa.converged & (aa.recon_mse > 1e-6)).sum()),
                }
            )
    return rows


def _targets_check(rows: list[dict]) -> dict[str, Any]:
    """The issue's targets, evaluated on the measured rows (reported, never asserted)."""

    def get(method, M, regime="in_range", batch=256):
        for r in rows:
            if (r["method"], r["M"], r["regime"], r["batch"]) == (method, M, regime, batch):
                return r
        return None

    big = max(r["batch"] for r in rows)
    fp16 = get("fixed_point", 16, batch=big)
    out: dict[str, Any] = {"fixed_point_M16_in_range_median_mse": fp16["mse_median"]}
    out["fixed_point_M16_median_le_1e-4"] = fp16["mse_median"] <= 1e-4
    lower = {}
    for regime in ("in_range", "correction"):
        for M in ITERS:
            fp, aa = get("fixed_point", M, regime, big), get("anderson", M, regime, big)
            lower[f"{regime}_M{M}"] = {s: aa[s] < fp[s] for s in ("mse_median", "mse_mean", "mse_p90")}
    out["anderson_lower_median_error_at_equal_nfe"] = lower
    # For each accelerated variant and statistic: the smallest M whose error reaches fixed point
    # M=16's, and the NFE and wall-time ratios against it (batch 256 and batch 1).
    # Errors below ROUNDOFF are float32 round-off (eps^2 ~ 1.4e-14, accumulated over K steps):
    # there "reaching" fixed point's error is decided by rounding, not by the solver.
    reach: dict[str, Any] = {}
    for solver in ("anderson", "anderson_tol"):
        for stat in ("mse_median", "mse_mean", "mse_p90"):
            level = max(fp16[stat], ROUNDOFF)
            hit = [M for M in ITERS if get(solver, M, batch=big)[stat] <= level]
            if not hit:
                reach[f"{solver}/{stat}"] = None
                continue
            aa, aa1 = get(solver, hit[0], batch=big), get(solver, hit[0], batch=1)
            fp1 = get("fixed_point", 16, batch=1)
            reach[f"{solver}/{stat}"] = {
                "M": hit[0],
                "level": level,
                "nfe_ratio": aa["nfe_per_sample"] / fp16["nfe_per_sample"],
                "time_ratio_batch_big": aa["seconds_per_sample"] / fp16["seconds_per_sample"],
                "time_ratio_batch_1": aa1["seconds_per_sample"] / fp1["seconds_per_sample"],
            }
    out["reach_fixed_point_M16_in_range"] = reach
    eight = [
        r
        for r in rows
        if r["method"] == "anderson"
        and r["regime"] == "in_range"
        and r["batch"] == big
        and r["nfe_per_sample"] <= 8 * 10 + 1e-9
    ]
    out["anderson_best_in_range_median_at_le_8_per_step"] = (
        min(r["mse_median"] for r in eight) if eight else None
    )
    return out


def run(cfg: BenchConfig, *, cache_dir: Path | None = None, progress: bool = True) -> dict[str, Any]:
    """Run the whole benchmark; returns a JSON-serialisable dict (rows, stiff rows, targets)."""
    from tqdm.auto import tqdm

    torch.manual_seed(cfg.seed)
    t0 = time.perf_counter()
    rows: list[dict] = []
    stiff: list[dict] = []
    policies: dict[str, Any] = {}
    targets_by_policy: dict[str, Any] = {}
    for preset in cfg.presets:
        policy = trained_policy(cfg, cache_dir, preset, progress=progress)
        dec = policy.decoder()
        policies[preset] = {
            "velocity_hidden": list(policy.config.velocity_hidden),
            "parameters": sum(p.numel() for p in policy.parameters()),
            "num_steps": policy.config.num_steps,
            "horizon": policy.config.horizon,
            "action_dim": policy.config.action_dim,
            "data": "synthetic chunks",
        }
        targets = _targets(policy, cfg)
        plan = [(regime, solver, M) for regime in targets for solver in SOLVERS for M in ITERS]
        mine = []
        for regime, solver, M in tqdm(plan, desc=f"inversion bench ({preset})", disable=not progress):
            cond, actions = targets[regime]
            for row in _run_solver(dec, cond, actions, solver, M, cfg.single_samples, cfg.repeats):
                mine.append({"policy": preset, "regime": regime, **row})
        rows += mine
        stiff_rows = _stiff_section(policy, *targets["in_range"], cfg.stiff_scales)
        stiff += [{"policy": preset, **r} for r in stiff_rows]
        targets_by_policy[preset] = _targets_check(mine)
    return {
        "benchmark": "inversion",
        "config": cfg.__dict__,
        "policies": policies,
        "machine": {
            "platform": platform.platform(),
            "processor": cpu_model(),
            "torch": torch.__version__,
            "threads": torch.get_num_threads(),
        },
        "rows": rows,
        "stiff": stiff,
        "targets": targets_by_policy,
        "wall_seconds": time.perf_counter() - t0,
    }


def md_table(headers: list[str], rows: list[list[Any]]) -> str:
    """A Markdown table from string-able cells."""
    out = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    out += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(out)


MAIN_COLUMNS: list[tuple[str, Any]] = [
    ("policy", lambda r: r["policy"]),
    ("regime", lambda r: r["regime"]),
    ("solver", lambda r: r["method"]),
    ("M", lambda r: r["M"]),
    ("batch", lambda r: r["batch"]),
    ("NFE/sample", lambda r: f"{r['nfe_per_sample']:.0f}"),
    ("ms/sample", lambda r: f"{1e3 * r['seconds_per_sample']:.3f}"),
    ("mean MSE", lambda r: f"{r['mse_mean']:.2e}"),
    ("median MSE", lambda r: f"{r['mse_median']:.2e}"),
    ("P90 MSE", lambda r: f"{r['mse_p90']:.2e}"),
    ("noise RMS", lambda r: f"{r['noise_rms']:.2f}"),
    ("frac abs(z)>2.5", lambda r: f"{r['frac_beyond_2.5']:.3f}"),
    ("converged", lambda r: f"{r['converged']:.2f}"),
]
STIFF_COLUMNS: list[tuple[str, Any]] = [
    ("policy", lambda r: r["policy"]),
    ("s", lambda r: f"{r['scale']:g}"),
    ("M", lambda r: r["M"]),
    ("max contraction", lambda r: f"{r['max_observed_contraction']:.2f}"),
    ("FP converged", lambda r: f"{r['fp_converged']:.2f}"),
    ("AA converged", lambda r: f"{r['aa_converged']:.2f}"),
    ("FP median MSE", lambda r: f"{r['fp_mse_median']:.2e}"),
    ("AA median MSE", lambda r: f"{r['aa_mse_median']:.2e}"),
    ("AA worse & labelled converged", lambda r: r["aa_worse_but_labelled_converged"]),
    ("AA converged with MSE > 1e-6", lambda r: r["aa_converged_with_mse_above_1e-6"]),
]
"""The columns of the two tables: header and cell of a row."""


def columns_table(columns: list[tuple[str, Any]], rows: list[dict[str, Any]]) -> str:
    return md_table([h for h, _ in columns], [[cell(r) for _, cell in columns] for r in rows])


def to_markdown(result: dict[str, Any]) -> str:
    """The benchmark as Markdown tables."""
    return "\n".join([
        columns_table(MAIN_COLUMNS, result["rows"]),
        "",
        "Stiffened field `s * v` (safeguard check; in-range targets of that field):",
        "",
        columns_table(STIFF_COLUMNS, result["stiff"]),
        "",
        "Targets (per policy preset):",
        "",
        "```json",
        json.dumps(result["targets"], indent=2),
        "```",
    ])


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="small sizes (about a minute on 2 cores)")
    p.add_argument("--json", dest="json_path", type=writable_file, default=None,
                   help="write the figures as JSON here")
    p.add_argument("--md", dest="md_path", type=writable_file, default=None,
                   help="write the Markdown tables here")
    p.add_argument("--cache", type=Path, default=Path("runs/cache"), help="trained-policy cache")
    p.add_argument("--threads", type=positive_int, default=1, help="torch threads (default 1: one core)")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    result = run(QUICK if args.quick else FULL, cache_dir=args.cache, progress=not args.no_progress)
    result["command"] = "OMP_NUM_THREADS=1 python benchmarks/inversion.py" + " --quick" * args.quick
    m = result["machine"]
    header = (
        f"Command: `{result['command']}` ({result['wall_seconds']:.0f} s). Machine: {m['platform']}, "
        f"{m['processor']}, torch {m['torch']}, {m['threads']} thread(s); 2 cores, no GPU. Timings are the "
        "fastest of repeated identical solves.\n"
    )
    md = header + "\n" + to_markdown(result)
    print(md)
    if args.json_path is not None:
        args.json_path.parent.mkdir(parents=True, exist_ok=True)
        args.json_path.write_text(json.dumps(result, indent=2))
    if args.md_path is not None:
        args.md_path.parent.mkdir(parents=True, exist_ok=True)
        args.md_path.write_text(md + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
