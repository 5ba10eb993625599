"""A pretrained pick_spoon base policy shared by the adaptation tests: the task base (`base="task"`,
about 20 s to build), not the default generalist warm-up (minutes)."""

from pathlib import Path

import pytest

from unisteer.adapt.config import AdaptConfig
from unisteer.adapt.pretrain import pretrain
from unisteer.adapt.run import RunBase
from unisteer.policies import FlowMatchingPolicy


@pytest.fixture(scope="session")
def runs_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("runs")


@pytest.fixture(scope="session")
def base_policy_dir(runs_dir) -> Path:
    spec = AdaptConfig(task="pick_spoon", base="task").pretrain_spec()
    return pretrain(spec, runs_dir=runs_dir, progress=False)


@pytest.fixture
def base_policy(base_policy_dir) -> FlowMatchingPolicy:
    return FlowMatchingPolicy.load(base_policy_dir)


@pytest.fixture(scope="session")
def default_base_policy_dir(runs_dir) -> Path:
    """The default base (the shipped generalist warmed up on the 30 pick_spoon demos; about a
    minute on a free core), for the tests of what the defaults claim."""
    return pretrain(AdaptConfig(task="pick_spoon").pretrain_spec(), runs_dir=runs_dir, progress=False)


@pytest.fixture
def no_evaluation(monkeypatch):
    """No 20-trial protocol at all, for the tests that read no evaluation (the protocol's own tests
    and tests/adapt/test_eval_modes.py cover it): each saves the base policy's two 20-trial runs."""
    monkeypatch.setattr(RunBase, "_evaluate", lambda self, t0, base=False: {})


@pytest.fixture
def few_eval_trials(monkeypatch):
    """The runs' evaluations are the real protocol's code on 3 of its 20 trials (0, 9 and 18: two
    ID placements and an OOD one), for the tests that check how evaluations are run and recorded,
    not what they measure."""
    import unisteer.adapt.run as run_module
    from unisteer.envs import task_class

    real = run_module.evaluate

    def three_trials(task, agent, **kw):
        return real(task, agent, **{**kw, "trials": task_class(task).eval_trials(seed=kw["seed"])[::9]})

    monkeypatch.setattr(run_module, "evaluate", three_trials)
