"""Social-STGCNN's ST-GCN block (its 1×1 and (3, 1) convs written as products) against the
previous implementation with ``nn.Conv2d`` layers: outputs and gradients."""

from __future__ import annotations

import pytest
import torch
from test_dstigcn import assert_same_outputs_and_gradients
from test_models import pad, walk

from calibration.models.social_stgcnn import SocialSTGCNN, STGCNBlock


def conv_block(block: STGCNBlock, x, graph, keep):
    """The previous forward: the layers' own convs, the graph product by ``einsum``."""
    res = block.residual[1](block.residual[0](x), keep)
    bn1, act, conv, bn2, drop = block.tcn
    g = torch.einsum("bctv,btvw->bctw", block.gcn.conv(x), graph)
    return block.prelu(drop(bn2(conv(act(bn1(g, keep))), keep)) + res) * keep


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


@pytest.mark.parametrize("train", [True, False], ids=["train", "eval"])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_model_matches_conv_reference(train, dtype, monkeypatch):
    """A padded batch of scenes of 1–7 pedestrians, random BatchNorm statistics and PReLU
    slopes: outputs and gradients (inputs and every parameter) equal the conv layers'."""
    model = SocialSTGCNN().to(dtype).train(train)
    with torch.no_grad():
        for name, p in model.named_parameters():
            if "prelu" in name:
                p.uniform_(-0.5, 0.5)
        for name, buf in model.named_buffers():
            if name.endswith(("running_mean", "running_var")):
                buf.uniform_(0.5, 1.5)
    obs, mask, _ = pad([walk(4, 3), walk(1, 4), walk(7, 5), walk(2, 6)], 9)
    assert_same_outputs_and_gradients(  # tpcnns.4 / prelus.4: registered, unused, as the original
        model,
        obs.to(dtype),
        mask,
        monkeypatch,
        STGCNBlock,
        conv_block,
        unused=lambda name: name.startswith(("tpcnns.4", "prelus.4")),
    )
