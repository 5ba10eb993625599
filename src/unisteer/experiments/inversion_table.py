"""Table 3: every correction the UniSteer runs collected, inverted offline with each solver.

A correction is one row of a run's ``demo_buffer.journal``: the policy-normalised state and the
executed correction ``action_h: (H, 7)`` in environment units. The state's ``cond`` is recomputed
with the run's frozen base policy (``SteeredPolicy.cond_of_stored_state``), the correction is
normalised (``SteeredPolicy.normalize_chunk``) and, for each solver setting, inverted with
:func:`unisteer.flow.invert_batched` (the one solver sweep, shared with
``benchmarks/inversion.py``); the recovered noise is decoded and compared with the correction:
``action loss = mean((G(s, z_hat) - a_h)**2)`` over H x A in normalised action units
(``InversionResult.recon_mse``). Time per sample is the solver's wall time divided by the
corrections it solved (``batch_size`` per call; 1 is the online setting).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from unisteer.adapt.checkpoint import path_from_run
from unisteer.adapt.steered import SteeredPolicy
from unisteer.experiments.config import Table3Config
from unisteer.flow import concat_results, invert_batched
from unisteer.policies import FlowMatchingPolicy
from unisteer.rl import DemoBuffer


@dataclass
class Corrections:
    """The corrections of runs that share one base policy."""

    policy_dir: str
    state: np.ndarray
    """``(N, D)`` float32, policy-normalised (the buffer's ``obs/state``)."""
    action_h: np.ndarray
    """``(N, H, 7)`` float32, environment units."""


def collect_corrections(run_dirs: list[Path]) -> list[Corrections]:
    """Read the demo journals of finished UniSteer runs, grouped by base policy.

    Raises:
        ValueError: a run has no ``policy_dir`` in its summary (built from an in-memory policy).
    """
    groups: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    for run_dir in run_dirs:
        summary = json.loads((Path(run_dir) / "summary.json").read_text())
        journal = Path(run_dir) / "demo_buffer.journal"
        rows = int(summary.get("correction_rows", 0))
        if rows == 0 or not journal.exists():
            continue
        recorded = path_from_run(summary.get("policy_dir"), run_dir)  # relative to the run dir
        if recorded is None:
            raise ValueError(f"{run_dir}: summary.json has no policy_dir; cannot recompute cond")
        pdir = str(recorded.resolve())
        buf = DemoBuffer.from_journal(journal, max(rows, 1), resume=False)
        n = len(buf)
        state = np.asarray(buf.data["obs/state"][:n], np.float32)
        groups.setdefault(pdir, []).append((state, np.asarray(buf.data["action_h"][:n], np.float32)))
    return [
        Corrections(p, np.concatenate([s for s, _ in g]), np.concatenate([a for _, a in g]))
        for p, g in groups.items()
    ]


def corrections_fingerprint(sets: list[Corrections], cfg: Table3Config) -> str:
    """SHA-256 (hex) of everything Table 3's figures are computed from: the solver settings
    (``cfg``), and per base policy its weights (``model.safetensors``), the corrections' states and
    chunks; not where the files are. Equal fingerprints: the same table, up to its timings."""
    h = hashlib.sha256(json.dumps(asdict(cfg), sort_keys=True).encode())
    for c in sets:
        h.update((Path(c.policy_dir) / "model.safetensors").read_bytes())
        for a in (c.state, c.action_h):
            h.update(repr((a.dtype.str, a.shape)).encode())
            h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def _subsample(sets: list[Corrections], max_samples: int | None) -> list[Corrections]:
    total = sum(len(c.state) for c in sets)
    if max_samples is None or total <= max_samples:
        return sets
    out = []
    for c in sets:  # the same fraction of each group, evenly spaced
        k = max(1, round(len(c.state) * max_samples / total))
        idx = np.linspace(0, len(c.state) - 1, k).round().astype(int)
        out.append(Corrections(c.policy_dir, c.state[idx], c.action_h[idx]))
    return out


def solver_settings(cfg: Table3Config) -> list[tuple[str, int]]:
    """``(method, M)`` rows of the table: fixed point first (the paper's), then Anderson."""
    return [("fixed_point", m) for m in cfg.fixed_point_iters] + [("anderson", m) for m in cfg.anderson_iters]


def inversion_table(sets: list[Corrections], cfg: Table3Config) -> list[dict[str, Any]]:
    """One row per solver setting: ``{"solver", "M", "samples", "seconds_per_sample",
    "loss_mean", "loss_median", "loss_p90", "nfe_mean", "converged_fraction"}`` (losses in
    normalised action units squared)."""
    sets = _subsample(sets, cfg.max_samples)
    targets = []  # (decoder, cond, normalised corrections) of each base policy
    for c in sets:
        sp = SteeredPolicy(FlowMatchingPolicy.load(c.policy_dir))
        targets.append((sp.decoder, sp.cond_of_stored_state(c.state), sp.normalize_chunk(c.action_h)))
    rows = []
    for method, m in solver_settings(cfg):
        if not targets:
            break
        res = concat_results([invert_batched(dec, a, cond, batch_size=cfg.batch_size, method=method, iters=m)
                              for dec, cond, a in targets])
        summary = res.summary()
        rows.append(
            {
                "solver": method,
                "M": m,
                "samples": int(res.recon_mse.numel()),
                "seconds_per_sample": summary["inversion/seconds_per_sample"],
                "loss_mean": summary["inversion/recon_mse_mean"],
                "loss_median": summary["inversion/recon_mse_median"],
                "loss_p90": summary["inversion/recon_mse_p90"],
                "nfe_mean": summary["inversion/nfe_mean"],
                "converged_fraction": summary["inversion/converged_fraction"],
            }
        )
    return rows
