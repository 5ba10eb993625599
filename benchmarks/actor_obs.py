"""What the noise actor reads in image mode, and what it costs: ``prefix`` against ``cnn``.

    .venv/bin/python benchmarks/actor_obs.py [--out docs/results] [--threads 1 2]

For each actor view — ``state`` (the state-mode reference: a state policy, D = 16 as on
pick_spoon), ``prefix`` (the image policy's cond + proprio) and ``cnn`` (the paper's [32] x 4 CNN
over both 84 x 84 cameras + proprio) — built by the run's own factory
(:func:`unisteer.adapt.learner.build_noise_agent`, :func:`~unisteer.adapt.learner.actor_obs_spec`)
with the run's default learner (``AdaptConfig().sac_config()``, the ``cpu`` preset):

* SAC updates per second at batch 256 (sampling from a filled replay buffer included), per
  torch thread count;
* replay memory per transition (bytes of one row: obs + next obs + noise + reward + flags);
* per-chunk acting latency (median ms, one observation, 1 thread): encode the observation once,
  build the actor's view, sample ``z ~ psi``, decode the chunk (K = 10). The cameras' rendering
  (both views pay it) is measured apart, on the real pick_spoon environment.

Costs depend on network sizes only, so the networks are freshly initialised (normalisers fitted on
random data) and the buffers hold random rows.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from machine import machine_info, machine_line
from unisteer.adapt.config import AdaptConfig
from unisteer.adapt.learner import actor_obs_spec, build_noise_agent, steered_policy
from unisteer.policies import FlowMatchingPolicy
from unisteer.rl import ReplayBuffer

STATE_DIM = 16  # pick_spoon's state vector (proprio 7 + object features)
FILL = 2048  # buffer rows the updates sample from


def base_policy(obs_mode: str) -> FlowMatchingPolicy:
    """A freshly initialised base policy of the ``cpu`` preset for ``obs_mode``."""
    from unisteer.adapt.pretrain import PretrainSpec
    from unisteer.envs import PROPRIO_DIM

    spec = PretrainSpec("pick_spoon", obs_mode=obs_mode)
    dim = PROPRIO_DIM if obs_mode == "image" else STATE_DIM
    policy = FlowMatchingPolicy(spec.policy_config(dim), seed=0)
    g = torch.Generator().manual_seed(0)
    c = policy.config
    policy.fit_normalizers(
        torch.randn(512, c.state_dim, generator=g), torch.randn(512, c.horizon, 7, generator=g)
    )
    return policy.eval().requires_grad_(False)


def random_obs(policy: FlowMatchingPolicy, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """One environment observation of the policy's mode (random values, the right shapes)."""
    c = policy.config
    obs = {"state": rng.standard_normal(c.state_dim).astype(np.float32)}
    if c.use_images:
        for cam in c.camera_names:
            obs[cam] = rng.integers(0, 256, (c.image_size, c.image_size, 3), dtype=np.uint8)
    return obs


def measure(view: str, threads: list[int], n_updates: int, n_act: int) -> dict:
    obs_mode = "state" if view == "state" else "image"
    cfg = AdaptConfig(obs_mode=obs_mode, actor_obs="prefix" if view == "state" else view)
    steered = steered_policy(cfg, base_policy(obs_mode))
    assert steered.actor_view == view
    agent = build_noise_agent(cfg, steered)
    spec = actor_obs_spec(steered)
    buf = ReplayBuffer(FILL, spec, steered.actor_noise_shape, seed=0)
    rng = np.random.default_rng(0)
    for _ in range(FILL):
        a, b = random_obs(steered.policy, rng), random_obs(steered.policy, rng)
        za = torch.as_tensor(rng.uniform(-1, 1, steered.actor_noise_shape), dtype=torch.float32)
        buf.add(steered.actor_obs(a), za, 0.0, steered.actor_obs(b), terminated=False, truncated=False)
    row_bytes = sum(int(np.prod(s)) * d.itemsize for s, d in buf.spec.values())
    ups = {}
    batch = agent.cfg.batch_size
    for t in threads:
        torch.set_num_threads(t)
        for _ in range(3):  # warm-up
            agent.update(buf.sample(batch))
        start = time.perf_counter()
        for _ in range(n_updates):
            agent.update(buf.sample(batch))
        ups[str(t)] = n_updates / (time.perf_counter() - start)
    torch.set_num_threads(1)
    times, actor_times = [], []
    for i in range(n_act + 5):
        obs = random_obs(steered.policy, rng)
        start = time.perf_counter()
        cond = steered.encode(obs)
        view_obs = steered.actor_obs(obs, cond=cond)
        t_actor = time.perf_counter()
        z = agent.act({k: v[None] for k, v in view_obs.items()})
        t_actor = time.perf_counter() - t_actor
        steered.decode(z, cond)
        if i >= 5:
            times.append(time.perf_counter() - start)
            actor_times.append(t_actor)
    return {
        "view": view,
        "obs_mode": obs_mode,
        "obs_spec": {k: [list(s), np.dtype(d).str] for k, (s, d) in spec.items()},
        "encoder_params": sum(p.numel() for p in agent.encoder.parameters()),
        "feature_dim": int(agent.encoder.out_dim),
        "batch_size": batch,
        "updates_per_second": ups,
        "bytes_per_transition": row_bytes,
        "chunk_latency_ms": 1000 * statistics.median(times),
        "actor_latency_ms": 1000 * statistics.median(actor_times),
    }


