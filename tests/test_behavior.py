import torch

from dreamsac.behavior import ReturnNormalizer, lambda_return


def test_lambda_return_hand_worked():
    # H = 2, one trajectory. gamma = 0.5, lambda = 0.5.
    reward = torch.tensor([[1.0], [2.0]])        # r_1, r_2
    value = torch.tensor([[0.0], [4.0], [8.0]])  # v_0, v_1, v_2
    cont = torch.tensor([[1.0], [1.0]])
    ret = lambda_return(reward, value, cont, discount=0.5, lam=0.5)
    # R_1 = r_2 + g (( 1-l) v_2 + l v_2) = 2 + 0.5 * 8 = 6
    # R_0 = r_1 + g ((1-l) v_1 + l R_1) = 1 + 0.5 * (0.5*4 + 0.5*6) = 3.5
    assert torch.allclose(ret, torch.tensor([[3.5], [6.0]]))


def test_lambda_return_limits_and_termination():
    reward = torch.tensor([[1.0], [1.0], [1.0]])
    value = torch.tensor([[0.0], [10.0], [10.0], [10.0]])
    cont = torch.ones(3, 1)
    mc = lambda_return(reward, value, cont, 1.0, 1.0)       # lambda=1: rewards + bootstrap v_H
    assert torch.allclose(mc[:, 0], torch.tensor([13.0, 12.0, 11.0]))
    td = lambda_return(reward, value, cont, 1.0, 0.0)       # lambda=0: one-step TD
    assert torch.allclose(td[:, 0], torch.tensor([11.0, 11.0, 11.0]))
    cont = torch.tensor([[0.0], [1.0], [1.0]])              # episode ends after r_1
    assert lambda_return(reward, value, cont, 0.9, 0.95)[0, 0] == 1.0


def test_return_normalizer_percentiles_with_ema():
    norm = ReturnNormalizer(decay=0.0, limit=1.0)            # decay 0: just this batch
    ret = torch.arange(101, dtype=torch.float32)             # percentiles 5 and 95 = 5, 95
    norm.update(ret)
    assert torch.isclose(norm.low, torch.tensor(5.0)) and torch.isclose(norm.high, torch.tensor(95.0))
    assert torch.isclose(norm.scale(), torch.tensor(90.0))
    slow = ReturnNormalizer(decay=0.99, limit=1.0)
    slow.update(ret)                                         # EMA from 0: 1% of the way
    assert torch.isclose(slow.high, torch.tensor(0.95)) and torch.isclose(slow.scale(), torch.tensor(1.0))
    for _ in range(2000):
        slow.update(ret)
    assert torch.isclose(slow.scale(), torch.tensor(90.0), rtol=1e-3)
    small = ReturnNormalizer(decay=0.0, limit=1.0)
    small.update(torch.linspace(0, 0.1, 50))                 # narrow returns are not blown up
    assert small.scale() == 1.0
