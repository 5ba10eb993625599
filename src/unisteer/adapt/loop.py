"""The online adaptation loop: DSRL and UniSteer (the paper's Algorithm 1) on one task.

One RL step is one chunk. At each chunk boundary the loop encodes the state once, samples
``z ~ psi(.|s)`` (``N(0, I)`` during warm-up), decodes the chunk ``a = G(s, z)`` once and shows it to
the human (UniSteer only), who may take over with a correction ``a_h``:

* autonomous chunk: execute ``a``; store ``(s, z, r, s')`` in the RL buffer;
* corrected chunk: invert ``a_h -> hat z_h`` with the decoder of the same state, execute ``a_h``,
  store ``(s, hat z_h, r, s')`` in the RL buffer and, with ``a_h`` and the inversion error, in the
  demo buffer (journaled to disk as it grows, so a killed run loses no completed correction).

After every chunk (past warm-up) come ``max(utd_ratio, sft_updates_per_chunk)`` update steps in the
configured schedule order (SFT on a demo batch, SAC on an RL batch). Episodes are grouped in rounds;
each round ends with accounting, an optional evaluation with the 20-trial protocol, and a
checkpoint from which ``resume`` continues.
"""

from __future__ import annotations

import hashlib
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from unisteer.adapt.config import AdaptConfig
from unisteer.adapt.metrics import MetricLogger
from unisteer.adapt.pretrain import PretrainSpec, pretrain
from unisteer.adapt.steered import SteeredAgent, SteeredPolicy
from unisteer.adapt.supervision import direct_update, sft_update
from unisteer.envs import ID, OOD, execute_chunk, make, task_class
from unisteer.eval.protocol import evaluate
from unisteer.human import SimulatedHuman
from unisteer.policies import FlowMatchingPolicy
from unisteer.rl import DemoBuffer, ReplayBuffer, SACAgent, StateEncoder, get_preset

CONTROL_HZ = 30.0


