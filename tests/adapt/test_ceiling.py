"""The steering ceiling: oracle in-bound noise reproduces the expert exactly without a bound and
only approximately with one; bad bounds are refused."""

import argparse

import numpy as np
import pytest

from unisteer.adapt.ceiling import OracleSteeringAgent
from unisteer.adapt.commands import _bound
from unisteer.adapt.steered import SteeredPolicy
from unisteer.envs.pick_spoon import PickSpoon
from unisteer.eval.protocol import evaluate


@pytest.fixture
def first_id_trial():
    return [PickSpoon.eval_trials()[0]]


def test_exact_inverse_oracle_is_the_expert(base_policy, first_id_trial):
    agent = OracleSteeringAgent(SteeredPolicy(base_policy), "pick_spoon", None)
    expert = evaluate("pick_spoon", _ExpertProbe(), trials=first_id_trial, progress=False)
    report = evaluate("pick_spoon", agent, trials=first_id_trial, progress=False)
    assert expert.overall == 1.0
    assert report.overall == 1.0
    assert agent.handled_mse and max(agent.handled_mse) < 1e-8


def test_bounded_oracle_is_inside_the_bound_and_approximate(base_policy, first_id_trial):
    steered = SteeredPolicy(base_policy)
    agent = OracleSteeringAgent(steered, "pick_spoon", 0.5, project_steps=5)
    seen = []
    original = steered.bounded_target

    def spy(*args, **kwargs):
        out = original(*args, **kwargs)
        seen.append(out)
        return out

    steered.bounded_target = spy
    evaluate("pick_spoon", agent, trials=first_id_trial, progress=False)
    assert seen, "the oracle never asked for a target"
    for out in seen:
        assert float(out.handled.abs().max()) <= 0.98 * 0.5 + 1e-6
    # A tight bound cannot reproduce every expert chunk: some executed chunk misses it.
    assert max(agent.handled_mse) > 1e-4
    np.testing.assert_allclose(agent.handled_mse, [float(o.handled_mse[0]) for o in seen])


def test_bad_bounds_are_refused(base_policy):
    with pytest.raises(ValueError, match="bound"):
        OracleSteeringAgent(SteeredPolicy(base_policy), "pick_spoon", 0.0)
    with pytest.raises(argparse.ArgumentTypeError):
        _bound("-1")
    assert _bound("none") is None and _bound("2.5") == 2.5


class _ExpertProbe:
    """The expert as an evaluation agent, chunk by chunk (what the oracle imitates)."""

    def reset(self, env):
        from unisteer.envs.experts import make_expert

        self.expert = make_expert("pick_spoon", seed=0)
        self.expert.reset(env)

    def act_chunk(self, obs, env):
        return self.expert.plan_chunk(env, 16)
