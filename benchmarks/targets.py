"""Noise targets of a run's corrections, offline: the paper's projected exact inverse against
regularised targets (``unisteer.flow.regularised_target``) at several ``lam`` and step counts.

For each run directory given, its demo-buffer journal (the corrections: state, ``a_h``) is read
and every correction is turned into a target on the run's own frozen base, once per variant:

* ``project``: the paper's fixed point (M = 16) brought inside ``0.98 b`` by ``project_to_bound``
  (50 Adam steps from the clamped inverse; what ``target_handling=project`` stores);
* ``reg lam=... steps=...``: ``regularised_target`` from z = 0 and from the exact inverse, the lower
  objective kept (what ``target_handling=regularised`` stores).

Per variant: the action MSE of ``G(s, target)`` against the correction (normalised units; median
and P90), the targets' RMS, the fraction of entries at the clip (``|z| >= 0.99 * 0.98 b``), the
conflict (targets' RMS distance between each of the closest quarter of nearest-state pairs, against
pairs half the journal apart; the corrections' distance for the near pairs), and the wall time per
correction (the corrections batched, one thread).

Usage:
    OMP_NUM_THREADS=1 python benchmarks/targets.py experiments/full/runs/pick_spoon/unisteer/seed0 \\
        experiments/full/runs/pick_spoon/unisteer/seed1 --policy DIR \\
        --json docs/results/targets.json --md docs/results/targets.md
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MUJOCO_GL", "egl")

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

from machine import machine_info, machine_line  # noqa: E402  (beside this script)
from unisteer.adapt.checkpoint import policy_fingerprint  # noqa: E402
from unisteer.adapt.steered import SteeredPolicy  # noqa: E402
from unisteer.flow import project_to_bound, regularised_target  # noqa: E402
from unisteer.policies import FlowMatchingPolicy  # noqa: E402
from unisteer.rl.journal import read_journal  # noqa: E402

BOUND, CLIP = 2.0, 0.98


def load_run(run_dir: Path, policy_dir: Path | None) -> tuple[SteeredPolicy, dict[str, np.ndarray], str]:
    """The run's frozen base (steered; from ``policy_dir``, else the directory its summary records),
    its corrections (journal rows) and the base's fingerprint, checked against the run's."""
    summary = json.loads((run_dir / "summary.json").read_text())
    policy_dir = policy_dir or (run_dir / summary["policy_dir"]).resolve()
    policy = FlowMatchingPolicy.load(policy_dir)
    sha = policy_fingerprint(policy)
    if sha != summary["policy_sha256_before"]:
        raise SystemExit(f"{policy_dir} is not the base {run_dir} ran on (fingerprint {sha[:12]}, "
                         f"the run's {summary['policy_sha256_before'][:12]})")
    steered = SteeredPolicy(policy, execute_steps=summary["config"]["execute_steps"])
    _, records, _ = read_journal(run_dir / "demo_buffer.journal")
    rows = {k: np.concatenate([r[k] for r in records]) for k in records[0]}
    return steered, rows, sha


def conflict(z: torch.Tensor, a: torch.Tensor, state: torch.Tensor) -> dict[str, float]:
    """Targets' and corrections' RMS distance for the closest quarter of nearest-state pairs, and
    the targets' distance for pairs half the set apart (``z, a: (N, D)``, ``state: (N, S)``)."""
    n = len(z)
    dist = torch.cdist(state, state)
    dist.fill_diagonal_(float("inf"))
    near = dist.argmin(1)
    closest = dist.min(1).values.argsort()[: max(1, n // 4)]
    far = (torch.arange(n) + n // 2) % n

    def rms(x: torch.Tensor, y: torch.Tensor) -> float:
        return float((x - y).pow(2).mean(1).sqrt().mean())

    return {"target_dist_near": rms(z[closest], z[near[closest]]),
            "action_dist_near": rms(a[closest], a[near[closest]]),
            "target_dist_far": rms(z, z[far])}


def measure(steered: SteeredPolicy, rows: dict[str, np.ndarray], variant: dict) -> dict:
    dec = steered.decoder
    state = torch.as_tensor(rows["obs/state"]).to(steered.policy.dtype)
    cond = steered.cond_of_stored_state(state)
    a = steered.normalize_chunk(rows["action_h"])
    start = time.perf_counter()
    exact = steered.invert(rows["action_h"], cond).noise
    if variant["kind"] == "project":
        z, mse = project_to_bound(dec, exact, a, cond, BOUND, clip=CLIP, steps=50)
    else:
        z, mse = regularised_target(dec, a, cond, BOUND, lam=variant["lam"], start=exact, clip=CLIP,
                                    steps=variant["steps"], lr=variant["lr"])
    seconds = (time.perf_counter() - start) / len(a)
    lim = BOUND * CLIP
    return {
        **variant,
        "mse_median": float(mse.median()), "mse_p90": float(mse.quantile(0.9)),
        "rms": float(z.pow(2).mean().sqrt()),
        "at_clip": float((z.abs() >= 0.99 * lim).float().mean()),
        "seconds_per_correction": seconds,
        **conflict(z.flatten(1).double(), a.flatten(1).double(), state.double()),
    }


VARIANTS = [{"kind": "project", "label": "project (paper's inverse, in bound)"}] + [
    {"kind": "reg", "lam": lam, "steps": steps, "lr": lr, "label": f"reg lam={lam:g} steps={steps} lr={lr:g}"}
    for lam, steps, lr in [(1e-3, 150, 0.05), (3e-3, 150, 0.05), (1e-2, 150, 0.05), (3e-2, 150, 0.05),
                           (1e-2, 50, 0.05), (1e-2, 50, 0.1)]
]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("runs", nargs="+", type=Path, help="UniSteer run directories (with demo_buffer.journal)")
    ap.add_argument("--policy", type=Path, help="the runs' base policy directory (default: the recorded one)")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--md", type=Path)
    args = ap.parse_args()
    torch.set_num_threads(1)
    out = {"machine": machine_info(1), "command": "python benchmarks/targets.py " + " ".join(sys.argv[1:]),
           "runs": []}
    for run_dir in args.runs:
        steered, rows, sha = load_run(run_dir, args.policy)
        results = [measure(steered, rows, v) for v in VARIANTS]
        out["runs"].append({"run": str(run_dir), "base_sha256": sha, "corrections": len(rows["reward"]),
                            "variants": results})
    lines = [f"## Noise targets of committed corrections, offline ({machine_line(out['machine'])})", "",
             f"`{out['command']}`", ""]
    for run in out["runs"]:
        head = f"{run['corrections']} corrections, base fingerprint `{run['base_sha256'][:12]}…`"
        lines += [f"### `{run['run']}` ({head})",
                  "", "| targets | action MSE median / P90 | RMS | at the clip | target dist near / far "
                  "| action dist near | s per correction |", "|---|---:|---:|---:|---:|---:|---:|"]
        for r in run["variants"]:
            dist = f"{r['target_dist_near']:.2f} / {r['target_dist_far']:.2f}"
            lines.append(f"| {r['label']} | {r['mse_median']:.2e} / {r['mse_p90']:.2e} | {r['rms']:.2f} | "
                         f"{100 * r['at_clip']:.1f} % | {dist} | {r['action_dist_near']:.2f} | "
                         f"{r['seconds_per_correction']:.3f} |")
        lines.append("")
    text = "\n".join(lines)
    print(text)
    if args.json:
        args.json.write_text(json.dumps(out, indent=2) + "\n")
    if args.md:
        args.md.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