def policy_fingerprint(policy: torch.nn.Module) -> str:
    """sha256 over every tensor of ``policy.state_dict()`` (bit-identical weights <=> same hash)."""
    h = hashlib.sha256()
    for k, v in sorted(policy.state_dict().items()):
        h.update(k.encode())
        h.update(v.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


@dataclass
class LoopState:
    """Counters that a checkpoint restores."""

    round: int = 0
    episodes: int = 0
    env_steps: int = 0
    chunks: int = 0
    wall_seconds: float = 0.0
    eval_seconds: float = 0.0
    metrics_offset: int = 0  # bytes of metrics.jsonl written at the checkpoint
    demo_rows: int = 0  # demo-buffer rows at the checkpoint


@dataclass
class RoundStats:
    """Accounting of one round (Figure 3a and the human-effort numbers)."""

    episodes: int = 0
    model_only: int = 0
    mixed: int = 0
    pure_human: int = 0
    successes: int = 0
    env_steps: int = 0
    human_steps: int = 0
    human_chunks: int = 0
    policy_chunks: int = 0
    interventions: int = 0
    inversion_seconds: list[float] = field(default_factory=list)
    inversion_mse: list[float] = field(default_factory=list)
    clamped_mse: list[float] = field(default_factory=list)
    beyond_bound: list[float] = field(default_factory=list)
    noise_rms: list[float] = field(default_factory=list)

    def record(self) -> dict[str, Any]:
        def stats(name: str, values: list[float]) -> dict[str, float]:
            if not values:
                return {}
            a = np.asarray(values, np.float64)
            return {
                f"inversion/{name}_mean": float(a.mean()),
                f"inversion/{name}_p90": float(np.quantile(a, 0.9)),
            }

        out: dict[str, Any] = {
            "rollout/episodes": self.episodes,
            "rollout/model_only": self.model_only,
            "rollout/mixed": self.mixed,
            "rollout/pure_human": self.pure_human,
            "rollout/success_rate": self.successes / max(1, self.episodes),
            "rollout/env_steps": self.env_steps,
            "human/steps": self.human_steps,
            "human/chunks": self.human_chunks,
            "human/interventions": self.interventions,
            "human/chunk_fraction": self.human_chunks / max(1, self.human_chunks + self.policy_chunks),
        }
        out.update(stats("seconds", self.inversion_seconds))
        out.update(stats("recon_mse", self.inversion_mse))
        out.update(stats("clamped_recon_mse", self.clamped_mse))
        out.update(stats("fraction_beyond_bound", self.beyond_bound))
        out.update(stats("noise_rms", self.noise_rms))
        return out


def _atomic_save(obj: Any, path: Path) -> None:
    tmp = path.with_suffix(".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


class Adaptation:
    """One adaptation run in ``run_dir`` (created; resumed from its checkpoint with ``resume=True``).

    Args:
        cfg: the run's configuration.
        run_dir: where metrics.jsonl, demo_buffer.journal, checkpoint.pt and summary.json go.
        runs_dir: the shared cache of demonstrations and pretrained base policies.
        policy: an already-loaded base policy (skips pretraining; tests use it).
    """

    def __init__(
        self,
        cfg: AdaptConfig,
        run_dir: Path,
        *,
        runs_dir: Path = Path("runs"),
        policy: FlowMatchingPolicy | None = None,
        resume: bool = False,
        progress: bool = True,
        tensorboard: bool = False,
    ) -> None:
        self.cfg = cfg
        self.run_dir = Path(run_dir)
        self.progress = progress
        ckpt_path = self.run_dir / "checkpoint.pt"
        if self.run_dir.exists() and any(self.run_dir.iterdir()) and not resume:
            raise FileExistsError(f"{self.run_dir} is not empty; pass resume=True (--resume) to continue it")
        self.run_dir.mkdir(parents=True, exist_ok=True)
        if policy is None:
            spec = PretrainSpec(cfg.task, cfg.n_demos, cfg.policy_preset, cfg.policy_seed)
            self.policy_dir: str | None = str(pretrain(spec, runs_dir=runs_dir, progress=progress))
            policy = FlowMatchingPolicy.load(self.policy_dir)
        else:
            self.policy_dir = None
        self.steered = SteeredPolicy(policy)
        self.fingerprint = policy_fingerprint(policy)
        self.task_cls = task_class(cfg.task)
        self.env = make(cfg.task, obs_mode=cfg.obs_mode, shift=cfg.shift)
        state_dim = int(self.env.unwrapped.state_dim)
        sac = get_preset(cfg.sac_preset, noise_bound=cfg.noise_bound, utd_ratio=cfg.utd_ratio)
        self.agent = SACAgent(
            sac, StateEncoder({"state": state_dim}), self.steered.noise_shape, seed=cfg.seed
        )
        spec = {"state": ((state_dim,), np.float32)}
        self.rl_buffer = ReplayBuffer(sac.replay_capacity, spec, self.steered.noise_shape, seed=cfg.seed)
        journal = self.run_dir / "demo_buffer.journal"
        if resume and journal.exists():
            self.demo_buffer = DemoBuffer.from_journal(
                journal, sac.replay_capacity, seed=cfg.seed + 1, repair=True
            )
        else:
            self.demo_buffer = DemoBuffer(
                sac.replay_capacity, spec, self.steered.noise_shape, seed=cfg.seed + 1, journal=journal
            )
        self.sft_optimizer = torch.optim.Adam(self.agent.actor.parameters(), lr=cfg.sft_lr)
        self.human = (
            SimulatedHuman(cfg.task, cfg.human, horizon=self.steered.horizon) if cfg.uses_human else None
        )
        self.noise_gen = torch.Generator().manual_seed(cfg.seed)
        self.state = LoopState()
        self._train_sums: dict[str, float] = {}
        self._train_count: dict[str, int] = {}
        if resume and ckpt_path.exists():
            self._load_checkpoint(ckpt_path)
        elif resume:
            for stale in ("metrics.jsonl",):
                (self.run_dir / stale).unlink(missing_ok=True)
        (self.run_dir / "config.json").write_text(cfg.to_json())
        self.logger = MetricLogger(self.run_dir, tensorboard=tensorboard)

    # ------------------------------------------------------------------ checkpoints
    def _checkpoint(self) -> None:
        self.state.metrics_offset = self.logger.path.stat().st_size
        self.state.demo_rows = len(self.demo_buffer)
        _atomic_save(
            {
                "config": self.cfg.to_dict(),
                "state": asdict(self.state),
                "fingerprint": self.fingerprint,
                "policy_dir": self.policy_dir,
                "agent": self.agent.state_dict(),
                "rl_buffer": self.rl_buffer.state_dict(),
                "demo_rng": self.demo_buffer.rng.bit_generator.state,
                "sft_optimizer": self.sft_optimizer.state_dict(),
                "noise_gen": self.noise_gen.get_state(),
                "human": self.human.state_dict() if self.human else None,
            },
            self.run_dir / "checkpoint.pt",
        )

    def _load_checkpoint(self, path: Path) -> None:
        ck = torch.load(path, weights_only=False)
        if ck["fingerprint"] != self.fingerprint:
            raise ValueError(f"{path}: the checkpoint was made with another base policy")
        if ck["config"] != self.cfg.to_dict():
            raise ValueError(f"{path}: the checkpoint's config differs from the requested one")
        self.state = LoopState(**ck["state"])
        self.agent.load_state_dict(ck["agent"])
        self.rl_buffer.load_state_dict(ck["rl_buffer"])
        self.demo_buffer.rng.bit_generator.state = ck["demo_rng"]  # its rows come from the journal
        self.sft_optimizer.load_state_dict(ck["sft_optimizer"])
        self.noise_gen.set_state(ck["noise_gen"])
        if self.human and ck["human"]:
            self.human.load_state_dict(ck["human"])
        # Corrections completed after the checkpoint are in the journal: keep them, and give them
        # to the RL buffer too. Metrics logged after the checkpoint belong to the redone round.
        lo, hi = self.state.demo_rows, len(self.demo_buffer)
        if hi > lo and self.cfg.supervision != "direct":
            self.rl_buffer.add_rows({k: self.demo_buffer.data[k][lo:hi] for k in self.rl_buffer.spec})
        metrics = self.run_dir / "metrics.jsonl"
        if metrics.exists():
            with metrics.open("r+b") as f:
                f.truncate(self.state.metrics_offset)

    # ------------------------------------------------------------------ learning
    def _accumulate(self, metrics: dict[str, float]) -> None:
        for k, v in metrics.items():
            self._train_sums[k] = self._train_sums.get(k, 0.0) + v
            self._train_count[k] = self._train_count.get(k, 0) + 1

    def _sft_step(self) -> None:
        batch = self.demo_buffer.sample(self.cfg.sft_batch_size)
        if self.cfg.supervision == "direct":
            self._accumulate(direct_update(self.agent, self.sft_optimizer, batch, steered=self.steered))
        else:
            self._accumulate(sft_update(self.agent, self.sft_optimizer, batch, clip=self.cfg.target_clip))

    def _update(self) -> None:
        cfg = self.cfg
        do_sft = cfg.uses_human and cfg.schedule != "rl_only" and len(self.demo_buffer) > 0
        do_rl = not (cfg.uses_human and cfg.schedule == "sft_only")
        for i in range(max(cfg.utd_ratio, cfg.sft_updates_per_chunk)):
            sft_now = do_sft and i < cfg.sft_updates_per_chunk
            if sft_now and cfg.schedule != "rl_then_sft":
                self._sft_step()
            if do_rl and i < cfg.utd_ratio:
                self._accumulate(self.agent.update(self.rl_buffer.sample(self.agent.cfg.batch_size)))
            if sft_now and cfg.schedule == "rl_then_sft":
                self._sft_step()

    # ------------------------------------------------------------------ acting
    def _actor_batch(self, actor_obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {k: v[None] for k, v in actor_obs.items()}

    def _invert(self, chunk: np.ndarray, cond: torch.Tensor, rs: RoundStats) -> torch.Tensor:
        """Noise target for a correction (recording its diagnostics); ``(H, A)``."""
        cfg = self.cfg
        res = self.steered.invert(chunk[None], cond, method=cfg.supervision, iters=cfg.inversion_iters)
        b = cfg.noise_bound
        clamped = res.noise.clamp(-cfg.target_clip * b, cfg.target_clip * b)
        with torch.no_grad():
            target = self.steered.normalize_chunk(chunk)
            clamped_mse = float((self.steered.decoder.decode(clamped, cond) - target).pow(2).mean())
        rs.inversion_seconds.append(res.seconds)
        rs.inversion_mse.append(float(res.recon_mse[0]))
        rs.clamped_mse.append(clamped_mse)
        rs.beyond_bound.append(float(res.fraction_beyond(b)[0]))
        rs.noise_rms.append(float(res.noise_rms[0]))
        return res.noise[0].float()

    def _episode(self, rs: RoundStats, *, pure: bool, bar: tqdm) -> None:
        cfg, st = self.cfg, self.state
        rng = np.random.default_rng([cfg.seed, st.episodes])
        split = OOD if rng.random() < cfg.ood_fraction else ID
        placement = self.task_cls.region(split).sample(rng)
        obs, _ = self.env.reset(seed=int(rng.integers(2**31 - 1)), options={"placement": placement})
        if self.human:
            self.human.begin_episode(self.env, pure=pure)
        warm = st.episodes < cfg.warmup_episodes
        human_chunks = policy_chunks = 0
        prev_human = False
        while True:
            actor_obs = self.steered.actor_obs(obs)
            cond = self.steered.encode(obs)
            if warm:
                z = torch.randn((1, *self.steered.noise_shape), generator=self.noise_gen)
            else:
                z = self.agent.act(self._actor_batch(actor_obs))
            proposed = self.steered.decode(z, cond)[0]
            decision = self.human.intervene(self.env, obs, proposed) if self.human else None
            corrected = decision is not None and decision.chunk is not None
            if corrected:
                chunk = decision.chunk
                z_store = None if cfg.supervision == "direct" else self._invert(chunk, cond, rs)
                rs.interventions += int(not prev_human)
            else:
                chunk, z_store = proposed, z[0]
            res = execute_chunk(self.env, chunk)
            next_actor_obs = self.steered.actor_obs(res.obs)
            transition = dict(terminated=res.terminated, truncated=res.truncated)
            if z_store is not None:
                self.rl_buffer.add(actor_obs, z_store, res.reward, next_actor_obs, **transition)
            if corrected:
                noise = z_store if z_store is not None else torch.zeros(self.steered.noise_shape)
                err = rs.inversion_mse[-1] if z_store is not None else float("nan")
                self.demo_buffer.add(
                    actor_obs,
                    noise,
                    res.reward,
                    next_actor_obs,
                    **transition,
                    action_h=chunk.astype(np.float32),
                    inversion_error=err,
                )
                human_chunks += 1
                rs.human_steps += res.steps
            else:
                policy_chunks += 1
            prev_human = corrected
            st.env_steps += res.steps
            st.chunks += 1
            rs.env_steps += res.steps
            bar.update(res.steps)
            if not warm and len(self.rl_buffer) > 0:
                self._update()
            obs = res.obs
            if res.terminated or res.truncated:
                break
        st.episodes += 1
        rs.episodes += 1
        rs.successes += int(res.terminated)
        rs.human_chunks += human_chunks
        rs.policy_chunks += policy_chunks
        if human_chunks == 0:
            rs.model_only += 1
        elif policy_chunks == 0:
            rs.pure_human += 1
        else:
            rs.mixed += 1

    # ------------------------------------------------------------------ evaluation
    def eval_agent(self) -> SteeredAgent:
        """The current adapted policy as an evaluation agent (deterministic actor output)."""
        agent = self.agent

        def noise_fn(actor_obs: dict[str, np.ndarray]) -> torch.Tensor:
            return agent.act(self._actor_batch(actor_obs), deterministic=True)

        return SteeredAgent(self.steered, noise_fn)

    def _evaluate(self, t0: float, *, base: bool = False) -> dict[str, Any]:
        """The 20-trial protocol on the adapted policy, or (``base=True``) on the frozen base policy
        with ``z ~ N(0, I)`` — the "initial policy" of Table 1."""
        start = time.perf_counter()
        agent = SteeredAgent(self.steered, seed=0) if base else self.eval_agent()
        report = evaluate(
            self.cfg.task,
            agent,
            obs_mode=self.cfg.obs_mode,
            shift=self.cfg.shift,
            seed=0,
            progress=False,
            policy_name="base" if base else self.cfg.method,
        )
        self.state.eval_seconds += time.perf_counter() - start
        rec = {
            "eval/id": report.id,
            "eval/ood": report.ood,
            "eval/overall": report.overall,
            "eval/policy": "base" if base else "adapted",
            "round": self.state.round,
            **self._clock(t0),
        }
        self.logger.log("eval", rec)
        return rec

    def _clock(self, t0: float) -> dict[str, float]:
        wall = self.state.wall_seconds + (time.perf_counter() - t0)
        return {
            "env_steps": self.state.env_steps,
            "robot_seconds": self.state.env_steps / CONTROL_HZ,
            "wall_seconds": wall,
            "train_seconds": wall - self.state.eval_seconds,
        }

    # ------------------------------------------------------------------ the run
    def run(self, *, max_rounds: int | None = None) -> dict[str, Any]:
        """Adapt until the interaction budget is spent (or ``max_rounds`` more rounds have run, for
        running a reproduction in pieces); returns (and writes) ``summary.json``."""
        cfg, st = self.cfg, self.state
        t0 = time.perf_counter()
        if st.round == 0 and st.episodes == 0:
            self._evaluate(t0, base=True)
        bar = tqdm(
            total=cfg.total_env_steps,
            initial=min(st.env_steps, cfg.total_env_steps),
            desc=f"{cfg.method} {cfg.task}",
            unit="step",
            disable=not self.progress,
        )
        stop_round = None if max_rounds is None else st.round + max_rounds
        while st.env_steps < cfg.total_env_steps and (stop_round is None or st.round < stop_round):
            rs = RoundStats()
            if self.human:
                self.human.begin_round(st.round)
            for e in range(cfg.episodes_per_round):
                if st.env_steps >= cfg.total_env_steps:
                    break
                pure = self.human is not None and e < cfg.pure_human_per_round
                self._episode(rs, pure=pure, bar=bar)
            st.round += 1
            train = {k: self._train_sums[k] / self._train_count[k] for k in self._train_sums}
            self._train_sums, self._train_count = {}, {}
            self.logger.log("round", {"round": st.round, **rs.record(), **train, **self._clock(t0)})
            if st.round % cfg.eval_every_rounds == 0 or st.env_steps >= cfg.total_env_steps:
                self._evaluate(t0)
            st.wall_seconds += time.perf_counter() - t0
            t0 = time.perf_counter()
            self._checkpoint()
        bar.close()
        return self.finish()

    def finish(self) -> dict[str, Any]:
        """Write ``summary.json``: final success, budget used, the frozen-policy check."""
        import json

        from unisteer.adapt.metrics import read_metrics

        evals = read_metrics(self.run_dir, "eval")
        rounds = read_metrics(self.run_dir, "round")
        after = policy_fingerprint(self.steered.policy)
        summary = {
            "config": self.cfg.to_dict(),
            "policy_dir": self.policy_dir,
            "initial": evals[0] if evals else None,
            "final": evals[-1] if evals else None,
            "env_steps": self.state.env_steps,
            "rounds": self.state.round,
            "episodes": self.state.episodes,
            "pure_human_per_round": float(np.mean([r["rollout/pure_human"] for r in rounds] or [0.0])),
            "demo_rows": len(self.demo_buffer),
            "policy_sha256_before": self.fingerprint,
            "policy_sha256_after": after,
            "policy_frozen": after == self.fingerprint,
        }
        (self.run_dir / "summary.json").write_text(json.dumps(summary, indent=2))
        return summary

    def close(self) -> None:
        self.logger.close()
        self.env.close()
