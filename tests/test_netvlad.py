"""NetVLAD: the aggregation against an explicit loop, and loading its layer from a checkpoint."""
import numpy as np
import pytest
import torch

from caevpr.config import params
from caevpr.models.backbones import WeightsError
from caevpr.methods.registry import listed
from caevpr.models.netvlad import NetVLAD, load_netvlad
from conftest import ROOT


def test_aggregation_matches_the_definition():
    torch.manual_seed(0)
    layer = NetVLAD(clusters=2, dim=3)
    layer.centroids.data = torch.randn(2, 3)
    x = torch.randn(1, 3, 2, 2)
    got = layer(x)[0].numpy()
    xn = (x / x.norm(dim=1, keepdim=True))[0].reshape(3, 4).numpy()  # input normalised per position
    logits = layer.conv.weight.detach().reshape(2, 3).numpy() @ xn
    a = np.exp(logits) / np.exp(logits).sum(0)
    vlad = np.stack([sum(a[k, p] * (xn[:, p] - layer.centroids.detach().numpy()[k]) for p in range(4)) for k in range(2)])
    vlad /= np.linalg.norm(vlad, axis=1, keepdims=True)
    want = vlad.ravel() / np.linalg.norm(vlad.ravel())
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)


def test_netvlad_is_loaded_from_a_checkpoint_and_listed_only_with_its_backbone(tmp_path):
    ckpt = tmp_path / "vgg16_netvlad.pth"
    torch.save({"state_dict": {"module.net_vlad.centroids": torch.randn(64, 512),
                               "module.net_vlad.conv.weight": torch.randn(64, 512, 1, 1)}}, ckpt)
    layer = load_netvlad(ckpt)
    assert layer(torch.randn(2, 512, 4, 5)).shape == (2, 64 * 512)
    torch.save({"state_dict": {"features.0.weight": torch.randn(3)}}, tmp_path / "plain.pth")
    with pytest.raises(WeightsError, match="no NetVLAD layer"):
        load_netvlad(tmp_path / "plain.pth")

    raw = params.yaml.safe_load((ROOT / "params.yaml").read_text())
    raw["evaluate"]["netvlad"] = str(ckpt)
    P = params.parse(raw)
    _, missing = listed(P)
    assert "vgg16 in features.backbones with weights" in missing[0].missing
    raw["features"]["backbones"].append({"name": "vgg16", "weights": str(ckpt)})
    available, missing = listed(params.parse(raw))
    assert any(m.kind == "netvlad" and m.dim == 4096 for m in available) and not missing
    raw["evaluate"]["netvlad"] = None
    _, missing = listed(params.parse(raw))
    assert "not available" not in missing[0].missing and "Pitts30k NetVLAD checkpoint" in missing[0].missing