def render_ms(n: int) -> float:
    """Median ms to render both 84 x 84 cameras of pick_spoon (what image mode adds per chunk)."""
    from unisteer.envs import make

    env = make("pick_spoon", obs_mode="image")
    env.reset(seed=0)
    times = []
    for _ in range(n):
        start = time.perf_counter()
        env.unwrapped.get_obs()
        times.append(time.perf_counter() - start)
    env.close()
    return 1000 * statistics.median(times)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=Path("docs/results"))
    p.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    p.add_argument("--updates", type=int, default=30, help="timed SAC updates per view and thread count")
    p.add_argument("--act", type=int, default=100, help="timed acting steps per view")
    p.add_argument("--note", default="", help="a sentence on the machine's load, for the page")
    args = p.parse_args(argv)
    rows = [measure(v, args.threads, args.updates, args.act) for v in ("state", "prefix", "cnn")]
    render = render_ms(50)
    machine = machine_info(args.threads)
    ref = {r["view"]: r for r in rows}["prefix"]
    th = " | ".join(f"SAC updates/s, {t} thr." for t in args.threads)
    lines = [
        "# What the noise actor reads in image mode: cost of `prefix` against `cnn`",
        "",
        "Command: `.venv/bin/python benchmarks/actor_obs.py`. Machine: "
        f"{machine_line(machine)}; load average "
        f"at the end {machine['loadavg'][0]:.1f}. {args.note}".rstrip(),
        "",
        f"Learner: the run's default (`cpu` SAC preset), batch {ref['batch_size']}; acting: one observation, "
        "1 thread, encode + actor view + sample + decode (K = 10), rendering excluded.",
        "",
        f"| actor view | reads | encoder params | features | {th} | replay bytes / transition "
        "| acting ms / chunk | of which actor ms |",
        "|---|---|---|---|" + "---|" * len(args.threads) + "---|---|---|",
    ]
    for r in rows:
        reads = ", ".join(f"{k} {tuple(s)} {np.dtype(d).name}" for k, (s, d) in r["obs_spec"].items())
        cells = [
            f"`{r['view']}`", reads, str(r["encoder_params"]), str(r["feature_dim"]),
            *(f"{r['updates_per_second'][str(t)]:.1f}" for t in args.threads),
            f"{r['bytes_per_transition']:,}", f"{r['chunk_latency_ms']:.2f}", f"{r['actor_latency_ms']:.2f}",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    cnn = {r["view"]: r for r in rows}["cnn"]
    t = str(args.threads[0])
    ups = ref["updates_per_second"][t] / cnn["updates_per_second"][t]
    mem = cnn["bytes_per_transition"] / ref["bytes_per_transition"]
    lat = cnn["chunk_latency_ms"] / ref["chunk_latency_ms"]
    lines += [
        "",
        f"`cnn` against `prefix`, side by side in this run: {ups:.1f}x fewer SAC updates per second "
        f"({t} thread{'s' if t != '1' else ''}), {mem:.0f}x the replay memory per transition, "
        f"{lat:.2f}x the acting latency.",
        f"Rendering both 84 x 84 cameras (pick_spoon, `MUJOCO_GL=egl`, software): {render:.2f} ms per "
        "observation, paid by both views once per chunk (and by DAgger's recorder once per executed "
        "human step).",
        "`state` is the state-mode reference (a state policy, D = 16): not an image-mode option.",
    ]
    md = "\n".join(lines)
    print(md)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "actor_obs.md").write_text(md + "\n")
    payload = {"rows": rows, "render_two_cameras_ms": render, "machine": machine, "note": args.note}
    (args.out / "actor_obs.json").write_text(json.dumps(payload, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
