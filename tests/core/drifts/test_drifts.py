"""Drift networks: the model(z, t, cond) contract, conditioning, errors, registry options."""

from __future__ import annotations

import pytest
import torch
from torch import nn

import flowkit
from flowkit.drifts.transformer import AdaLNBlock


@pytest.fixture(autouse=True)
def one_thread():
    """Tiny networks gain nothing from threads, and on a busy machine OpenMP threads that
    wait for each other made one 60-step test 27x slower (measured: 1.4 s vs 37 s)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _randomise(net: nn.Module, std: float = 0.2) -> nn.Module:
    """Give every parameter random values (the transformer starts with a zero output)."""
    gen = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for p in net.parameters():
            p.copy_(torch.randn(p.shape, generator=gen) * std)
    return net


def _mlp(**kw):
    torch.manual_seed(0)
    return flowkit.drifts.build("mlp", dim=3, hidden=32, depth=2, time_dim=16, **kw)


def _transformer(**kw):
    torch.manual_seed(0)
    opts = dict(dim=4, seq_len=5, width=16, depth=2, heads=2)
    opts.update(kw)
    return flowkit.drifts.build("transformer", **opts)


NETS = {
    "mlp": (lambda **kw: _mlp(**kw), (3,)),
    "transformer": (lambda **kw: _randomise(_transformer(**kw)), (5, 4)),
}


def test_builtins_registered():
    assert {"mlp", "transformer"} <= set(flowkit.drifts.names())


@pytest.mark.parametrize("kind", sorted(NETS))
@pytest.mark.parametrize("num_classes", [None, 3])
def test_output_shape_and_dtype(kind, num_classes):
    make, shape = NETS[kind]
    net = make(num_classes=num_classes)
    z = torch.randn(6, *shape)
    out = net(z, torch.rand(6))
    assert out.shape == z.shape and out.dtype == z.dtype and torch.isfinite(out).all()
    net64 = net.double()
    assert net64(z.double(), torch.rand(6, dtype=torch.float64)).dtype == torch.float64


@pytest.mark.parametrize("kind", sorted(NETS))
def test_per_sample_times_are_used_row_by_row(kind):
    make, shape = NETS[kind]
    net = make()
    z = torch.randn(1, *shape).repeat(4, *([1] * len(shape)))  # identical rows
    t = torch.tensor([0.0, 0.3, 0.7, 1.0])
    out = net(z, t)
    # different times on identical inputs give different outputs ...
    for i in range(1, 4):
        assert not torch.allclose(out[0], out[i], atol=1e-5)
    # ... and each row depends only on its own time (no mixing across the batch)
    for i in range(4):
        torch.testing.assert_close(out[i : i + 1], net(z[i : i + 1], t[i : i + 1]), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("kind", sorted(NETS))
def test_conditioning_and_null_class(kind):
    make, shape = NETS[kind]
    net = make(num_classes=3)
    z = torch.randn(1, *shape).repeat(4, *([1] * len(shape)))
    t = torch.full((4,), 0.5)
    out = net(z, t, torch.tensor([0, 1, 2, 3]))
    for i in range(4):
        for j in range(i + 1, 4):
            assert not torch.allclose(out[i], out[j], atol=1e-5), (i, j)
    # cond=None is the null class (label num_classes): what guidance mixes against
    torch.testing.assert_close(net(z, t), net(z, t, torch.full((4,), 3)))


@pytest.mark.parametrize("kind", sorted(NETS))
def test_bad_inputs_raise_value_error_naming_argument(kind):
    make, shape = NETS[kind]
    net = make(num_classes=3)
    z = torch.randn(4, *shape)
    bad_times = [torch.rand(4, 1), torch.rand(3), torch.tensor(0.5), torch.full((4,), 1.5), 0.5]
    for t in bad_times:
        with pytest.raises(ValueError, match=r"\bt\b"):
            net(z, t)
    wrong = torch.randn(4, *shape[:-1], shape[-1] + 1)
    with pytest.raises(ValueError, match="z must have shape"):
        net(wrong, torch.rand(4))
    with pytest.raises(ValueError, match="z"):
        net(z.numpy(), torch.rand(4))
    for cond in [
        torch.tensor([0, 1, 2, 4]),
        torch.tensor([-1, 0, 0, 0]),
        torch.zeros(4),
        torch.zeros(3, dtype=torch.long),
    ]:
        with pytest.raises(ValueError, match="cond"):
            net(z, torch.rand(4), cond)
    unconditional = make()
    with pytest.raises(ValueError, match="num_classes"):
        unconditional(z, torch.rand(4), torch.zeros(4, dtype=torch.long))


def test_registry_type_checks_options():
    with pytest.raises(TypeError, match="'dim'"):
        flowkit.drifts.build("mlp", dim="2")
    with pytest.raises(TypeError, match="'hidden'"):
        flowkit.drifts.build("mlp", dim=2, hidden=2.5)
    with pytest.raises(TypeError, match="'activation'"):
        flowkit.drifts.build("mlp", dim=2, activation="swish")
    with pytest.raises(TypeError, match="'widht'.*did you mean 'width'"):
        flowkit.drifts.build("transformer", dim=2, seq_len=3, widht=32)
    with pytest.raises(TypeError, match="'seq_len'"):
        flowkit.drifts.build("transformer", dim=2)
    with pytest.raises(TypeError, match="'num_classes'"):
        flowkit.drifts.build("transformer", dim=2, seq_len=3, num_classes="4")


def test_option_values_checked():
    cases = [
        ("mlp", dict(dim=0), "dim"),
        ("mlp", dict(dim=2, depth=0), "depth"),
        ("mlp", dict(dim=2, time_dim=7), "time_dim"),
        ("mlp", dict(dim=2, num_classes=0), "num_classes"),
        ("transformer", dict(dim=2, seq_len=3, width=30, heads=4), "heads"),
        ("transformer", dict(dim=2, seq_len=0), "seq_len"),
        ("transformer", dict(dim=2, seq_len=3, dropout=1.0), "dropout"),
        ("transformer", dict(dim=2, seq_len=3, mlp_ratio=0.0), "mlp_ratio"),
        ("transformer", dict(dim=2, seq_len=3, patch=2), "patch"),
        ("transformer", dict(dim=2, seq_len=4, patch=0), "patch"),
    ]
    for name, opts, arg in cases:
        with pytest.raises(ValueError, match=arg):
            flowkit.drifts.build(name, **opts)


def test_transformer_patch_is_the_same_network_on_merged_tokens():
    # patch p on (B, L, D) must equal the unpatched network on (B, L/p, p*D) with the same weights
    patched = _randomise(_transformer(dim=4, seq_len=6, patch=2, num_classes=3))
    merged = _transformer(dim=8, seq_len=3, num_classes=3)
    merged.load_state_dict(patched.state_dict())
    z, t, y = torch.randn(5, 6, 4), torch.rand(5), torch.tensor([0, 1, 2, 3, 1])
    out = patched(z, t, y)
    assert out.shape == z.shape
    ref = merged(z.reshape(5, 3, 8), t, y).reshape(5, 6, 4)
    torch.testing.assert_close(out, ref, rtol=0, atol=0)
    # and merging is not a no-op: token order inside a patch matters to the network
    swapped = z.reshape(5, 3, 2, 4).flip(2).reshape(5, 6, 4)
    assert not torch.allclose(patched(swapped, t, y).reshape(5, 3, 2, 4).flip(2).reshape(5, 6, 4), out)


def test_transformer_starts_at_zero_drift_and_still_learns():
    net = _transformer(num_classes=2)
    z, t = torch.randn(8, 5, 4), torch.rand(8)
    assert net(z, t, torch.zeros(8, dtype=torch.long)).abs().max().item() == 0.0
    # zero output must not mean zero gradient: a few Adam steps fit a t-dependent target
    target = t[:, None, None] * z + 1.0
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    first = None
    for _ in range(60):
        loss = ((net(z, t) - target) ** 2).mean()
        first = loss.item() if first is None else first
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.item() < 0.3 * first


def test_adaln_attention_matches_torch_multihead_attention():
    """With modulation set to gate1 = 1 (all else 0), a block is x + MHA(LN(x))."""
    torch.manual_seed(1)
    width, heads = 12, 3
    block = AdaLNBlock(width, heads, mlp_ratio=2.0, dropout=0.0)
    with torch.no_grad():
        block.ada[1].bias.zero_()
        block.ada[1].bias[2 * width : 3 * width] = 1.0  # gate1 = 1; shift/scale = 0; gate2 = 0
    ref = nn.MultiheadAttention(width, heads, batch_first=True)
    with torch.no_grad():
        ref.in_proj_weight.copy_(block.qkv.weight)
        ref.in_proj_bias.copy_(block.qkv.bias)
        ref.out_proj.weight.copy_(block.proj.weight)
        ref.out_proj.bias.copy_(block.proj.bias)
    x, c = torch.randn(2, 7, width), torch.randn(2, width)
    h = nn.functional.layer_norm(x, (width,), eps=1e-6)
    expected = x + ref(h, h, h, need_weights=False)[0]
    torch.testing.assert_close(block(x, c), expected, rtol=1e-5, atol=1e-5)


def test_transformer_dropout_only_in_training():
    net = _randomise(_transformer(dropout=0.5))
    z, t = torch.randn(3, 5, 4), torch.rand(3)
    net.eval()
    torch.testing.assert_close(net(z, t), net(z, t))
    net.train()
    assert not torch.allclose(net(z, t), net(z, t))
