import pytest
import torch

from dreamsac.nets import ConvDecoder, ConvEncoder, SecondOrderSiLU, TwoHot, symexp, symlog


def test_symlog_values_and_inverse():
    x = torch.tensor([-1e4, -3.0, -1.0, 0.0, 0.5, 1.0, 1e4])
    assert torch.allclose(symlog(torch.tensor([0.0, 1.0, -1.0])), torch.tensor([0.0, 0.6931472, -0.6931472]))
    assert torch.allclose(symexp(symlog(x)), x, rtol=1e-5)
    assert torch.all(torch.diff(symlog(x)) > 0)  # monotone


def test_twohot_encode_weights_and_round_trip():
    bins = torch.linspace(-20, 20, 255)
    y = torch.tensor([0.0, 1.0, -7.3, 123.4, 1e6])  # 1e6 is beyond symexp(20)? no: clipped below
    target = TwoHot.encode(y, bins)
    assert target.shape == (5, 255)
    assert torch.allclose(target.sum(-1), torch.ones(5))
    assert ((target > 0).sum(-1) <= 2).all()
    # expected bin position equals symlog(y): the decode of a perfect prediction is y
    decoded = symexp((target * bins).sum(-1))
    assert torch.allclose(decoded, y, rtol=1e-4, atol=1e-5)


def test_twohot_mean_of_peaked_logits_and_log_prob_is_max_at_target():
    bins = torch.linspace(-20, 20, 255)
    target = TwoHot.encode(torch.tensor([3.0]), bins)
    dist = TwoHot(torch.log(target + 1e-12))
    assert torch.allclose(dist.mean(), torch.tensor([3.0]), rtol=1e-3)
    logits = torch.zeros(1, 255, requires_grad=True)
    opt = torch.optim.Adam([logits], lr=0.1)
    for _ in range(300):
        opt.zero_grad()
        (-TwoHot(logits).log_prob(torch.tensor([3.0]))).sum().backward()
        opt.step()
    assert abs(TwoHot(logits).mean().item() - 3.0) < 0.05


def test_conv_encoder_decoder_shapes():
    enc, dec = ConvEncoder(4), ConvDecoder(10, 4)
    img = torch.randint(0, 255, (2, 3, 64, 64, 3), dtype=torch.uint8)
    assert enc(img).shape == (2, 3, enc.out_dim)
    assert dec(torch.randn(2, 3, 10)).shape == (2, 3, 64, 64, 3)


@pytest.mark.parametrize("act", ["silu", "elu"])
def test_conv_decoder_channels_last_matches_reference(act):
    """The ELU decoder runs its convs channels-last; either way the result is the same function
    as the plain NCHW computation of the same layers (values and gradients)."""
    torch.manual_seed(0)
    dec = ConvDecoder(10, 4, act=act)
    feat = torch.randn(2, 3, 10, requires_grad=True)
    out = dec(feat)
    layouts = []
    hook = dec.net[0].register_forward_hook(
        lambda m, i, o: layouts.append(i[0].is_contiguous(memory_format=torch.channels_last)))
    dec(feat)
    hook.remove()
    assert layouts == [act == "elu"]  # channels-last input where it was measured to pay
    dec.channels_last = not dec.channels_last  # the other layout, same weights
    ref = dec(feat)
    dec.channels_last = not dec.channels_last
    torch.testing.assert_close(out, ref, rtol=1e-5, atol=1e-5)
    g_out, = torch.autograd.grad(out.square().sum(), feat)
    g_ref, = torch.autograd.grad(ref.square().sum(), feat)
    torch.testing.assert_close(g_out, g_ref, rtol=1e-4, atol=1e-5)


def test_second_order_silu_has_silus_derivatives_in_fewer_saved_bytes(saved_tensor_bytes):
    """SecondOrderSiLU is nn.SiLU to the third derivative (gradcheck and gradgradcheck in
    float64, and the same first and second derivatives as torch's), while an H-like gradient
    taken with create_graph saves fewer bytes for the second backward."""
    x = torch.randn(5, 7, dtype=torch.float64, requires_grad=True)
    act = SecondOrderSiLU()
    assert torch.autograd.gradcheck(act, (x,))
    assert torch.autograd.gradgradcheck(act, (x,))
    g = torch.randn(5, 7, dtype=torch.float64, requires_grad=True)
    derivs = []
    for f in (act, torch.nn.SiLU()):
        (d1,) = torch.autograd.grad(f(x), x, g, create_graph=True)            # g * silu'(x)
        d2x, d2g = torch.autograd.grad(d1.sin().sum(), (x, g), create_graph=True)
        (d3,) = torch.autograd.grad(d2x.sum(), x)
        derivs.append((f(x), d1, d2x, d2g, d3))
    for ours, torchs in zip(*derivs):
        assert torch.allclose(ours, torchs, rtol=1e-12, atol=1e-12)

    def saved_bytes(f):  # an H-like gradient: d/dx of sum f(x W), kept for a second backward
        w = torch.randn(7, 64, dtype=torch.float64)
        return saved_tensor_bytes(lambda: torch.autograd.grad(f(x @ w).sum(), x, create_graph=True))

    ours, torchs = saved_bytes(act), saved_bytes(torch.nn.SiLU())
    assert ours < 0.6 * torchs, (ours, torchs)
