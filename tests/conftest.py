import pytest
import torch


@pytest.fixture(autouse=True, scope="session")
def one_torch_thread():
    # Tiny networks: intra-op threads only fight over the two cores (measured 75x slower under load).
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)
