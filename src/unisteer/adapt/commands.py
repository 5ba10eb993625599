"""``unisteer pretrain`` and ``unisteer adapt``."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import torch

from unisteer.errors import UserError, device_arg, nonneg_int, one_line, positive_int, resume_dir


def _add_common(p: argparse.ArgumentParser) -> None:
    from unisteer.envs.registry import TASKS

    p.add_argument("--task", required=True, choices=sorted(TASKS))
    p.add_argument("--runs", type=Path, default=Path("runs"), help="cache of demos and base policies")
    p.add_argument(
        "--threads", type=positive_int, default=1, help="torch threads (1 is fastest for these small nets)"
    )
    p.add_argument("--no-progress", action="store_true")


def run_pretrain(args: argparse.Namespace) -> int:
    from unisteer.adapt.pretrain import PretrainSpec, pretrain

    torch.set_num_threads(args.threads)
    spec = PretrainSpec(
        args.task, args.n_demos, args.preset, args.seed, args.steps, args.demo_noise, args.demo_speed_jitter,
        obs_mode=args.obs_mode, base=args.base,
    )
    out = pretrain(spec, runs_dir=args.runs, force=args.force, progress=not args.no_progress)
    print(json.dumps({"checkpoint": str(out), **json.loads((out / "pretrain.json").read_text())}))
    return 0


def _parse_value(text: str):
    if text in ("None", "none"):
        return None
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def parse_sets(
    items: list[str] | None,
    *,
    groups: bool = True,
    known: dict[str, Any] | None = None,
    flag: str = "--set",
    what: str = "AdaptConfig fields",
) -> dict[str, Any]:
    """The one ``--set KEY=VALUE`` parser (``adapt``, ``demo``, ``experiment paper``; ``adapt
    --human-set`` with ``known`` = the device's fields).

    Values are JSON (``none`` is ``None``; anything that is not JSON is a string). Returns the
    overrides as a nested dict (``human.stall_chunks=6`` -> ``{"human": {"stall_chunks": 6}}``);
    every key must be a key of ``known`` (default: the :class:`AdaptConfig` fields), or of one of its
    dict-valued groups unless ``groups=False``. Raises :class:`UserError` naming ``flag`` and the item
    otherwise.
    """
    if known is None:
        from unisteer.adapt.config import AdaptConfig

        known = AdaptConfig().to_dict()
    defaults = known
    out: dict[str, Any] = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep:
            raise UserError(f"{flag} expects key=value, got {item!r}")
        *parents, leaf = key.split(".")
        if parents and not groups:
            raise UserError(f"{flag}: {key!r}: a group field cannot be set here, only top-level fields")
        level, target = defaults, out
        for name in parents:
            if not isinstance(level.get(name), dict):
                raise UserError(f"{flag}: unknown group {name!r} in {key!r}")
            level, target = level[name], target.setdefault(name, {})
        if leaf not in level:
            raise UserError(f"{flag}: unknown field {key!r}; {what}: {sorted(defaults)}")
        target[leaf] = _parse_value(value)
    return out


def device_fields(name: str) -> dict[str, Any]:
    """The options ``--human-set`` takes for the takeover device ``name``: its config's fields and
    ``teleop.<TeleopConfig field>`` (values: their defaults). ``UserError`` on an unknown device."""
    from dataclasses import asdict

    from unisteer.human.devices import DEVICES, TeleopConfig

    if name not in DEVICES:
        raise UserError(f"unknown takeover device {name!r}; registered: {sorted(DEVICES)}")
    return {**asdict(DEVICES[name][1]()), "teleop": asdict(TeleopConfig())}


def build_config(args: argparse.Namespace):
    """An :class:`AdaptConfig` from the flags and ``--set key=value`` overrides (``human.key=...``)."""
    from unisteer.adapt.config import AdaptConfig, merge_nested

    data = AdaptConfig(task=args.task, method=args.method, seed=args.seed, obs_mode=args.obs_mode).to_dict()
    if args.budget is not None:
        data["total_env_steps"] = args.budget
    if getattr(args, "learner", None) is not None:
        data["learner"] = args.learner
    merge_nested(data, parse_sets(args.set))
    human = getattr(args, "human", None)
    if human not in (None, "simulated"):
        data["takeover_device"] = human
        data["takeover_options"] = parse_sets(
            args.human_set, known=device_fields(human), flag="--human-set", what=f"{human} options"
        )
    elif getattr(args, "human_set", None):
        raise UserError("--human-set configures a takeover device: it needs --human NAME")
    try:
        cfg = AdaptConfig.from_dict(data)
    except (ValueError, TypeError) as err:
        raise UserError(f"bad configuration: {one_line(err)}") from None
    from unisteer.envs.registry import TASKS

    if cfg.task not in TASKS:
        raise UserError(f"unknown task {cfg.task!r}; known: {sorted(TASKS)}")
    return cfg


def run_adapt(args: argparse.Namespace) -> int:
    from unisteer.adapt import make_run
    from unisteer.adapt.accounting import RunPaused
    from unisteer.adapt.bases import BaseMismatchError
    from unisteer.adapt.rundir import RunDirError

    torch.set_num_threads(args.threads)
    cfg = build_config(args)
    mode = "" if cfg.obs_mode == "state" else f"-{cfg.obs_mode}"
    robot = getattr(args, "robot", None)
    robot_options = _robot_options(cfg, robot, getattr(args, "robot_set", None))
    policy = getattr(args, "policy", None)
    if policy is not None:
        _check_policy(policy, cfg)
    mode += f"-{robot}" if robot else ""
    mode += f"-{cfg.takeover_device}" if cfg.takeover_device else ""
    out = args.out or Path(args.runs) / "adapt" / f"{cfg.task}-{cfg.method}{mode}-seed{cfg.seed}"
    if args.resume:  # a missing run directory would be a fresh run, not a continued one
        resume_dir(out)
    if cfg.takeover_device:  # a missing device fails here, before anything is created or pretrained
        probe = cfg.takeover_source(horizon=1).device
        probe.open()
        probe.close()
    try:
        run = make_run(
            cfg,
            out,
            runs_dir=args.runs,
            resume=args.resume,
            progress=not args.no_progress,
            tensorboard=args.tensorboard,
            robot=robot,
            robot_options=robot_options,
            policy=policy,
            device=getattr(args, "device", "cpu"),
        )
    except (RunDirError, FileExistsError, BaseMismatchError) as err:
        raise UserError(one_line(err)) from None
    try:
        summary = run.run()
    except RunPaused as pause:  # the operator quit after a robot stop: resumable, not an error
        print(f"unisteer adapt: {pause}", file=sys.stderr)
        return 0
    finally:
        run.close()
    print(result_table(cfg.method, summary["initial"], summary["final"]))
    print(
        json.dumps(
            {
                "run_dir": str(out),
                "env_steps": summary["env_steps"],
                "policy_frozen": summary["policy_frozen"],
            }
        )
    )
    return 0


def _robot_options(cfg, robot: str | None, items: list[str] | None) -> dict[str, Any] | None:
    """The real robot's ``--robot-set`` options, checked with ``cfg`` before anything is created
    (``UserError``); None for no robot or a simulator behind the protocol."""
    from unisteer.adapt.episodes import check_scene_run, is_scene

    if robot is None or not is_scene(robot):
        if items:
            raise UserError("--robot-set configures a real robot: it needs --robot piper")
        return None
    from unisteer.robots.scene import check_scene_options, scene_options

    options = parse_sets(items, known=scene_options(robot), flag="--robot-set", what=f"{robot} options")
    try:
        check_scene_run(cfg)
        check_scene_options(robot, options)
    except ValueError as err:
        raise UserError(f"--robot {robot}: {one_line(err)}") from None
    return options


def _check_policy(spec, cfg) -> None:
    """``UserError`` unless the base of ``spec`` (:class:`~unisteer.adapt.bases.BaseSpec`) can run
    ``cfg.method`` and, for a checkpoint directory, loads (ours) and can drive ``cfg``'s
    observations; a server is not contacted here."""
    from unisteer.adapt.bases import check_spec_method

    check_spec_method(spec, cfg.method)
    if spec.kind == "unisteer":
        from unisteer.policies import FlowMatchingPolicy

        try:
            images = FlowMatchingPolicy.load(spec.target).config.use_images
        except (OSError, ValueError) as err:
            raise UserError(f"--policy {spec.target}: {one_line(err)}") from None
    elif spec.kind == "lerobot":
        features = json.loads((Path(spec.target) / "config.json").read_text()).get("input_features") or {}
        images = any(str(k).startswith("observation.images.") for k in features)
    else:
        return
    if images != (cfg.obs_mode == "image"):
        reads = "cameras" if images else "the state vector"
        raise UserError(f"--policy {spec.target}: the policy reads {reads}; pass --obs-mode "
                        f"{'image' if images else 'state'}")


MODE_LABELS = {"initial": {"mode": "z = 0", "sample": "z ~ N(0, I)"}}
"""How each evaluation mode reads for the frozen base (an adapted noise actor: its mean / a draw)."""


def result_table(method: str, initial: dict[str, Any] | None, final: dict[str, Any] | None) -> str:
    """The before/after table ``adapt`` and ``demo`` print: one row per policy and evaluation mode
    (the frozen base decoded from z = 0 and from z ~ N(0, I); the adapted policy's ``mode`` and
    ``sample``), each split as ``success % [95 % Wilson interval] (successes/trials)``; ``-`` for
    an evaluation that did not run (``initial`` None: ``base_eval`` off)."""
    from unisteer.adapt.config import EVAL_MODES
    from unisteer.eval import wilson

    def cell(rec: dict[str, Any] | None, mode: str, split: str) -> str:
        if rec is None:
            return "-"
        k, n = rec.get(f"eval/{mode}/{split}_successes"), rec.get(f"eval/{mode}/{split}_trials")
        if k is None or not n:
            return "-"
        lo, hi = wilson(int(k), int(n))
        return f"{100 * k / n:.0f}% [{100 * lo:.0f}-{100 * hi:.0f}] ({k}/{n})"

    lines = ["| policy | noise | ID | OOD | Overall |", "|---|---|---|---|---|"]
    for name, rec in (("initial", initial), (method, final)):
        for mode in EVAL_MODES:
            label = MODE_LABELS.get(name, {}).get(mode, mode)
            cells = " | ".join(cell(rec, mode, split) for split in ("id", "ood", "overall"))
            lines.append(f"| {name} | {label} | {cells} |")
    return "\n".join(lines)


def _bound(text: str) -> float | None:
    if text.lower() in ("none", "inf", "exact"):
        return None
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"a bound must be > 0 (or 'none'), got {text!r}")
    return value


def _base_spec(text: str):
    """argparse type of ``--policy``: a base spec (:func:`unisteer.adapt.bases.parse_base`)."""
    from unisteer.adapt.bases import parse_base

    return parse_base(text)


def run_ceiling(args: argparse.Namespace) -> int:
    from unisteer.adapt.bases import BASES, BaseSpec, build_base
    from unisteer.adapt.ceiling import steering_ceiling
    from unisteer.adapt.config import AdaptConfig
    from unisteer.adapt.pretrain import pretrain

    torch.set_num_threads(args.threads)
    if args.policy is not None and not BASES[args.policy.kind].can_invert:
        raise UserError(f"--policy {args.policy}: the ceiling inverts the expert's chunks through the base's "
                        f"velocity, and the {args.policy.kind} base only decodes G(s, z)")
    if args.policy is None:
        spec = AdaptConfig(task=args.task).pretrain_spec()
        path = pretrain(spec, runs_dir=args.runs, progress=not args.no_progress)
        args.policy = BaseSpec("unisteer", str(path))
    name = args.policy.target if args.policy.kind == "unisteer" else str(args.policy)
    base = build_base(args.policy, device=args.device, task=args.task)
    rows = steering_ceiling(args.task, base, args.bounds, progress=not args.no_progress)
    if args.json:
        print(json.dumps({"task": args.task, "policy": name, "rows": rows}, indent=1))
        return 0
    print(f"steering ceiling of {name} on {args.task} (oracle in-bound noise, 20 trials)")
    print("| bound | ID | OOD | Overall | action MSE of executed chunks (mean) |\n|---|---|---|---|---|")
    for r in rows:
        cells = ["-" if r[k] is None else f"{100 * r[k]:.0f}%" for k in ("id", "ood", "overall")]
        bound = "exact" if r["bound"] is None else f"{r['bound']:g}"
        print(f"| {bound} | " + " | ".join(cells) + f" | {r['handled_mse_mean']:.3g} |")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """The ``pretrain``, ``adapt`` and ``ceiling`` commands."""
    _register_pretrain(sub)
    _register_adapt(sub)
    _register_ceiling(sub)


def _register_pretrain(sub: argparse._SubParsersAction) -> None:
    from unisteer.adapt.config import AdaptConfig
    from unisteer.policies.presets import PRESETS as POLICY_PRESETS

    p = sub.add_parser("pretrain", help="fit the frozen base policy to a task's demonstrations")
    _add_common(p)
    p.add_argument("--n-demos", type=positive_int, default=30)
    p.add_argument("--preset", default="cpu", choices=sorted(POLICY_PRESETS), help="policy preset")
    p.add_argument("--seed", type=nonneg_int, default=0)
    p.add_argument("--steps", type=positive_int, default=None, help="gradient steps (default: the preset's)")
    recipe = AdaptConfig()  # the demonstration recipe that `unisteer adapt` pretrains with
    p.add_argument(
        "--demo-noise", type=float, default=recipe.demo_noise, help="demonstrator position noise std (m)"
    )
    p.add_argument(
        "--demo-speed-jitter",
        type=float,
        default=recipe.demo_speed_jitter,
        help="per-episode speed factor 1+U(-j,j)",
    )
    p.add_argument(
        "--force", action="store_true",
        help="retrain even if a checkpoint exists (a generalist base: the generalist too; ~20 min)",
    )
    p.add_argument(
        "--obs-mode", choices=("state", "image"), default="state",
        help="state (object poses) or image (side + wrist cameras + proprio; its own checkpoint)",
    )
    p.add_argument(
        "--base", choices=("task", "generalist", "generalist_strict"), default="generalist",
        help="generalist (default, as adapt): warm the multi-task generalist up on the demos (the "
        "shipped generalist, or pretrained on the simulated corpus if absent); task: fit the demos alone",
    )
    p.set_defaults(func=run_pretrain)


def _register_adapt(sub: argparse._SubParsersAction) -> None:
    from unisteer.adapt.config import METHODS

    a = sub.add_parser("adapt", help=f"adapt the frozen base policy online ({', '.join(METHODS)})")
    _add_common(a)
    a.add_argument("--method", choices=METHODS, default="unisteer")
    a.add_argument("--seed", type=nonneg_int, default=0)
    a.add_argument("--budget", type=positive_int, default=None, help="interaction budget in env steps")
    a.add_argument(
        "--obs-mode", choices=("state", "image"), default="state",
        help="state (object poses) or image (side + wrist cameras + proprio; pretrains an image "
        "policy); what the noise actor reads in image mode: --set actor_obs=prefix|cnn",
    )
    a.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="override an AdaptConfig field (JSON value), e.g. --set noise_bound=2.5 "
        "--set human.off_course_distance=0.08",
    )
    a.add_argument(
        "--out", type=Path, default=None,
        help="run directory (default runs/adapt/<task>-<method>[-image][-<robot>][-<device>]-seed<seed>)",
    )
    a.add_argument(
        "--learner", choices=("sync", "async"), default=None,
        help="sync (default): updates after each chunk, in the control loop; async: a learner thread "
        "trains while the actor acts at 30 Hz real time (docs/async.md)",
    )
    _add_robot_and_human(a)
    a.add_argument("--resume", action="store_true", help="continue the run in --out from its checkpoint")
    a.add_argument("--tensorboard", action="store_true", help="also write TensorBoard events")
    a.set_defaults(func=run_adapt)


def _add_robot_and_human(a: argparse.ArgumentParser) -> None:
    """``adapt``'s robot, base policy and human options."""
    from unisteer.human.devices import DEVICES
    from unisteer.robots.scene import SCENES
    from unisteer.robots.sim import ROBOTS

    a.add_argument(
        "--robot", choices=sorted({*ROBOTS, *SCENES}), default=None,
        help="drive the task through the robot protocol and its safety layer (sim-piper: the simulator "
        "with the Piper's limits; piper: the real arm on a real scene, with --obs-mode image, --human "
        "DEVICE and --robot-set; docs/real_robot.md); default: the simulator directly",
    )
    a.add_argument(
        "--robot-set", action="append", metavar="KEY=VALUE",
        help="a real robot's option (JSON value): piper.<PiperConfig field>, cameras.side|wrist (an "
        "OpenCV device or 'fake'), safety.<SafetyConfig field>, max_steps, operator (console)",
    )
    a.add_argument(
        "--policy", type=_base_spec, default=None, metavar="SPEC",
        help="the frozen base instead of the one adapt pretrains: unisteer:DIR (or a bare DIR: "
        "config.json + model.safetensors), lerobot:DIR (a LeRobot pi0/pi05/smolvla checkpoint) or "
        "openpi:HOST:PORT (a policy server; dsrl only); docs/adapters.md",
    )
    a.add_argument("--device", type=device_arg, default="cpu",
                   help="where the base policy computes (cpu, cuda, cuda:1, ...); the noise goes there")
    a.add_argument(
        "--human", choices=["simulated", *sorted(DEVICES)], default="simulated",
        help="who takes over: the simulated human (default) or a person on a takeover device "
        "(docs/devices.md); a person's corrections are kept on resume, not replayed",
    )
    a.add_argument(
        "--human-set", action="append", metavar="KEY=VALUE",
        help="a takeover-device option (JSON value): a field of its config, or teleop.<field> for the "
        "speeds and the operator frame, e.g. --human-set channel=can1 --human-set teleop.max_lin_speed=0.1",
    )


def _register_ceiling(sub: argparse._SubParsersAction) -> None:
    from unisteer.rl.config import DEFAULT_NOISE_BOUND

    c = sub.add_parser(
        "ceiling",
        help="success of oracle in-bound noise: what noise steering of a base policy can reach",
        description="At every chunk, invert the expert's next chunk through the frozen decoder, "
        "bring the noise inside the bound as UniSteer's SFT targets are, and execute it. The "
        "success is an upper bound for a noise actor at that bound.",
    )
    _add_common(c)
    c.add_argument(
        "--policy", type=_base_spec, default=None, metavar="SPEC",
        help="base policy: unisteer:DIR or a bare DIR, or lerobot:DIR (default: the one adapt pretrains)",
    )
    c.add_argument("--device", type=device_arg, default="cpu",
                   help="where the base policy computes (cpu, cuda, ...)")
    c.add_argument(
        "--bounds", type=_bound, nargs="+", default=[DEFAULT_NOISE_BOUND, 4.0, None],
        help="noise bounds b; 'none' = exact"
    )
    c.add_argument("--json", action="store_true")
    c.set_defaults(func=run_ceiling)
