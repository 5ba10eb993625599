"""Learner throughput: unisteer's noise-space SAC vs stable-baselines3's SAC, side by side.

    .venv/bin/python benchmarks/learner.py                      # both presets, 2 then 1 threads
    .venv/bin/python benchmarks/learner.py --presets cpu --threads 2 --rounds 3 --out /tmp/learner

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
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from machine import cpu_model, machine_line
from unisteer.rl import ReplayBuffer, SACAgent, StateEncoder, get_preset

OBS_DIM, NOISE_SHAPE, BATCH, FILL = 64, (16, 7), 256, 10_000
NOISE_DIM = NOISE_SHAPE[0] * NOISE_SHAPE[1]
UPDATES_PER_ROUND = {"cpu": 40, "paper": 20}
DELAYED = 20
"""``actor_update_every`` of the delayed-actor contender: UTD 20 with the actor once per chunk."""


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
    def run(k: int) -> None:
        for _ in range(k):
            agent.update(buf.sample(BATCH))

    return run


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
def timed(fn: Callable[[int], None], k: int) -> tuple[float, float]:
    """``(updates per wall second, updates per process-CPU second)`` for ``k`` updates."""
    w0, c0 = time.perf_counter(), time.process_time()
    fn(k)
    return k / (time.perf_counter() - w0), k / (time.process_time() - c0)


def throughput(contenders: dict[str, Callable[[int], None]], k: int, rounds: int, order_seed: int) -> dict:
    """Alternate contenders for ``rounds`` rounds of ``k`` updates; per-round wall and CPU-time rates."""
    rates: dict[str, dict[str, list[float]]] = {name: {"wall": [], "cpu": []} for name in contenders}
    rng = np.random.default_rng(order_seed)
    for fn in contenders.values():  # warm-up (allocator, first-call costs)
        fn(2)
    for _ in range(rounds):
        names = list(contenders)
        rng.shuffle(names)
        for name in names:
            wall, cpu = timed(contenders[name], k)
            rates[name]["wall"].append(wall)
            rates[name]["cpu"].append(cpu)
    return rates


def measure(preset: str, rows: dict[str, np.ndarray], rounds: int, extras: list[str]) -> dict[str, Any]:
    """All contenders of one preset at the current torch thread count."""
    contenders = {"stable-baselines3 SAC": make_sb3(preset, rows), "unisteer fp32": make_ours(preset, rows)}
    compile_s = None
    if "bf16" in extras:
        contenders["unisteer bf16-autocast"] = make_ours(preset, rows, autocast_bf16=True)
    if "delayed" in extras:  # REDQ / RLPD: the actor and temperature once per DELAYED critic steps
        delayed = make_ours(preset, rows, actor_update_every=DELAYED)
        contenders[f"unisteer fp32, actor every {DELAYED}"] = delayed
    if "compile" in extras:
        fn = make_ours(preset, rows, compile=True)
        t0 = time.perf_counter()
        fn(1)
        compile_s = time.perf_counter() - t0
        contenders["unisteer fp32 + torch.compile"] = fn
    k = UPDATES_PER_ROUND.get(preset, 4)
    rates = throughput(contenders, k, rounds, order_seed=0)
    peer = rates["stable-baselines3 SAC"]
    out: dict[str, Any] = {"updates_per_round": k, "compile_time_s": compile_s, "contenders": {}}
    for name, r in rates.items():
        out["contenders"][name] = {
            "wall": summarise(r["wall"]), "cpu_time": summarise(r["cpu"]),
            "ratio_wall_best": max(r["wall"]) / max(peer["wall"]),
            "ratio_wall_median_of_rounds": statistics.median(
                a / b for a, b in zip(r["wall"], peer["wall"], strict=True)),
            "ratio_cpu_time_median": statistics.median(r["cpu"]) / statistics.median(peer["cpu"]),
        }
    return out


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
    p.add_argument("--threads", type=int, nargs="+", default=[2, 1],
                   help="torch thread counts to measure, in order (2 is the headline)")
    p.add_argument("--rounds", type=int, default=7)
    p.add_argument("--extras", nargs="*", default=["bf16", "compile", "delayed"],
                   help="extra unisteer variants to time beside the fp32 default: bf16, compile, delayed")
    p.add_argument("--out", type=Path, default=Path("docs/results"))
    args = p.parse_args(argv)

    rows = random_rows(FILL, seed=0)
    machine = {"cpu": cpu_model(), "logical_cpus": os.cpu_count(), "loadavg_start": list(os.getloadavg()),
               "torch": torch.__version__, "python": sys.version.split()[0]}
    import stable_baselines3

    machine["stable_baselines3"] = stable_baselines3.__version__
    results: dict[str, Any] = {}
    for threads in args.threads:
        torch.set_num_threads(threads)
        results[str(threads)] = {}
        for preset in args.presets:
            results[str(threads)][preset] = measure(preset, rows, args.rounds, list(args.extras))
            print(f"[{threads} threads, {preset}] done, load {os.getloadavg()[0]:.2f}", file=sys.stderr)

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
        f"Machine: {machine_line(m)}, stable-baselines3 "
        f"{m['stable_baselines3']}; 1-min load average {m['loadavg_start'][0]:.2f} at start and "
        f"{m['loadavg_end'][0]:.2f} at end (other sessions' jobs share these 2 cores).", "",
        f"Batch {r['settings']['batch']}, observation {r['settings']['obs_dim']} (state), "
        "noise 16 x 7 = 112, 2 critics, same hidden widths for both; every update = critic + actor + "
        f"temperature + Polyak. {r['settings']['rounds']} rounds per table, contenders alternating in "
        "shuffled order within each round. Exception: `actor every N` is the REDQ / RLPD schedule (the "
        "critic and Polyak on every update, the actor and temperature on every N-th), so it does less "
        "work per update than SB3 by design; its rate counts critic updates, the unit of the UTD ratio.", "",
        "How to read it: with 2 threads a run slows many-fold whenever another job holds a core, so the "
        "wall-clock figures below are noisy; `best` is the least-disturbed round. `CPU-time` rates use "
        "process CPU seconds, which a descheduled process does not accrue: at 1 thread they are the "
        "contention-robust comparison (at 2 threads they include OpenMP spin-waiting).", "",
    ]
    for threads, per_preset in r["throughput"].items():
        lines += [f"## {threads} thread{'s' if threads != '1' else ''}", "",
                  "| preset | hidden | learner | wall upd/s: best / median (min) | CPU-time upd/s (median) "
                  "| ratio vs SB3: wall best | wall, median of rounds | CPU-time |",
                  "|---|---|---|---|---|---|---|---|"]
        for preset, res in per_preset.items():
            hidden = "x".join(str(h) for h in get_preset(preset).critic_hidden_dims)
            for name, c in res["contenders"].items():
                w, cp = c["wall"], c["cpu_time"]
                lines.append(
                    f"| {preset} | {hidden} | {name} | {w['best']:.1f} / {w['median']:.1f} ({w['min']:.1f}) "
                    f"| {cp['median']:.1f} | {c['ratio_wall_best']:.2f}x "
                    f"| {c['ratio_wall_median_of_rounds']:.2f}x | {c['ratio_cpu_time_median']:.2f}x |")
        comp = {p: res["compile_time_s"] for p, res in per_preset.items()
                if res["compile_time_s"] is not None}
        if comp:
            lines += ["", "torch.compile start-up (first update, excluded from the rates): "
                      + ", ".join(f"{p} {s:.1f} s" for p, s in comp.items()) + "."]
        lines.append("")
    lines += ["Control latency, actor forward only (one observation, 1 thread, median of 200; the "
              "decoder's K Euler steps are not included yet):", "",
              "| preset | sample (ms) | deterministic (ms) |", "|---|---|---|"]
    for preset, lat in r["control_latency_1thread"].items():
        lines.append(f"| {preset} | {lat['sample_ms']:.3f} | {lat['deterministic_ms']:.3f} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
