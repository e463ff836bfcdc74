"""Shared fixtures of the integration tests."""
import pytest
import torch


@pytest.fixture(autouse=True)
def single_torch_thread():
    """Run torch (and spconv's CPU kernels) on one intra-op thread.

    On the shared 2-core machine two OpenMP threads contend with other processes and make a
    spconv train step 20-60x slower (measured 14-35 s instead of 0.5 s).
    """
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
