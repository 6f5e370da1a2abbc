import pytest
from threadpoolctl import threadpool_limits


@pytest.fixture(autouse=True)
def _one_blas_thread():
    # the machine is shared; oversubscribed BLAS threads make small eigh calls 40x slower
    with threadpool_limits(1):
        yield


@pytest.fixture
def rng():
    import numpy as np
    return np.random.default_rng(12345)
