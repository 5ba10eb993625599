"""Evaluation: the 20-trial ID/OOD protocol, reports, and the ``--policy`` loader registry.

Public API (documented in docs/envs.md)::

    from unisteer.eval import evaluate, Agent, ExpertAgent, load_policy, register_policy, wilson
    report = evaluate("pick_spoon", ExpertAgent("pick_spoon"), obs_mode="state", seed=0)
    report.id, report.ood, report.overall, report.counts(), report.to_markdown(), report.to_json()
    wilson(successes, n) -> (lo, hi)      # the 95 % interval every success figure carries
"""

from unisteer.eval.agents import POLICIES, ExpertAgent, load_policy, register_policy
from unisteer.eval.intervals import wilson
from unisteer.eval.protocol import Agent, EvalReport, TrialRecord, evaluate

__all__ = [
    "POLICIES",
    "Agent",
    "EvalReport",
    "ExpertAgent",
    "TrialRecord",
    "evaluate",
    "load_policy",
    "register_policy",
    "wilson",
]
