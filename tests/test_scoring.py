"""Dropout at scoring: which layers it switches, reproducibility, and the scores it changes."""

from __future__ import annotations

import pytest
import torch

from calibration.forecasting.scoring import RawPredictor, dropout_active, score
from calibration.models import build_model


def scenes_of(data_dir):
    from calibration.data.splits import build_split

    return build_split(str(data_dir), "hotel", "in_distribution")["val"]


def test_dropout_active_switches_only_dropout_and_restores():
    net = build_model("social_stgcnn", dropout=0.5).eval()
    kinds = {type(m).__name__ for m in net.modules()}
    assert "Dropout" in kinds and "MaskedBatchNorm2d" in kinds
    with dropout_active(net):
        for m in net.modules():
            is_dropout = isinstance(m, torch.nn.modules.dropout._DropoutNd)
            assert m.training == is_dropout
    assert not any(m.training for m in net.modules())
    dstigcn = build_model("dstigcn").eval()
    with dropout_active(dstigcn):
        assert dstigcn.always_dropout
    assert not dstigcn.always_dropout
    original = build_model("dstigcn", always_dropout=True)
    with dropout_active(original, active=False):
        assert original.always_dropout  # a model built with the original's flag keeps it


@pytest.mark.parametrize("arch", ["vlstm", "dstigcn"])
def test_dropout_scores_differ_and_repeat_with_the_seed(arch, data_dir):
    torch.manual_seed(0)
    predict = RawPredictor(build_model(arch)).eval()
    scenes = scenes_of(data_dir)
    off, _ = score(predict, scenes, n_samples=2)
    on, pred = score(predict, scenes, n_samples=2, seed=3, dropout=True)
    again, pred_again = score(predict, scenes, n_samples=2, seed=3, dropout=True)
    other, _ = score(predict, scenes, n_samples=2, seed=4, dropout=True)
    assert on == again and (pred["pos_cov"] == pred_again["pos_cov"]).all()
    assert on["test/nll"] != off["test/nll"] and other["test/nll"] != on["test/nll"]
    assert off == score(predict, scenes, n_samples=2)[0]  # and the mode was restored
    assert not any(m.training for m in predict.modules())


def test_dropout_needs_a_network():
    with pytest.raises(ValueError, match="eval_dropout=true needs a network"):
        score(lambda obs, mask: None, None, dropout=True)
