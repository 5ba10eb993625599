"""What every adaptation method shares: the run directory, the frozen base policy, the episode
start distribution, rounds, evaluation, the clock, checkpoints and the summary.

A method subclasses :class:`RunBase` and implements ``_build`` (its learners and buffers),
``_play_round`` (collect one round of episodes and learn), ``eval_agent(mode)`` (the current
policy in evaluation mode ``"mode"`` or ``"sample"``, see :mod:`unisteer.adapt.evaluation`) and
``_extra_state`` / ``_load_extra_state`` (what its checkpoint adds).

**On a real scene a stop pauses the run** (docs/real_robot.md, "Faults and stops"). The scene's
``reset`` — of a training episode or of an evaluation trial — meets a latched stop and hands it to
:meth:`RunBase._on_stop`: a ``stop`` metrics record, then the operator's choice. *Continue*: the
arm is released and the reset is tried again (an evaluation trial a stop ended is run again,
:data:`unisteer.eval.protocol.MAX_RERUNS`). *Quit*: :class:`RunPaused` ends the round at the
episodes it completed (its round record, then the checkpoint; the round's evaluation, if one was
due, runs first when the run is resumed) and the command exits 0 with the ``--resume`` line. On a
scene the checkpoint is also written before each evaluation, so a quit during one keeps the round.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from unisteer.adapt.accounting import LoopState, RoundStats, RunPaused
from unisteer.adapt.bases import BaseSpec, as_spec, build_base, check_base_method, check_drives, check_horizon
from unisteer.adapt.checkpoint import load_checkpoint, path_in_run, save_checkpoint
from unisteer.adapt.config import EVAL_MODES, AdaptConfig
from unisteer.adapt.episodes import is_scene, reset_training_episode, run_env
from unisteer.adapt.evaluation import eval_record, flow_agent
from unisteer.adapt.learner import steered_policy
from unisteer.adapt.metrics import MetricLogger, read_metrics, set_aside_metrics
from unisteer.adapt.pretrain import pretrain
from unisteer.adapt.rundir import (
    ReplayCheck,
    RunDirError,
    config_text,
    read_config_json,
    record_robot,
    report_replay,
    resume_totals,
)
from unisteer.constants import CONTROL_HZ
from unisteer.envs import task_class
from unisteer.errors import one_line
from unisteer.eval.protocol import Agent, evaluate
from unisteer.files import write_atomic
from unisteer.policies import FlowMatchingPolicy
from unisteer.policies.generator import FrozenGenerator


class RunBase:
    """One run of a method in ``run_dir`` (new, or resumed from its checkpoint with ``resume=True``).

    Args:
        cfg: the run's configuration.
        run_dir: where config.json, metrics.jsonl, checkpoint.pt and summary.json go.
        runs_dir: the shared cache of demonstrations and pretrained base policies.
        policy: the base policy (skips pretraining): a frozen generator already built (the built-in
            policy or an adapter, :mod:`unisteer.policies.generator`), or a ``--policy`` spec
            (``unisteer:DIR``, a bare DIR, ``lerobot:DIR``, ``openpi:HOST:PORT``;
            :mod:`unisteer.adapt.bases`). A method that cannot run on it (the DAgger variants on
            a base unisteer cannot fine-tune; UniSteer on one without a velocity) is refused here,
            with a one-line ``ValueError``, before anything is created.
        device: where a base built here computes (``"cpu"``, ``"cuda"``); the noise goes there.
        robot: drive the task through the robot protocol and its safety layer, by a name of
            :data:`unisteer.robots.sim.ROBOTS` (``"sim-piper"``: the simulator behind the protocol)
            or of :data:`unisteer.robots.scene.SCENES` (``"piper"``: the real arm on a real scene,
            whose operator resets it and labels success; image mode and a person on a takeover
            device, or no human; the evaluations run on the scene too); None drives the env directly.
        robot_options: the real robot's options (:func:`unisteer.robots.scene.scene_options`).
    """

    def __init__(
        self,
        cfg: AdaptConfig,
        run_dir: Path,
        *,
        runs_dir: Path = Path("runs"),
        policy: FrozenGenerator | BaseSpec | str | Path | None = None,
        resume: bool = False,
        progress: bool = True,
        tensorboard: bool = False,
        robot: str | None = None,
        robot_options: dict[str, Any] | None = None,
        device: str = "cpu",
    ) -> None:
        self.cfg = cfg
        self.run_dir = Path(run_dir)
        self.runs_dir = Path(runs_dir)
        self.progress = progress
        if self.run_dir.exists() and any(self.run_dir.iterdir()) and not resume:
            raise FileExistsError(f"{self.run_dir} is not empty; pass resume=True (--resume) to continue it")
        # A resumed run's files are checked before anything is created or pretrained.
        ck = self._open_checkpoint() if resume else None
        policy = self._load_base(policy, device)
        check_base_method(policy, cfg.method)
        if self.base_kind != "unisteer":
            check_horizon(policy, cfg.execute_steps)
        self.steered = steered_policy(cfg, policy)
        self.fingerprint = policy.fingerprint()
        self.task_cls = task_class(cfg.task)
        self.human = cfg.make_human(self.steered.horizon)
        self.robot = robot
        self.scene = robot is not None and is_scene(robot)
        self.env, self.human = run_env(cfg, robot, robot_options, self.human, image_size=self.image_size)
        if self.base_kind != "unisteer":
            check_drives(policy, self.env)
        if hasattr(self.env, "stop_handler"):  # a real scene: a stop pauses at the next reset
            self.env.stop_handler = self._on_stop
        self.run_dir.mkdir(parents=True, exist_ok=True)  # once the policy, human and robot are there
        self.state = LoopState()
        self._train_sums: dict[str, float] = {}
        self._train_count: dict[str, int] = {}
        if ck is not None and ck.get("fingerprint") != self.fingerprint:
            raise RunDirError(f"{self.run_dir / 'checkpoint.pt'}: made with another base policy")
        self.replay: ReplayCheck | None = None
        self._resume_event: dict[str, Any] | None = None
        if resume:  # before _build reads the persisted data: rewind it to the checkpoint
            self.replay = self._rewind(ck)
        self._build(resume=resume)
        if ck is not None:
            self._restore(ck)
        if self.replay is not None:
            self._watch_replay(self.replay)
        write_atomic(self.run_dir / "config.json", config_text(cfg))
        self.logger = MetricLogger(self.run_dir, tensorboard=tensorboard)
        if self.scene:
            record_robot(self.run_dir, self.state, self.env.settings, resume=resume)
        if resume and self._resume_event is not None:
            self.logger.log("resume", self._resume_event)

    def _load_base(self, policy: FrozenGenerator | BaseSpec | str | Path | None,
                   device: str) -> FrozenGenerator:
        """The base policy (see the class docstring), with ``policy_dir`` (its directory as given,
        None for one in memory or a server), ``base_kind`` and ``base_address`` (a server's) set."""
        self.base_kind, self.base_address = "unisteer", None
        if policy is None:
            self.policy_dir: str | None = str(
                pretrain(self.cfg.pretrain_spec(), runs_dir=self.runs_dir, progress=self.progress)
            )
            return FlowMatchingPolicy.load(self.policy_dir, map_location=device)
        if isinstance(policy, (BaseSpec, str, Path)):  # a spec of the user's (a bare DIR: ours)
            spec = as_spec(policy)
            self.base_kind = spec.kind
            self.policy_dir = None if spec.path is None else spec.target
            self.base_address = spec.target if spec.path is None else None
            return build_base(spec, device=device, task=self.cfg.task, obs_mode=self.cfg.obs_mode)
        self.policy_dir = None
        self.base_kind = policy.kind
        return policy

    def _base_record(self) -> dict[str, Any]:
        """What the checkpoint and the summary add about a base that is not ours (nothing for ours)."""
        if self.base_kind == "unisteer":
            return {}
        return {"base_kind": self.base_kind, "base_address": self.base_address}

    @property
    def human_replays(self) -> bool:
        """Whether the human regenerates a replayed round exactly (the simulated human, from its
        checkpointed state) or not (a person): then the corrections given after the checkpoint are
        kept on resume instead of being set aside and regenerated."""
        return self.human is None or bool(getattr(self.human, "replayable", True))

    # ------------------------------------------------------------------ method hooks
    def _build(self, *, resume: bool) -> None:
        raise NotImplementedError

    def _play_round(self, rs: RoundStats, bar: tqdm) -> None:
        raise NotImplementedError

    def eval_agent(self, mode: str) -> Agent:
        """The current policy as a fresh evaluation agent, in ``mode`` ``"mode"`` (actor mean /
        ``z = 0``) or ``"sample"`` (actor sample / ``z ~ N(0, I)``, seeded): the contract of
        :mod:`unisteer.adapt.evaluation`; ``ValueError`` on another mode."""
        raise NotImplementedError

    def _extra_state(self) -> dict[str, Any]:
        return {}

    def _load_extra_state(self, ck: dict[str, Any]) -> None:
        return None

    def _persisted_rows(self) -> int:
        """Rows of correction data persisted outside the checkpoint (0 if none)."""
        return 0

    def _set_aside(self, keep_rows: int, *, replay: bool = True) -> ReplayCheck:
        """Keep the first ``keep_rows`` rows of the persisted correction data, move the rest (written
        after the checkpoint, by the round that is now replayed) to a side file, and return them as
        the records the replay is expected to regenerate. With ``replay=False`` (a person: the
        replayed round cannot regenerate them) every complete row is kept and counted in
        ``ReplayCheck.kept``; only a torn tail goes aside. Called on resume before ``_build``."""
        return ReplayCheck([])

    def _watch_replay(self, check: ReplayCheck) -> None:
        """Arrange for every record the method persists from now on to go through ``check.check``
        (methods that persist through their own code call it there instead)."""
        return None

    def _round_metrics(self) -> dict[str, float]:
        """Counters the method adds to every round record (e.g. its learner's update count)."""
        return {}

    # ------------------------------------------------------------------ shared pieces
    @property
    def image_size(self) -> int:
        """S of the cameras (image mode): the base policy's ``image_size`` (84 when it has none)."""
        size = self.steered.policy.image_size
        return 84 if size is None else int(size)

    def accumulate(self, metrics: dict[str, float]) -> None:
        """Add update metrics to the round's running means."""
        for k, v in metrics.items():
            self._train_sums[k] = self._train_sums.get(k, 0.0) + v
            self._train_count[k] = self._train_count.get(k, 0) + 1

    def start_episode(self, *, pure: bool = False) -> dict[str, np.ndarray]:
        """Reset the environment for training episode ``state.episodes``
        (:func:`reset_training_episode`, seeded by the run's seed and the episode's index); on a
        real scene the operator is told what it is (``pure``: a pure demonstration)."""
        cfg, st = self.cfg, self.state
        rng = np.random.default_rng([cfg.seed, st.episodes])
        about = None
        if self.scene:
            about = {"kind": "pure" if pure else "training", "round": st.round, "env_steps": st.env_steps,
                     "budget": cfg.total_env_steps, "warmup": st.episodes < cfg.warmup_episodes}
        return reset_training_episode(self.env, self.task_cls, rng, cfg.ood_fraction, about)

    def _clock(self, t0: float) -> dict[str, float]:
        wall = self.state.wall_seconds + (time.perf_counter() - t0)
        return {
            "env_steps": self.state.env_steps,
            "robot_seconds": self.state.env_steps / CONTROL_HZ,
            "wall_seconds": wall,
            "train_seconds": wall - self.state.eval_seconds,
        }

    def _evaluate(self, t0: float, *, base: bool = False) -> dict[str, Any]:
        """The ``eval_trials``-trial protocol on the current policy, or (``base=True``) on the
        frozen base policy — the "initial policy" of Table 1 — in both modes (``mode``: ``z = 0`` /
        the actor's mean; ``sample``: ``z ~ N(0, I)`` / the actor's sample). The headline
        ``eval/id|ood|overall`` are the ``eval_headline`` mode's; see
        :func:`~unisteer.adapt.evaluation.eval_record` for every key."""
        start = time.perf_counter()
        name = "base" if base else self.cfg.method
        reports = {}
        for mode in EVAL_MODES:
            reports[mode] = evaluate(
                self.cfg.task,
                flow_agent(self.steered, mode) if base else self.eval_agent(mode),
                obs_mode=self.cfg.obs_mode,
                image_size=self.image_size,
                shift=self.cfg.shift,
                seed=0,
                n_trials=self.cfg.eval_trials,
                progress=False,
                policy_name=f"{name} ({mode})",
                env=self.env if self.scene else None,  # a real scene: the operator sets each trial up
                about={"kind": "evaluation", "policy": "the base policy" if base else f"the {name} policy",
                       "mode": mode, "after_round": self.state.round} if self.scene else None,
            )
        self.state.eval_seconds += time.perf_counter() - start
        rec = {
            **eval_record(reports, self.cfg.eval_headline),
            "eval/policy": "base" if base else "adapted",
            "round": self.state.round,
            **self._clock(t0),
        }
        self.logger.log("eval", rec)
        return rec

    def _on_stop(self, stop: Exception) -> None:
        """A stop latched on the scene, met at the reset of a training episode or an evaluation
        trial: logged (``stop`` record: ``stop/kind``, ``stop/message`` and the scene's counts), then
        ``env.handle_stop`` asks the operator. Returns on continue (the arm released: the reset is
        tried again); raises :class:`RunPaused` on quit."""
        st = self.state
        self.logger.log("stop", {"round": st.round, "episodes": st.episodes, "env_steps": st.env_steps,
                                 "stop/kind": getattr(stop, "kind", type(stop).__name__),
                                 "stop/message": one_line(stop), **self.env.counters()})
        if not self.env.handle_stop(stop):
            raise RunPaused(f"the run paused after the robot stopped ({one_line(stop)}); continue it "
                            f"with: unisteer adapt --resume --out {self.run_dir} (and the same options)")

    def _close_round(self, rs: RoundStats, t0: float) -> dict[str, Any]:
        """Count the round just played (``rs``) and log its record."""
        st = self.state
        if self.human:
            rs.takeover_reasons = dict(getattr(self.human, "round_counts", {}))
        st.round += 1
        train = {k: self._train_sums[k] / self._train_count[k] for k in self._train_sums}
        self._train_sums, self._train_count = {}, {}
        record = {"round": st.round, **rs.record(), **train, **self._round_metrics(), **self._clock(t0)}
        if self.robot is not None:  # the safety layer's counts (since this process started)
            record.update(self.env.counters())
        self.logger.log("round", record)
        return record

    def _evaluation_due(self) -> bool:
        """Whether the round just closed is evaluated: every ``eval_every_rounds``, and the last."""
        st = self.state
        return st.round % self.cfg.eval_every_rounds == 0 or st.env_steps >= self.cfg.total_env_steps

    def _pause(self, rs: RoundStats, t0: float, bar: tqdm) -> None:
        """The operator quit mid-round: the episodes played so far close the round (its
        evaluation, if due, becomes ``eval_due``), then the checkpoint; nothing to write when the
        round had not started."""
        bar.close()
        if rs.episodes == 0:
            return
        self._close_round(rs, t0)
        self.state.eval_due = self._evaluation_due()
        self.state.wall_seconds += time.perf_counter() - t0
        self._checkpoint()

    # ------------------------------------------------------------------ checkpoints
    def _checkpoint(self) -> None:
        self.state.metrics_offset = self.logger.path.stat().st_size
        self.state.demo_rows = self._persisted_rows()
        save_checkpoint(
            {
                "config": self.cfg.to_dict(),
                "state": asdict(self.state),
                "fingerprint": self.fingerprint,
                "policy_dir": path_in_run(self.policy_dir, self.run_dir),
                "human": self.human.state_dict() if self.human else None,
                **self._base_record(),
                **self._extra_state(),
            },
            self.run_dir / "checkpoint.pt",
        )

    def _open_checkpoint(self) -> dict[str, Any] | None:
        """The run's checkpoint (``None`` before the first one), checked against this run's config,
        and ``config.json`` checked against the config (:class:`RunDirError`); the base policy's
        fingerprint is checked once the policy is loaded."""
        conf = self.run_dir / "config.json"
        if conf.exists():
            self._check_same_config(read_config_json(conf), conf)
        path = self.run_dir / "checkpoint.pt"
        if not path.exists():
            return None
        ck = load_checkpoint(path)
        self._check_same_config(ck["config"], path)
        read_metrics(self.run_dir, upto=ck["state"].get("metrics_offset", 0))  # MetricsError if damaged
        return ck

    def _check_same_config(self, saved: Any, path: Path) -> None:
        """``RunDirError`` unless ``saved`` (a stored config dict) is this run's config. Fields added
        to :class:`AdaptConfig` since the run was made take their defaults, so a run made before a
        new field still resumes when the command leaves that field at its default."""
        try:
            if not isinstance(saved, dict):
                raise TypeError("not a JSON object")
            theirs = json.loads(AdaptConfig.from_dict(saved).to_json())
        except (TypeError, ValueError) as err:
            raise RunDirError(f"{path}: not an adaptation config ({one_line(err)})") from None
        ours = json.loads(self.cfg.to_json())
        diff = sorted(k for k in set(theirs) | set(ours) if theirs.get(k) != ours.get(k))
        if diff:
            raise RunDirError(f"{path}: the run was made with another config (differs in: {diff})")

    def _rewind(self, ck: dict[str, Any] | None) -> ReplayCheck:
        """Bring the run directory back to the checkpoint (to the start without one): the metrics
        and the correction data written after it are moved to side files (never cut in place), and
        the correction records are kept to check the replayed round against (``resume.jsonl``)."""
        state = LoopState(**ck["state"]) if ck else LoopState()
        metrics_aside, metrics_torn, metrics_torn_bytes = set_aside_metrics(
            self.run_dir / "metrics.jsonl", state.metrics_offset)
        check = self._set_aside(state.demo_rows, replay=self.human_replays)
        self._resume_event = None
        if ck or metrics_aside or metrics_torn or check.expected or check.torn_bytes or check.kept:
            event = {"event": "resume", "round": state.round, "env_steps": state.env_steps,
                     **check.record(), "metrics_aside": metrics_aside, "metrics_torn_file": metrics_torn,
                     "metrics_torn_bytes": metrics_torn_bytes}
            with (self.run_dir / "resume.jsonl").open("a") as f:
                f.write(json.dumps(event) + "\n")
        if metrics_aside or metrics_torn or check.expected or check.torn_bytes or check.kept:
            # what was moved aside, counted in metrics.jsonl too (kind "resume"; a straight run, or
            # a resume from a checkpoint with nothing written after it, has none)
            self._resume_event = {"round": state.round, "env_steps": state.env_steps,
                                  "resume/set_aside_records": len(check.expected),
                                  "resume/kept_rows": check.kept,
                                  "resume/torn_bytes": check.torn_bytes,
                                  "resume/torn_records": int(check.torn_bytes > 0),
                                  "resume/metrics_set_aside": int(metrics_aside is not None),
                                  "resume/metrics_torn_records": int(metrics_torn is not None),
                                  "resume/metrics_torn_bytes": metrics_torn_bytes}
        parts = []
        if check.expected:
            parts.append(f"{len(check.expected)} correction records written since the last checkpoint "
                         f"moved to {check.side_file}, to be regenerated by the replayed round")
        if check.kept:
            parts.append(f"{check.kept} correction rows given since the last checkpoint kept (a person "
                         f"cannot replay the round; its robot time is not counted again)")
        if check.torn_bytes:
            parts.append(f"a torn final record ({check.torn_bytes} bytes) moved to {check.torn_file}")
        if metrics_torn:
            parts.append(f"a torn final metrics record ({metrics_torn_bytes} bytes) moved to {metrics_torn}")
        if parts:
            print(f"resume from round {state.round}: " + "; ".join(parts), file=sys.stderr)
        return check

    def _restore(self, ck: dict[str, Any]) -> None:
        self.state = LoopState(**ck["state"])
        if self.human and ck["human"]:
            self.human.load_state_dict(ck["human"])
        self._load_extra_state(ck)

    def _report_replay(self) -> None:
        """After the replayed round's checkpoint: :func:`~unisteer.adapt.rundir.report_replay`."""
        check, self.replay = self.replay, None
        report_replay(self.run_dir, self.state.round, check)

    # ------------------------------------------------------------------ the run
    def run(self, *, max_rounds: int | None = None) -> dict[str, Any]:
        """Adapt until the interaction budget is spent (or ``max_rounds`` more rounds have run, for
        running a reproduction in pieces); returns (and writes) ``summary.json``."""
        cfg, st = self.cfg, self.state
        t0 = time.perf_counter()
        if st.round == 0 and st.episodes == 0 and cfg.base_eval:
            self._evaluate(t0, base=True)
        if st.eval_due:  # a scene paused before the last round's evaluation
            self._evaluate(t0)
            st.eval_due = False
            self._checkpoint()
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
            try:
                self._play_round(rs, bar)
            except RunPaused:
                self._pause(rs, t0, bar)
                raise
            self._close_round(rs, t0)
            if self._evaluation_due():
                if self.scene:  # a quit during the evaluation keeps the round
                    st.eval_due = True
                    self._checkpoint()
                self._evaluate(t0)
                st.eval_due = False
            st.wall_seconds += time.perf_counter() - t0
            t0 = time.perf_counter()
            self._checkpoint()
            self._report_replay()
        bar.close()
        return self.finish()

    def finish(self) -> dict[str, Any]:
        """Write ``summary.json``: first and last evaluation, budget used, the frozen-policy check."""
        evals = read_metrics(self.run_dir, "eval")
        base = [e for e in evals if e.get("eval/policy") == "base"]
        rounds = read_metrics(self.run_dir, "round")
        after = self.steered.policy.fingerprint()
        summary = {
            "config": self.cfg.to_dict(),
            "policy_dir": path_in_run(self.policy_dir, self.run_dir),  # relative to the run dir
            **self._base_record(),
            "initial": base[0] if base else None,  # none when base_eval is off
            "final": evals[-1] if evals else None,
            "env_steps": self.state.env_steps,
            "rounds": self.state.round,
            "episodes": self.state.episodes,
            "pure_human_per_round": float(np.mean([r["rollout/pure_human"] for r in rounds] or [0.0])),
            "correction_rows": self._persisted_rows(),
            "policy_sha256_before": self.fingerprint,
            "policy_sha256_after": after,
            "policy_frozen": after == self.fingerprint,
            "resumes": resume_totals(self.run_dir),
        }
        write_atomic(self.run_dir / "summary.json", json.dumps(summary, indent=2))
        return summary

    def close(self) -> None:
        self.logger.close()
        self.env.close()
