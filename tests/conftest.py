import numpy as np
import pytest

MINITAUR_VALUES = dict(m=5.0, I_b=0.131, L=0.4, g=9.81, L1=0.1, L2=0.2, delta=0.2)


@pytest.fixture
def minitaur_values():
    return dict(MINITAUR_VALUES)


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
