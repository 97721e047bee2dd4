"""Test setup: Taichi on the CPU in double precision, once per session."""

import numpy as np
import pytest

import taichi_vp


@pytest.fixture(scope="session", autouse=True)
def taichi_cpu():
    taichi_vp.init(arch="cpu", precision="f64")
    yield


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
