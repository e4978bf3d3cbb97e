import pytest
import torch


@pytest.fixture(scope="module")
def one_thread():
    """Run a module's small-tensor tests on one torch thread (faster on 2 shared cores)."""
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


@pytest.fixture
def make():
    """make_env (shadows off unless given) that closes every env it built when the test ends."""
    from dreamsac.envs import make_env

    envs = []

    def _make(*args, **kwargs):
        kwargs.setdefault("shadows", False)
        envs.append(make_env(*args, **kwargs))
        return envs[-1]

    yield _make
    for env in envs:
        env.close()
