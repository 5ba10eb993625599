"""Where an episode runs: a real scene or the simulator, the training episodes' start
distribution, and the pose a real arm starts each episode from."""

from __future__ import annotations

from typing import Any

import numpy as np

from unisteer.adapt.config import AdaptConfig
from unisteer.envs import ID, OOD


def is_scene(robot: str) -> bool:
    """Whether ``robot`` names a real robot (:data:`unisteer.robots.scene.SCENES`), not a simulator
    behind the protocol."""
    from unisteer.robots.scene import SCENES

    return robot in SCENES


def check_scene_run(cfg: AdaptConfig) -> None:
    """``ValueError`` unless ``cfg`` can run on a real scene: image observations (a real scene has no
    object poses) and no simulated human (it plans on the simulator): a person on a takeover device,
    or a method without a human."""
    if cfg.obs_mode != "image":
        raise ValueError("a real robot is observed through its cameras: "
                         "use obs_mode='image' (--obs-mode image)")
    if cfg.uses_human and not cfg.takeover_device:
        raise ValueError("the simulated human plans on the simulator: on a real robot a person takes over "
                         "(--human DEVICE)")


def run_env(cfg: AdaptConfig, robot: str | None, robot_options: dict[str, Any] | None, human: Any, *,
            image_size: int) -> tuple[Any, Any]:
    """The environment a run's episodes are played on, and its human: the task's simulator
    (``robot`` None), the simulator behind the robot protocol (``robot`` a name of
    :data:`unisteer.robots.sim.ROBOTS`: the human is wrapped to read the robot's state), or a real
    scene (a name of :data:`unisteer.robots.scene.SCENES`, with ``robot_options``: the operator
    resets it and labels success; :func:`check_scene_run` first)."""
    if robot is not None and is_scene(robot):
        from unisteer.envs import task_class
        from unisteer.robots.scene import SCENES

        check_scene_run(cfg)
        home = task_home(task_class(cfg.task))
        return SCENES[robot](robot_options or {}, image_size=image_size, task_home=home), human
    from unisteer.envs import make

    env = make(cfg.task, obs_mode=cfg.obs_mode, shift=cfg.shift, image_size=image_size)
    if robot is None:
        return env, human
    from unisteer.robots.sim import attach_robot

    return attach_robot(robot, env, human)


def task_home(task_cls: Any) -> list[float]:
    """The pose a task's episodes start from, ``(7,)`` (its ``home_pos`` in m, the identity
    rotation, the gripper open): where a real scene's arm goes before each episode
    (:class:`~unisteer.robots.episodes.SceneConfig` ``home``), so the base policy starts where it
    was trained to."""
    return [*map(float, task_cls.default_config().home_pos), 0.0, 0.0, 0.0, 1.0]


def reset_training_episode(env: Any, task_cls: Any, rng: np.random.Generator, ood_fraction: float,
                           about: dict[str, Any] | None = None) -> dict[str, np.ndarray]:
    """Reset ``env`` for one training episode and return its first observation: a placement from
    ``task_cls``'s OOD region with probability ``ood_fraction``, else from its ID region, and the
    reset's seed, all drawn from ``rng`` (one fresh generator per episode keeps it stateless).
    ``about`` (what the episode is, for a real scene's operator:
    :func:`unisteer.robots.episodes.describe_episode`) goes to the reset as ``options["about"]``."""
    split = OOD if rng.random() < ood_fraction else ID
    placement = task_cls.region(split).sample(rng)
    options = {"placement": placement, **({"about": about} if about else {})}
    obs, _ = env.reset(seed=int(rng.integers(2**31 - 1)), options=options)
    return obs
