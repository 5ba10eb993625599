"""Real robots the adaptation loop drives by name (``unisteer adapt --robot piper``).

:data:`SCENES` maps a name to the function that builds its :class:`~unisteer.robots.episodes.SceneEnv`
(driver, cameras, safety layer, operator) from the options of ``--robot-set KEY=VALUE``
(:func:`scene_options` lists them with their defaults). :data:`OPERATORS` maps an operator name to
its constructor. Nothing here imports a driver library until a scene is built.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, replace
from typing import Any

from unisteer.robots.episodes import ConsoleOperator, Operator, SceneConfig, SceneEnv, ScriptedOperator
from unisteer.robots.safety import SafeRobot, SafetyConfig

OPERATORS: dict[str, Callable[[], Operator]] = {
    "console": ConsoleOperator,
    "scripted": lambda: ScriptedOperator([]),  # a dry run: resets are instant, nothing succeeds
}
"""Who resets the scene and labels success (``--robot-set operator=NAME``)."""

PIPER_DEFAULT_INTERFACE = "socketcan"
"""``PiperConfig.interface``'s default (the robot's CAN)."""

PIPER_CAMERAS = {"side": 0, "wrist": 1}
"""The tasks' two cameras and the OpenCV device each opens by default (``/dev/video0``, ``1``);
``"fake"`` is :class:`~unisteer.robots.cameras.FakeCamera` (a dry run)."""


def _piper_fields() -> dict[str, Any]:
    from unisteer.robots.piper import PiperConfig  # no SDK import: the dataclass only

    return {k: v for k, v in asdict(PiperConfig()).items() if k != "calibration"}


def _piper_safety() -> dict[str, Any]:
    from unisteer.robots.piper import PIPER_SAFETY  # no SDK import: the constant only

    return asdict(PIPER_SAFETY)


def scene_options(name: str) -> dict[str, Any]:
    """The options ``--robot-set`` takes for the robot ``name``, with their defaults: ``piper.<f>``
    (``PiperConfig`` fields), ``cameras.<side|wrist>`` (an OpenCV device index or path, or
    ``"fake"``), ``safety.<f>`` (``SafetyConfig`` fields; the defaults are the real arm's
    conservative :data:`~unisteer.robots.piper.PIPER_SAFETY`, not the simulator's), ``max_steps``
    (per episode), ``calibration`` (the file of ``unisteer robot calibrate``: the task frame,
    the gripper's orientation, the home pose and the workspace box; ``"builtin"``: the built-in
    frame, knowingly; None — the default — refuses a real arm, a virtual bus runs as it is),
    ``home`` (the pose each episode starts from: ``"calibrated"`` — the calibration's home, or the
    task's start pose without one —, a ``(7,)`` list, or None for no move) and ``home_speed``
    (:class:`~unisteer.robots.episodes.SceneConfig`), ``operator`` (:data:`OPERATORS`) and
    ``virtual_arm`` (a dry run: a
    :class:`~unisteer.robots.virtual_piper.VirtualPiper` answers in this process on python-can's
    virtual bus, ``piper.interface`` set to ``virtual``). ``KeyError`` for an unknown robot."""
    if name not in SCENES:
        raise KeyError(f"unknown robot {name!r}; known: {sorted(SCENES)}")
    return {
        "piper": _piper_fields(),
        "cameras": dict(PIPER_CAMERAS),
        "safety": _piper_safety(),
        "max_steps": SceneConfig().max_steps,
        "calibration": None,
        "home": "calibrated",
        "home_speed": SceneConfig().home_speed,
        "operator": "console",
        "virtual_arm": False,
    }


def _merged(options: dict[str, Any], name: str) -> dict[str, Any]:
    out = scene_options(name)
    for key, value in options.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = {**out[key], **value}
        else:
            out[key] = value
    return out


def _camera(source: Any, size: int):
    """A camera by its ``cameras.*`` option: ``"fake"``, a video file (read directly), or a
    device (an index or a ``/dev/`` path: read on a grab thread, :class:`GrabbedCamera`)."""
    from unisteer.robots.cameras import FakeCamera, GrabbedCamera, OpenCVCamera

    if source == "fake":
        return FakeCamera(size=size)
    camera = OpenCVCamera(source, size=size)
    live = isinstance(source, int) or str(source).startswith("/dev/")
    return GrabbedCamera(camera, name=f"camera {source!r}") if live else camera


UNCALIBRATED = ("the Piper is not calibrated: lead it through `unisteer robot calibrate --out "
                "calibration.json` (docs/real_robot.md, section 5) and pass --robot-set "
                "calibration=calibration.json (calibration=builtin runs on the built-in frame, knowingly)")


def _calibrated(options: dict[str, Any], opts: dict[str, Any],
                task_home: Any) -> tuple[Any, Any, dict[str, Any]]:
    """``(PiperCalibration or None for the built-in one, home, safety options)`` from the
    ``calibration`` option: its file's frame, home and workspace box (the box unless
    ``safety.workspace_*`` was given); ``ValueError`` for a real arm without a calibration."""
    from unisteer.robots.calibrate import calibration_fields, read_calibration

    choice, safety, home = opts["calibration"], dict(opts["safety"]), opts["home"]
    if choice is None and opts["piper"].get("interface") != "virtual":
        raise ValueError(UNCALIBRATED)
    doc = read_calibration(choice) if choice not in (None, "builtin") else None
    given = options.get("safety", {})
    if doc is not None:
        for key in ("workspace_low", "workspace_high"):
            if key not in given:
                safety[key] = doc[key]
    if home == "calibrated":
        home = doc["home"] if doc is not None else task_home
    return (calibration_fields(doc) if doc is not None else None), home, safety


def _configs(options: dict[str, Any],
             task_home: Any = None) -> tuple[dict[str, Any], Any, SafetyConfig, SceneConfig]:
    """The merged options and the ``PiperConfig``, ``SafetyConfig`` and ``SceneConfig`` they make
    (``task_home``: the task's start pose, the home without a calibration); ``ValueError`` on a bad
    option (nothing is opened)."""
    from unisteer.robots.piper import PiperConfig

    opts = _merged(options, "piper")
    if opts["virtual_arm"]:
        if opts["piper"].get("interface", "virtual") not in ("virtual", PIPER_DEFAULT_INTERFACE):
            raise ValueError("virtual_arm answers on python-can's virtual bus: leave piper.interface alone")
        opts["piper"] = {**opts["piper"], "interface": "virtual"}
    if opts["operator"] not in OPERATORS:
        raise ValueError(f"unknown operator {opts['operator']!r}; known: {sorted(OPERATORS)}")
    calibration, home, safety_opts = _calibrated(options, opts, task_home)
    try:
        piper_config = PiperConfig(**opts["piper"])
        if calibration is not None:
            piper_config = replace(piper_config, calibration=calibration)
        limits = {k: tuple(v) if isinstance(v, list) else v for k, v in safety_opts.items()}
        safety = SafetyConfig(**limits)
        scene = SceneConfig(max_steps=int(opts["max_steps"]), home=home, home_speed=float(opts["home_speed"]))
    except TypeError as err:
        raise ValueError(str(err)) from None
    return opts, piper_config, safety, scene


def piper_scene(options: dict[str, Any], *, image_size: int, task_home: Any = None) -> SceneEnv:
    """The Piper (``PiperRobot`` over piper_sdk) with its cameras at ``image_size`` px behind the
    safety layer, connected, and the operator: a :class:`SceneEnv`. ``ValueError`` on a bad option
    (before anything is opened); the driver's and cameras' errors (``RobotError``) as they come."""
    from unisteer.robots.piper import PiperRobot

    opts, piper_config, safety, scene = _configs(options, task_home)
    closers = []
    if opts["virtual_arm"]:
        from unisteer.robots.virtual_piper import VirtualPiper

        closers.append(VirtualPiper(piper_config.can_name).start().close)
    cameras = {key: _camera(src, image_size) for key, src in opts["cameras"].items()}
    safe = SafeRobot(PiperRobot(piper_config, cameras=cameras), safety)
    try:
        safe.connect()
    except BaseException:
        for close in closers:
            close()
        raise
    settings = {"robot": "piper", "options": opts, "piper": asdict(piper_config), "safety": asdict(safety),
                "scene": asdict(scene), "image_size": int(image_size)}
    return SceneEnv(safe, OPERATORS[opts["operator"]](), config=scene, name="piper", closers=closers,
                    settings=settings)


SCENES: dict[str, Callable[..., SceneEnv]] = {"piper": piper_scene}
"""Real robots by name (``unisteer adapt --robot NAME``): ``f(options, image_size=S, task_home=(7,))
-> SceneEnv``."""

CHECKS: dict[str, Callable[[dict[str, Any]], object]] = {"piper": _configs}
"""Per robot: ``f(options)`` raising ``ValueError`` on a bad option, opening nothing."""


def check_scene_options(name: str, options: dict[str, Any]) -> None:
    """``ValueError`` unless ``options`` build valid configs for the robot ``name`` (nothing is
    opened): what a command checks before it creates anything."""
    if name not in CHECKS:
        raise ValueError(f"unknown robot {name!r}; known: {sorted(SCENES)}")
    CHECKS[name](options)
