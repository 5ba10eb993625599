"""Control latency: noise actor + encode + decode of one chunk, one observation, one core.

    .venv/bin/python benchmarks/latency.py [--out docs/results]

For each SAC preset (``cpu``, ``paper``) and each built-in policy preset (``cpu``, ``default``):
the median milliseconds of one control step (sample ``z ~ psi(.|s)`` or take the deterministic
output, then ``a = G(s, z)``: the policy's encoder once and K = 10 Euler steps) for a 64-D state.
Latency depends on network sizes only, so the networks are freshly initialised (normalisers fitted
on random data). Uses :func:`learner.control_latency` with its ``decode`` hook.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from learner import NOISE_SHAPE, OBS_DIM, control_latency
from machine import machine_info
from unisteer.policies import FlowMatchingPolicy, presets
from unisteer.rl import SACAgent, StateEncoder, get_preset


def frozen_policy(preset: str) -> FlowMatchingPolicy:
    policy = FlowMatchingPolicy(presets.get(preset, state_dim=OBS_DIM), seed=0)
    g = torch.Generator().manual_seed(0)
    policy.fit_normalizers(
        torch.randn(512, OBS_DIM, generator=g), torch.randn(512, *NOISE_SHAPE, generator=g)
    )
    return policy.eval().requires_grad_(False)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=Path("docs/results"))
    p.add_argument("--n", type=int, default=200, help="timed control steps per cell")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    rows = []
    for sac_preset in ("cpu", "paper"):
        agent = SACAgent(get_preset(sac_preset), StateEncoder({"state": OBS_DIM}), NOISE_SHAPE, seed=0)
        actor_only = control_latency(agent, n=args.n)
        for policy_preset in ("cpu", "default"):
            policy = frozen_policy(policy_preset)
            dec = policy.decoder()

            def decode(obs, z, dec=dec):
                with torch.no_grad():
                    return dec.decode(z, dec.encode(obs))

            lat = control_latency(agent, decode=decode, n=args.n)
            rows.append(
                {
                    "sac_preset": sac_preset,
                    "policy_preset": policy_preset,
                    "actor_sample_ms": actor_only["sample_ms"],
                    "actor_deterministic_ms": actor_only["deterministic_ms"],
                    "step_sample_ms": lat["sample_ms"],
                    "step_deterministic_ms": lat["deterministic_ms"],
                }
            )
    machine = machine_info(1)
    lines = [
        "# Control latency (one observation, one core)",
        "",
        "Command: `.venv/bin/python benchmarks/latency.py`. Machine: " + f"{machine['cpu']}, "
        f"{machine['logical_cpus']} logical CPUs, torch {machine['torch']}, 1 thread; load average at the "
        f"end {machine['loadavg'][0]:.1f} (shared machine).",
        "",
        "| SAC preset | policy preset | actor sample (ms) | actor det. (ms) | actor + decode, sample (ms) "
        "| actor + decode, det. (ms) |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        keys = ("actor_sample_ms", "actor_deterministic_ms", "step_sample_ms", "step_deterministic_ms")
        cells = [r["sac_preset"], r["policy_preset"], *(f"{r[k]:.3f}" for k in keys)]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "A chunk of 16 actions lasts 533 ms at 30 Hz; the control step must fit well inside it."]
    md = "\n".join(lines)
    print(md)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "latency.md").write_text(md + "\n")
    (args.out / "latency.json").write_text(json.dumps({"rows": rows, "machine": machine}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
