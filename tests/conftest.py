import pytest
import torch


@pytest.fixture(autouse=True, scope="session")
def one_torch_thread():
    # Tiny networks: intra-op threads only fight over the two cores (measured 75x slower under load).
    from threadpoolctl import threadpool_limits

    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    with threadpool_limits(1):  # NumPy's BLAS too, as the CLI and sweep workers run
        yield
    torch.set_num_threads(previous)
