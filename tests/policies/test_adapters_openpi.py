"""The openpi server adapter against fakes with openpi's ``infer`` layouts (openpi-client not installed)."""

from __future__ import annotations

import sys

import numpy as np
import pytest
from test_adapters_fakes import FakeOpenPIClient, FakeStockClient

from unisteer.errors import UserError
from unisteer.policies.adapters import NoiseForwardingPolicy, OpenPIServerGenerator

OBS = {"observation/state": np.full(8, 0.2), "prompt": "pick up the spoon"}


def _z(seed=0):
    return np.random.default_rng(seed).standard_normal((10, 32)).astype(np.float32)


def test_the_chosen_noise_reaches_the_policy():
    client = FakeOpenPIClient()
    gen = OpenPIServerGenerator(client, noise_shape=(10, 32))
    a = gen.generate(OBS, _z())
    assert a.shape == (10, 7) and a.dtype == np.float64 and gen.noise_keyword
    np.testing.assert_array_equal(client.calls[-1]["noise"], _z())
    np.testing.assert_allclose(gen.generate(OBS, _z()), a)  # deterministic in z
    assert np.abs(gen.generate(OBS, _z(1)) - a).max() > 1e-2  # and the noise matters
    assert "noise" not in client.calls[-1]["obs"]


def test_a_stock_client_sends_the_noise_in_the_observation():
    """openpi-client 0.1's infer(obs) has no noise keyword: the noise goes under noise_key, and
    NoiseForwardingPolicy on the server hands it to Policy.infer(obs, noise=...)."""
    policy = FakeOpenPIClient()  # stands for openpi's Policy (infer(obs, *, noise=None))
    server = NoiseForwardingPolicy(policy)

    class Wire(FakeStockClient):  # the stock client, talking to the wrapped server
        def infer(self, obs):
            return server.infer(obs)

    gen = OpenPIServerGenerator(Wire(), noise_shape=(10, 32))
    assert not gen.noise_keyword
    a = gen.generate(OBS, _z())
    np.testing.assert_array_equal(policy.calls[-1]["noise"], _z())
    assert "noise" not in policy.calls[-1]["obs"]
    direct = OpenPIServerGenerator(FakeOpenPIClient(), noise_shape=(10, 32)).generate(OBS, _z())
    np.testing.assert_allclose(a, direct)


def test_what_a_server_cannot_do_and_bad_inputs(monkeypatch):
    gen = OpenPIServerGenerator(FakeOpenPIClient(), noise_shape=(10, 32))
    with pytest.raises(UserError, match="needs the velocity"):
        gen.invert(OBS, np.zeros((10, 7)))
    with pytest.raises(ValueError, match=r"noise must be \(10, 32\)"):
        gen.generate(OBS, np.zeros((10, 7)))
    with pytest.raises(ValueError, match="NaN"):
        gen.generate(OBS, np.full((10, 32), np.nan))

    class Odd:
        def __init__(self, answer):
            self.answer = answer

        def infer(self, obs, *, noise=None):
            return self.answer

    with pytest.raises(ValueError, match=r"expected actions \(10, A\)"):
        OpenPIServerGenerator(Odd({"actions": np.zeros((3, 7))}), noise_shape=(10, 32)).generate(OBS, _z())
    with pytest.raises(ValueError, match="no 'actions' entry"):
        OpenPIServerGenerator(Odd({"act": 0}), noise_shape=(10, 32)).generate(OBS, _z())
    monkeypatch.setitem(sys.modules, "openpi_client", None)  # not installed: a one-line user error
    with pytest.raises(UserError, match="needs openpi-client"):
        OpenPIServerGenerator()
