import os

import pytest
import torch

# pytest-xdist's workers start with COLUMNS=80, which rich would fix as the CLI console's width at
# import; without it the console follows the COLUMNS a test passes to `CliRunner.invoke`, as in one process.
os.environ.pop("COLUMNS", None)


@pytest.fixture(autouse=True, scope="session")
def one_torch_thread():
    # Tiny networks: intra-op threads only fight over the two cores (measured 75x slower under load).
    from threadpoolctl import threadpool_limits

    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    with threadpool_limits(1):  # NumPy's BLAS too, as the CLI and sweep workers run
        yield
    torch.set_num_threads(previous)


def pytest_collection_modifyitems(config, items):
    # Tests marked `long` first: pytest-xdist hands tests to its workers in this order, and a long
    # one handed out last keeps one worker busy while the other has nothing left to do.
    items.sort(key=lambda item: item.get_closest_marker("long") is None)
