"""The CAE: the paper's shapes, exact reconstruction of any grid, parameter counts and unit descriptors."""
import pytest
import torch

from caevpr.models.cae import CAE, CAEConfig, CAEShapeError, PLANS, encoder_grids, plan_for


def _expected_parameters(c: int, widths: tuple[int, int, int], blocks) -> int:
    """Conv (weights + bias), BatchNorm (scale + shift) and one shared PReLU slope per block, both halves."""
    chans = [c, *widths]
    total = 0
    for i, ((kh, kw), _) in enumerate(blocks):
        block = chans[i] * chans[i + 1] * kh * kw
        total += block + chans[i + 1] + 2 * chans[i + 1] + 1  # encoder block i
        total += block + chans[i] + 2 * chans[i] + 1  # its mirror in the decoder
    return total


@pytest.mark.parametrize("shape, plan, grids", [
    ((512, 30, 40), "vgg16", [(30, 40), (27, 37), (11, 17), (4, 8)]),  # VGG16 conv5_3 at 480x640
    ((256, 28, 38), "alexnet", [(28, 38), (25, 35), (11, 17), (4, 8)]),  # MatConvNet AlexNet conv5
    ((112, 30, 40), "vgg16", [(30, 40), (27, 37), (11, 17), (4, 8)]),  # EfficientNet-Lite0 stride 16
    ((256, 29, 39), "alexnet", [(29, 39), (26, 36), (11, 17), (4, 8)]),  # torchvision AlexNet conv5
])
def test_the_papers_shapes(shape, plan, grids):
    blocks = plan_for(shape[1:])
    assert blocks == PLANS[plan]
    assert encoder_grids(shape[1:], blocks) == grids
    model = CAE(CAEConfig(shape, 128, 128, 128)).eval()
    x = torch.randn(2, *shape)
    recon, target = model(x)
    assert model.encode(x).shape == (2, 128, 4, 8)
    assert recon.shape == target.shape == x.shape
    assert model.dim == 4096
    assert sum(p.numel() for p in model.parameters()) == _expected_parameters(shape[0], (128, 128, 128), blocks)


@pytest.mark.parametrize("h", [18, 23, 30, 31, 37, 44])
@pytest.mark.parametrize("w", [12, 25, 40, 41, 58])
@pytest.mark.parametrize("variant", ["c1", "c2", "c2_last"])
def test_any_grid_is_reconstructed_exactly(h, w, variant):
    model = CAE(CAEConfig((8, h, w), 4, 4, 4, variant)).eval()
    recon, _ = model(torch.randn(1, 8, h, w))
    assert recon.shape == (1, 8, h, w)


def test_table_2_c2_dimensions():
    # the paper's Table 2: OursA c2 with d3 = 12 is 8448-d, OursV c2 with d3 = 10 is 8160-d
    assert CAE(CAEConfig((256, 28, 38), 256, 256, 12, "c2")).dim == 8448
    assert CAE(CAEConfig((512, 30, 40), 256, 256, 10, "c2")).dim == 8160
    assert CAE(CAEConfig((512, 30, 40), 128, 128, 10, "c2_last")).code_shape == (10, 9, 15)


def test_descriptors_are_unit_length_and_flattened_in_chw_order():
    model = CAE(CAEConfig((112, 30, 40), 16, 16, 8)).eval()
    x = torch.randn(3, 112, 30, 40)
    desc = model.describe(x)
    assert desc.shape == (3, 256)
    torch.testing.assert_close(desc.norm(dim=1), torch.ones(3))
    with torch.no_grad():
        code = model.encode(x)
    torch.testing.assert_close(desc, code.reshape(3, -1) / code.reshape(3, -1).norm(dim=1, keepdim=True))


def test_layer_norm_over_the_whole_map_without_affine_parameters():
    model = CAE(CAEConfig((16, 20, 20), 4, 4, 4))
    assert not any(True for _ in model.norm.parameters())
    x = 5 + 3 * torch.randn(2, 16, 20, 20)
    t = model.target(x)
    torch.testing.assert_close(t.mean(dim=(1, 2, 3)), torch.zeros(2), atol=1e-5, rtol=0)
    torch.testing.assert_close(t.var(dim=(1, 2, 3), unbiased=False), torch.ones(2), atol=1e-3, rtol=0)


def test_a_grid_too_small_names_the_smallest_that_works():
    with pytest.raises(CAEShapeError, match="15x20 map is too small.*at least 16x10"):
        CAE(CAEConfig((112, 15, 20), 8, 8, 8))
    with pytest.raises(ValueError, match="d3 must be at least 1"):
        CAE(CAEConfig((112, 30, 40), 8, 8, 0))
