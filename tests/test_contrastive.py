import math

import pytest
import torch

from dreamsac.contrastive import SlotProjection, ViewAugment, blur_kernel, info_nce


def test_info_nce_hand_worked_example():
    # K = 2, D = 2: frame 0's views are e1 and e2, frame 1's are -e1 and -e2, tau = 1.
    za = torch.tensor([[1.0, 0.0], [-1.0, 0.0]])
    zb = torch.tensor([[0.0, 1.0], [0.0, -1.0]])
    # anchor e1: positive e2 (cos 0), negatives -e1 (cos -1), -e2 (cos 0):
    #   -log(e^0 / (e^0 + e^-1 + e^0)); every anchor has the same geometry.
    expected = -math.log(1.0 / (2.0 + math.exp(-1.0)))
    assert info_nce(za, zb, temperature=1.0).item() == pytest.approx(expected, rel=1e-6)


def test_info_nce_symmetric_and_minimal_for_coinciding_separated_views():
    torch.manual_seed(0)
    za, zb = torch.randn(8, 16), torch.randn(8, 16)
    assert torch.allclose(info_nce(za, zb), info_nce(zb, za))
    basis = torch.eye(8, 16) * 5.0                                 # well separated frames
    same = info_nce(basis, basis, temperature=0.07)
    assert same.item() < 1e-3                                      # views coincide: ~0
    assert info_nce(basis, torch.roll(basis, 1, 0)).item() > 1.0   # wrong pairs: large
    assert info_nce(basis, basis + 0.5 * torch.randn(8, 16)).item() > same.item()


def test_view_augment_per_sample_range_and_seed():
    x = torch.rand(1, 3, 64, 64).repeat(6, 1, 1, 1)                # six copies of one image
    aug = ViewAugment(64, generator=torch.Generator().manual_seed(0))
    y1, y2 = aug(x), aug(x)
    assert y1.shape == x.shape and y1.dtype == x.dtype
    assert y1.min() >= 0 and y1.max() <= 1
    per_sample = [(y1[i] - y1[0]).abs().mean().item() for i in range(1, 6)]
    assert min(per_sample) > 1e-3                                  # each sample its own parameters
    assert (y1 - y2).abs().mean() > 1e-3                           # two calls differ
    again = ViewAugment(64, generator=torch.Generator().manual_seed(0))
    assert torch.equal(again(x), y1) and torch.equal(again(x), y2)  # reproducible from the seed
    state = torch.get_rng_state()
    aug(x)
    assert torch.equal(state, torch.get_rng_state())               # global RNG untouched


def test_blur_kernel_follows_image_size():
    assert blur_kernel(64) == 7 and blur_kernel(224) == 23 and blur_kernel(16) == 3


def test_slot_projection_ignores_slot_order():
    proj = SlotProjection(32, 16)
    z = torch.randn(4, 6, 32)
    assert torch.allclose(proj(z), proj(z[:, torch.randperm(6)]), atol=1e-6)
    assert proj(z).shape == (4, 16)
