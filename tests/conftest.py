import collections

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
def saved_tensor_bytes():
    """A function fn -> the bytes of the tensors autograd saves for backward while fn() runs."""

    def measure(fn) -> int:
        total = 0

        def pack(t):
            nonlocal total
            total += t.numel() * t.element_size()
            return t

        with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
            fn()
        return total

    return measure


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


@pytest.fixture
def integrator_calls(monkeypatch) -> collections.Counter:
    """Wrap each entry of the registry HamiltonianSSM.step_mean looks its integrator up in
    (`hssm.INTEGRATORS`) in a spy that counts its calls and runs the real step: -> the Counter
    of calls by name (one call steps a whole batch once), live while the test runs."""
    from dreamsac.world_model import hssm

    calls = collections.Counter()

    def spy(name, step):
        def counted(*args, **kwargs):
            calls[name] += 1
            return step(*args, **kwargs)
        return counted

    for name, step in list(hssm.INTEGRATORS.items()):
        monkeypatch.setitem(hssm.INTEGRATORS, name, spy(name, step))
    return calls
