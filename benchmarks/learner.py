"""Learner throughput: unisteer's noise-space SAC vs stable-baselines3's SAC, side by side.

    .venv/bin/python benchmarks/learner.py                      # both presets, 2 threads
    .venv/bin/python benchmarks/learner.py --presets cpu --rounds 3 --out /tmp/learner

Both learners do the same work per update at the same sizes: batch 256, observation 64 (state
mode), noise 16 x 7 = 112, actor and 2 critics with the preset's hidden widths, one critic step,
one actor step, one temperature step and one Polyak update per gradient step, replay buffers
pre-filled with random data. Rounds alternate the contenders so machine noise hits both; the
ratio is the median of per-round ratios. Also reported: the control latency of the actor forward
alone (one observation, one thread); the decode of the chunk is added by :func:`control_latency`'s
``decode`` hook once a frozen decoder is plugged in.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from unisteer.rl import ReplayBuffer, SACAgent, StateEncoder, get_preset

OBS_DIM, NOISE_SHAPE, BATCH, FILL = 64, (16, 7), 256, 10_000
NOISE_DIM = NOISE_SHAPE[0] * NOISE_SHAPE[1]


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def random_rows(n: int, seed: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {
        "obs": rng.standard_normal((n, OBS_DIM), dtype=np.float32),
        "next_obs": rng.standard_normal((n, OBS_DIM), dtype=np.float32),
        "z": rng.uniform(-1.0, 1.0, (n, NOISE_DIM)).astype(np.float32),
        "reward": rng.standard_normal(n).astype(np.float32),
        "terminated": rng.random(n) < 0.05,
        "truncated": rng.random(n) < 0.05,
    }


# ------------------------------------------------------------------------------------- contenders
def make_ours(preset: str, rows: dict[str, np.ndarray], **overrides: Any) -> Callable[[int], None]:
    cfg = get_preset(preset, batch_size=BATCH, **overrides)
    agent = SACAgent(cfg, StateEncoder({"state": OBS_DIM}), NOISE_SHAPE, seed=0)
    buf = ReplayBuffer(cfg.replay_capacity, {"state": ((OBS_DIM,), np.float32)}, NOISE_SHAPE, seed=0)
    n = len(rows["reward"])
    buf.add_rows({"obs/state": rows["obs"], "next_obs/state": rows["next_obs"],
                  "z": rows["z"].reshape(n, *NOISE_SHAPE), "reward": rows["reward"],
                  "terminated": rows["terminated"], "truncated": rows["truncated"]})
    return lambda k: agent.update_many(buf, k)


def make_sb3(preset: str, rows: dict[str, np.ndarray]) -> Callable[[int], None]:
    import gymnasium as gym
    from stable_baselines3 import SAC
    from stable_baselines3.common.logger import configure

    cfg = get_preset(preset)

    class NoiseEnv(gym.Env):
        """Never stepped: only gives SB3 the spaces (obs 64, action 112 in [-1, 1])."""

        observation_space = gym.spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float32)
        action_space = gym.spaces.Box(-1.0, 1.0, (NOISE_DIM,), np.float32)

        def reset(self, *, seed=None, options=None):
            return np.zeros(OBS_DIM, np.float32), {}

        def step(self, action):
            return np.zeros(OBS_DIM, np.float32), 0.0, False, False, {}

    model = SAC(
        "MlpPolicy", NoiseEnv(), learning_rate=cfg.critic_lr, buffer_size=cfg.replay_capacity,
        learning_starts=0, batch_size=BATCH, tau=cfg.tau, gamma=cfg.gamma, ent_coef="auto_1.0",
        target_entropy=cfg.target_entropy, device="cpu", seed=0,
        policy_kwargs=dict(net_arch=dict(pi=list(cfg.actor_hidden_dims), qf=list(cfg.critic_hidden_dims)),
                           n_critics=cfg.num_critics),
    )
    model.set_logger(configure(folder=None, format_strings=[]))
    rb, n = model.replay_buffer, len(rows["reward"])
    rb.observations[:n, 0] = rows["obs"]
    rb.next_observations[:n, 0] = rows["next_obs"]
    rb.actions[:n, 0] = rows["z"]
    rb.rewards[:n, 0] = rows["reward"]
    rb.dones[:n, 0] = rows["terminated"]
    rb.timeouts[:n, 0] = rows["truncated"]
    rb.pos = n
    return lambda k: model.train(gradient_steps=k, batch_size=BATCH)


# -------------------------------------------------------------------------------------- measuring
def timed(fn: Callable[[int], None], k: int) -> float:
    t0 = time.perf_counter()
    fn(k)
    return k / (time.perf_counter() - t0)


def throughput(contenders: dict[str, Callable[[int], None]], k: int, rounds: int, order_seed: int) -> dict:
    """Alternate contenders for ``rounds`` rounds of ``k`` updates each; per-round rates (updates/s)."""
    rates: dict[str, list[float]] = {name: [] for name in contenders}
    rng = np.random.default_rng(order_seed)
    for fn in contenders.values():  # warm-up (allocator, first-call costs)
        fn(2)
    for _ in range(rounds):
        names = list(contenders)
        rng.shuffle(names)
        for name in names:
            rates[name].append(timed(contenders[name], k))
    return rates


@torch.no_grad()
def control_latency(agent: SACAgent, decode: Callable[[dict, torch.Tensor], torch.Tensor] | None = None,
                    n: int = 200) -> dict[str, float]:
    """Median ms of one control step for one observation: actor sample (+ ``decode(obs, z)`` if given).

    ``decode`` is the hook for the frozen flow decoder (``a = G(s, z)``); without it only the
    actor forward is timed.
    """
    obs = {"state": torch.randn(1, OBS_DIM)}
    out = {}
    for mode in ("sample", "deterministic"):
        times = []
        for i in range(n + 10):
            t0 = time.perf_counter()
            z = agent.act(obs, deterministic=mode == "deterministic")
            if decode is not None:
                decode(obs, z)
            if i >= 10:
                times.append(time.perf_counter() - t0)
        out[f"{mode}_ms"] = 1e3 * statistics.median(times)
    return out


def summarise(rates: list[float]) -> dict[str, float]:
    return {"best": max(rates), "median": statistics.median(rates), "min": min(rates), "rounds": rates}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--presets", nargs="+", default=["cpu", "paper"])
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--rounds", type=int, default=7)
    p.add_argument("--extras", nargs="*", default=["bf16", "compile"],
                   help="extra unisteer variants to time beside the fp32 default: bf16, compile")
    p.add_argument("--out", type=Path, default=Path("docs/results"))
    args = p.parse_args(argv)
    updates_per_round = {"cpu": 30, "paper": 4}

    torch.set_num_threads(args.threads)
    rows = random_rows(FILL, seed=0)
    machine = {"cpu": cpu_model(), "logical_cpus": os.cpu_count(), "torch_threads": args.threads,
               "loadavg_start": list(os.getloadavg()), "torch": torch.__version__,
               "python": sys.version.split()[0]}
    import stable_baselines3

    machine["stable_baselines3"] = stable_baselines3.__version__
    results: dict[str, Any] = {}
    for preset in args.presets:
        contenders = {"stable-baselines3 SAC": make_sb3(preset, rows),
                      "unisteer fp32": make_ours(preset, rows)}
        compile_s = None
        if "bf16" in args.extras:
            contenders["unisteer bf16-autocast"] = make_ours(preset, rows, autocast_bf16=True)
        if "compile" in args.extras:
            fn = make_ours(preset, rows, compile=True)
            t0 = time.perf_counter()
            fn(1)
            compile_s = time.perf_counter() - t0
            contenders["unisteer fp32 + torch.compile"] = fn
        k = updates_per_round.get(preset, 4)
        rates = throughput(contenders, k, args.rounds, order_seed=0)
        peer = rates["stable-baselines3 SAC"]
        peer_best = max(peer)
        results[preset] = {
            "updates_per_round": k,
            "compile_time_s": compile_s,
            "contenders": {
                name: {**summarise(r),
                       "ratio_vs_sb3_median": statistics.median(a / b for a, b in zip(r, peer, strict=True)),
                       "ratio_vs_sb3_best": max(r) / peer_best}
                for name, r in rates.items()
            },
        }
        print(f"[{preset}] done", file=sys.stderr)

    torch.set_num_threads(1)
    latency = {}
    for preset in args.presets:
        agent = SACAgent(get_preset(preset), StateEncoder({"state": OBS_DIM}), NOISE_SHAPE, seed=0)
        latency[preset] = control_latency(agent)
    machine["loadavg_end"] = list(os.getloadavg())
    report = {
        "command": " ".join([".venv/bin/python", "benchmarks/learner.py",
                             *(argv if argv is not None else sys.argv[1:])]),
        "machine": machine,
        "settings": {"batch": BATCH, "obs_dim": OBS_DIM, "noise_shape": list(NOISE_SHAPE), "num_critics": 2,
                     "rounds": args.rounds, "replay_fill": FILL},
        "throughput": results,
        "control_latency_1thread": latency,
    }
    md = render_markdown(report)
    print(md)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "learner.json").write_text(json.dumps(report, indent=2) + "\n")
    (args.out / "learner.md").write_text(md)
    return 0


def render_markdown(r: dict[str, Any]) -> str:
    m = r["machine"]
    lines = [
        "# Learner throughput: unisteer SAC vs stable-baselines3 SAC", "",
        f"Command: `{r['command']}`", "",
        f"Machine: {m['cpu']}, {m['logical_cpus']} logical CPUs, torch {m['torch']} with "
        f"{m['torch_threads']} threads, stable-baselines3 {m['stable_baselines3']}; load average at start "
        f"{m['loadavg_start'][0]:.2f}, at end {m['loadavg_end'][0]:.2f} (other jobs share these cores).", "",
        f"Batch {r['settings']['batch']}, observation {r['settings']['obs_dim']} (state), "
        "noise 16 x 7 = 112, "
        "2 critics; every update = critic + actor + temperature + Polyak. "
        f"{r['settings']['rounds']} rounds, contenders alternating in shuffled order. "
        "Other jobs share the 2 cores and a 2-thread run slows many-fold when they are busy, so the best "
        "(least disturbed) round is the headline; the median of per-round ratios is given beside it.", "",
        "| preset | hidden | learner | best round, updates/s | median (min) | ratio vs SB3, best | "
        "ratio vs SB3, median of rounds |", "|---|---|---|---|---|---|---|",
    ]
    for preset, res in r["throughput"].items():
        hidden = "x".join(str(h) for h in get_preset(preset).critic_hidden_dims)
        for name, c in res["contenders"].items():
            lines.append(f"| {preset} | {hidden} | {name} | {c['best']:.1f} | {c['median']:.1f} "
                         f"({c['min']:.1f}) | {c['ratio_vs_sb3_best']:.2f}x "
                         f"| {c['ratio_vs_sb3_median']:.2f}x |")
    comp = {p: res["compile_time_s"] for p, res in r["throughput"].items()
            if res["compile_time_s"] is not None}
    if comp:
        lines += ["", "torch.compile start-up (first update, excluded from the rates): "
                  + ", ".join(f"{p} {s:.1f} s" for p, s in comp.items()) + "."]
    lines += ["", "Control latency, actor forward only (one observation, 1 thread, median of 200; the "
              "decoder's K Euler steps are not included yet):", "",
              "| preset | sample (ms) | deterministic (ms) |", "|---|---|---|"]
    for preset, lat in r["control_latency_1thread"].items():
        lines.append(f"| {preset} | {lat['sample_ms']:.3f} | {lat['deterministic_ms']:.3f} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
