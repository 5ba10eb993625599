"""Benchmark the unisteer tasks: simulation speed and scripted-expert success.

Speed (one thread): expert actions are recorded first, then replayed open loop so only the
environment is timed. "Real-time factor" = simulated seconds / wall seconds.
  * state mode: one ``env.step`` per action (observation = state vector);
  * image mode: two 84x84 cameras, observed once per 16-step chunk (``execute_chunk``).
Expert success (deployment shift on): the 20-trial protocol, plus ``--random`` extra random
placements per split.

Usage:
    OMP_NUM_THREADS=1 MUJOCO_GL=egl python benchmarks/envs.py \
        --json docs/results/envs.json --md docs/results/envs.md
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MUJOCO_GL", "egl")

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from unisteer.envs import ID, OOD, TASKS, execute_chunk, make  # noqa: E402
from unisteer.envs.layouts import Trial  # noqa: E402
from unisteer.eval import ExpertAgent, evaluate  # noqa: E402

CHUNK = 16


def record_actions(task: str, episodes: int) -> list[tuple[int, dict, np.ndarray]]:
    """Expert rollouts under the shift: ``(seed, placement, actions (T, 7))`` per episode."""
    env = make(task)
    agent = ExpertAgent(task)
    out = []
    for seed in range(episodes):
        obs, _ = env.reset(seed=seed)
        agent.reset(env)
        actions = []
        while True:
            a = agent.act_chunk(obs, env)[0]
            actions.append(a)
            obs, _, terminated, truncated, _ = env.step(a)
            if terminated or truncated:
                break
        out.append((seed, dict(env.placement), np.stack(actions)))
    return out


def time_state(task: str, rollouts: list, repeats: int) -> dict:
    env = make(task)
    steps, wall = 0, 0.0
    for _ in range(repeats):
        for seed, placement, actions in rollouts:
            env.reset(seed=seed, options={"placement": placement})
            t0 = time.perf_counter()
            for a in actions:
                env.step(a)
            wall += time.perf_counter() - t0
            steps += len(actions)
    sim = steps / env.config.control_hz
    return {"steps": steps, "wall_s": wall, "steps_per_s": steps / wall, "rtf": sim / wall}


def time_image(task: str, rollouts: list, size: int) -> dict:
    env = make(task, obs_mode="image", image_size=size)
    env.reset(seed=0)
    env.get_obs()  # create the GL context outside the timing
    steps, wall, frames = 0, 0.0, 0
    for seed, placement, actions in rollouts:
        env.reset(seed=seed, options={"placement": placement})
        t0 = time.perf_counter()
        for start in range(0, len(actions), CHUNK):
            res = execute_chunk(env, actions[start : start + CHUNK])
            steps += res.steps
            frames += 1
        wall += time.perf_counter() - t0
    env.close()
    sim = steps / env.config.control_hz
    return {"steps": steps, "observations": frames, "wall_s": wall, "rtf": sim / wall}


def expert_success(task: str, n_random: int) -> dict:
    cls = TASKS[task]
    protocol = evaluate(task, ExpertAgent(task), progress=False, policy_name="expert")
    out = {
        "protocol": {
            "id": protocol.id,
            "ood": protocol.ood,
            "overall": protocol.overall,
            "mean_seconds": float(np.mean([t.seconds for t in protocol.trials])),
        }
    }
    rng = np.random.default_rng(12345)
    for split in (ID, OOD):
        trials = [Trial(k, split, cls.region(split).sample(rng), 1000 + k, k) for k in range(n_random)]
        rep = evaluate(task, ExpertAgent(task), trials=trials, progress=False)
        out[f"random_{split}"] = {
            "success": rep.overall,
            "n": n_random,
            "mean_seconds": float(np.mean([t.seconds for t in rep.trials])),
        }
    return out


def pct(x: float | None) -> str:
    return "—" if x is None else f"{100 * x:.0f}%"


def to_markdown(results: dict) -> str:
    meta = results["meta"]
    lines = [
        "# Environment benchmark",
        "",
        f"Command: `{meta['command']}`  ",
        f"Machine: {meta['machine']}; MuJoCo {meta['mujoco']}; one thread; {meta['date']}.",
        "",
        "## Speed (real-time factor = simulated s / wall s; targets: state >= 20x, fold_towel >= 5x, "
        "image >= 2x)",
        "",
        "| Task | physics Hz | state steps/s | state RTF | image RTF (2 x 84², 1 obs / 16 steps) |",
        "|---|---:|---:|---:|---:|",
    ]
    for task, r in results["tasks"].items():
        lines.append(
            f"| {task} | {r['physics_hz']:.0f} | {r['state']['steps_per_s']:.0f} | "
            f"{r['state']['rtf']:.1f}x | {r['image']['rtf']:.1f}x |"
        )
    lines += [
        "",
        "## Scripted expert success under the deployment shift (target >= 95 % on every split)",
        "",
        "| Task | protocol ID | protocol OOD | protocol Overall | random ID | random OOD | mean episode s |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for task, r in results["tasks"].items():
        e = r["expert"]
        p = e["protocol"]
        lines.append(
            f"| {task} | {pct(p['id'])} | {pct(p['ood'])} | {pct(p['overall'])} "
            f"| {pct(e['random_id']['success'])} (n={e['random_id']['n']}) "
            f"| {pct(e['random_ood']['success'])} (n={e['random_ood']['n']}) "
            f"| {e['protocol']['mean_seconds']:.1f} |"
        )
    lines += [
        "",
        "Protocol = the 20 fixed trials (fold_towel: 20 consecutive, Overall only); random = extra "
        "placements drawn uniformly from each region (seed 12345).",
    ]
    return "\n".join(lines) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="*", default=sorted(TASKS))
    parser.add_argument("--episodes", type=int, default=5, help="expert episodes replayed for timing")
    parser.add_argument("--repeats", type=int, default=2, help="state-mode timing repeats")
    parser.add_argument("--random", type=int, default=50, help="extra random placements per split")
    parser.add_argument("--image-size", type=int, default=84)
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--md", type=Path, default=None)
    args = parser.parse_args()

    results = {
        "meta": {
            "command": "python " + " ".join(sys.argv),
            "machine": f"{platform.machine()}, {os.cpu_count()} cores, no GPU",
            "python": platform.python_version(),
            "mujoco": mujoco.__version__,
            "date": time.strftime("%Y-%m-%d"),
        },
        "tasks": {},
    }
    for task in args.tasks:
        cfg = TASKS[task].default_config()
        rollouts = record_actions(task, args.episodes)
        results["tasks"][task] = {
            "physics_hz": 1.0 / cfg.timestep,
            "control_hz": cfg.control_hz,
            "state": time_state(task, rollouts, args.repeats),
            "image": time_image(task, rollouts, args.image_size),
            "expert": expert_success(task, args.random),
        }
        print(f"done {task}", file=sys.stderr)
    md = to_markdown(results)
    print(md)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=1))
    if args.md:
        args.md.parent.mkdir(parents=True, exist_ok=True)
        args.md.write_text(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
