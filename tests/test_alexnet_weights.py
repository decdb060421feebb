"""The paper's AlexNet weights as released: the uoguelph folder (../shared/weights) and MatConvNet .mat files.

The loaded trunk is compared, layer by layer, with conv1..conv5 computed directly from the released arrays
in numpy/scipy: true convolution per group (the weights were trained with it), ReLU, max-pool, then
pylearn2's LRN, in the order they were trained. Retrieval cannot check the kernel flip (both orientations
give the same recall), so this is the check; the mutations below show that it notices a wrong flip, group
order or layer order."""

import numpy as np
import pytest
import scipy.io
import torch
from scipy.signal import convolve2d

from caevpr.models import backbones as B
from conftest import shared_weights

RELEASE = "alexnet_imagenet_uoguelph"
# conv layer -> (groups, stride, padding); after conv1 and conv2: ReLU, 3x3/2 max-pool, LRN; conv3, conv4: ReLU
CONVS = [(1, 4, 0), (2, 1, 2), (1, 1, 1), (2, 1, 1), (2, 1, 1)]


def _arrays(folder, layer, groups):
    names = [f"_{layer}"] if groups == 1 else [f"{g}_{layer}" for g in range(groups)]
    return [np.load(folder / f"W{n}_65.npy").astype(np.float64) for n in names], \
           [np.load(folder / f"b{n}_65.npy").astype(np.float64) for n in names]


def true_conv(x, ws, bs, stride, pad):
    """x (C, H, W); per group a (in, kh, kw, out) kernel array and its biases: true convolution, groups in order."""
    x = np.pad(x, ((0, 0), (pad, pad), (pad, pad)))
    cin = ws[0].shape[0]
    out = []
    for g, (w, b) in enumerate(zip(ws, bs)):
        xg = x[g * cin:(g + 1) * cin]
        for o in range(w.shape[3]):
            acc = sum(convolve2d(xg[c], w[c, :, :, o], mode="valid") for c in range(cin))
            out.append(acc[::stride, ::stride] + b[o])
    return np.stack(out)


def max_pool(x, k=3, s=2):
    out = np.empty((len(x), (x.shape[1] - k) // s + 1, (x.shape[2] - k) // s + 1))
    for i in range(out.shape[1]):
        for j in range(out.shape[2]):
            out[:, i, j] = x[:, i * s:i * s + k, j * s:j * s + k].max(axis=(1, 2))
    return out


def pylearn2_lrn(x, n=5, alpha=1e-4, k=2.0, beta=0.75):
    """x / (k + alpha * sum of x^2 over n neighbouring channels)^beta (../shared/weights/README.md)."""
    sq = np.pad(x ** 2, ((n // 2, n // 2), (0, 0), (0, 0)))
    return x / (k + alpha * sum(sq[i:i + len(x)] for i in range(n))) ** beta


def reference(folder, x):
    """conv1 .. conv5 (before their ReLU) of the released arrays on x (3, H, W), in the trained layer order."""
    outs = []
    for layer, (groups, stride, pad) in enumerate(CONVS):
        x = true_conv(x, *_arrays(folder, layer, groups), stride, pad)
        outs.append(x)
        x = np.maximum(x, 0)
        if layer < 2:
            x = pylearn2_lrn(max_pool(x))
    return outs


def trunk_convs(trunk, x):
    """conv1 .. conv5 of a trunk on x, each cloned before the in-place ReLU overwrites it."""
    seen = []
    hooks = [m.register_forward_hook(lambda m, i, o: seen.append(o.clone()))
             for m in trunk.modules() if isinstance(m, torch.nn.Conv2d)]
    with torch.no_grad():
        trunk(x)
    for h in hooks:
        h.remove()
    return [s[0].double().numpy() for s in seen]


def worst(ours, ref) -> float:
    """The largest error of any layer, relative to that layer's largest value."""
    return max(float(np.abs(a - b).max() / np.abs(b).max()) for a, b in zip(ours, ref))


@pytest.fixture(scope="module")
def release():
    folder = shared_weights(RELEASE)
    x = np.random.default_rng(0).uniform(-120, 140, (3, 99, 99))  # RGB 0..255 minus the mean: what conv1 sees
    return folder, torch.from_numpy(x).float()[None], reference(folder, x)


def test_the_loaded_trunk_is_the_released_network_layer_by_layer(release):
    folder, x, ref = release
    bb = B.load_backbone("alexnet_caffenet", str(folder))
    ours = trunk_convs(bb.trunk, x)
    assert [o.shape for o in ours] == [r.shape for r in ref]
    assert worst(ours, ref) < 1e-4, [float(np.abs(a - b).max() / np.abs(b).max()) for a, b in zip(ours, ref)]


def _flip_back(state):
    return {k: v.flip(-1, -2) if k.endswith("weight") else v for k, v in state.items()}


def _swap_groups(state, convs=("features.4", "features.10", "features.12")):
    out = dict(state)
    for c in convs:
        for k in (f"{c}.weight", f"{c}.bias"):
            half = len(state[k]) // 2
            out[k] = torch.cat([state[k][half:], state[k][:half]])
    return out


@pytest.mark.parametrize("mutation", ["no flip", "groups swapped", "Caffe layer order (LRN before pool, k=1)"])
def test_the_check_notices_a_wrong_flip_group_order_or_layer_order(release, mutation):
    folder, x, ref = release
    bb = B.load_backbone("alexnet_caffenet", str(folder))
    state = bb.trunk.state_dict()
    trunk = bb.trunk
    if mutation == "no flip":
        trunk.load_state_dict(_flip_back(state))
    elif mutation == "groups swapped":
        trunk.load_state_dict(_swap_groups(state))
    else:
        trunk = B.load_backbone("alexnet_matconvnet", B.RANDOM).trunk
        trunk.load_state_dict(state)
    assert worst(trunk_convs(trunk, x), ref) > 1e-2


def test_the_input_is_rgb_minus_the_released_mean_and_the_map_is_the_papers(release):
    folder, _, _ = release
    bb = B.load_backbone("alexnet_caffenet", str(folder))
    mean = np.load(folder / "img_mean.npy").reshape(3, -1).mean(axis=1)
    np.testing.assert_allclose(bb.preprocess.mean, mean, atol=1e-3)
    assert bb.preprocess.std == (1.0, 1.0, 1.0) and bb.preprocess.mean[0] > bb.preprocess.mean[2]  # RGB, not BGR
    assert B.output_shape("alexnet_caffenet", 480, 640) == (256, 28, 38)  # 272,384-d, the paper's
    assert bb.weights.startswith(f"folder:{RELEASE}:sha256=")


def _copy(folder, tmp_path, drop=()):
    out = tmp_path / RELEASE
    out.mkdir()
    for p in folder.iterdir():
        if p.name not in drop:
            (out / p.name).symlink_to(p)
    return out


def test_an_incomplete_folder_names_the_missing_file_and_its_shape(release, tmp_path):
    folder = _copy(release[0], tmp_path, drop={"W1_3_65.npy"})
    with pytest.raises(B.WeightsError, match=r"W1_3_65\.npy not found \(conv4, group 2 of 2.*\(192, 3, 3, 192\)"):
        B.load_backbone("alexnet_caffenet", str(folder))


def test_an_array_of_the_wrong_shape_names_the_file_and_the_expected_shape(release, tmp_path):
    folder = _copy(release[0], tmp_path, drop={"W_2_65.npy", "SHA256SUMS"})
    np.save(folder / "W_2_65.npy", np.zeros((384, 3, 3, 256), np.float32))  # (out, kh, kw, in): transposed
    with pytest.raises(B.WeightsError, match=r"W_2_65\.npy: shape \(384, 3, 3, 256\), expected \(256, 3, 3, 384\)"):
        B.load_backbone("alexnet_caffenet", str(folder))


def test_a_damaged_file_is_refused_by_its_sha256(release, tmp_path):
    folder = _copy(release[0], tmp_path, drop={"b_2_65.npy"})
    np.save(folder / "b_2_65.npy", np.zeros(384, np.float32))
    with pytest.raises(B.WeightsError, match=r"b_2_65\.npy: SHA-256 differs"):
        B.load_backbone("alexnet_caffenet", str(folder))


def test_the_release_does_not_load_into_the_caffe_order(release):
    with pytest.raises(B.WeightsError, match="alexnet_caffenet, not alexnet_matconvnet"):
        B.load_backbone("alexnet_matconvnet", str(release[0]))


# ---------------------------------------------------------------- MatConvNet files (synthetic, in that layout)

def write_simplenn(path, trunk, order=("conv", "relu", "lrn", "pool"), old_fields=False, mean=(123.7, 116.8, 104.0)):
    """A MatConvNet SimpleNN model file (as imagenet-caffe-alex.mat): `layers`, a cell array of structs with
    type, name, weights {filters (kh, kw, in/groups, out), biases (1, out)}, stride, pad; LRN `param`
    [N kappa alpha beta]; `meta.normalization.averageImage`; then fc6 as a conv layer, as in the real file."""
    convs = [m for m in trunk.modules() if isinstance(m, torch.nn.Conv2d)]
    layers = []
    for i, c in enumerate(convs):
        f = c.weight.detach().permute(2, 3, 1, 0).numpy().astype(np.float32)
        b = c.bias.detach().numpy()[None].astype(np.float32)
        conv = {"type": "conv", "name": f"conv{i + 1}", "stride": float(c.stride[0]), "pad": float(c.padding[0])}
        if old_fields:
            conv |= {"filters": f, "biases": b}
        else:
            weights = np.empty(2, dtype=object)
            weights[0], weights[1] = f, b
            conv["weights"] = weights
        layers.append(conv)
        layers.append({"type": "relu", "name": f"relu{i + 1}"})
        if i < 2:
            after = {"lrn": {"type": "lrn", "name": f"norm{i + 1}", "param": np.array([5, 1, 2e-5, 0.75])},
                     "pool": {"type": "pool", "name": f"pool{i + 1}", "method": "max", "pool": np.array([3.0, 3.0]), "stride": 2.0}}
            layers += [after[k] for k in order[2:]]
    fc6 = np.empty(2, dtype=object)
    fc6[0], fc6[1] = np.zeros((6, 6, 256, 8), np.float32), np.zeros((1, 8), np.float32)
    layers.append({"type": "conv", "name": "fc6", "weights": fc6, "stride": 1.0, "pad": 0.0})
    cells = np.empty(len(layers), dtype=object)
    cells[:] = layers
    scipy.io.savemat(path, {"layers": cells, "meta": {"normalization": {"averageImage": np.array(mean)[None, None]}}})


@pytest.mark.parametrize("old_fields", [False, True])
def test_a_matconvnet_file_loads_as_it_is_with_its_mean(tmp_path, old_fields):
    source = B.load_backbone("alexnet_matconvnet", B.RANDOM, seed=3)
    path = tmp_path / "imagenet-caffe-alex.mat"
    write_simplenn(path, source.trunk, old_fields=old_fields)
    bb = B.load_backbone("alexnet_matconvnet", str(path))
    for k, v in source.trunk.state_dict().items():
        torch.testing.assert_close(bb.trunk.state_dict()[k], v, rtol=0, atol=0)  # no flip: MatConvNet correlates
    assert bb.preprocess.mean == pytest.approx((123.7, 116.8, 104.0)) and bb.preprocess.std == (1.0, 1.0, 1.0)
    assert bb.weights.startswith("file:imagenet-caffe-alex.mat:sha256=")
    x = torch.rand(1, 3, 99, 99) * 255
    with torch.no_grad():
        torch.testing.assert_close(bb(x), source.trunk(x - torch.tensor((123.7, 116.8, 104.0)).view(1, 3, 1, 1)))


def test_a_matconvnet_file_in_another_layer_order_or_shape_is_refused(tmp_path):
    trunk = B.load_backbone("alexnet_matconvnet", B.RANDOM).trunk
    path = tmp_path / "pool_then_lrn.mat"
    write_simplenn(path, trunk, order=("conv", "relu", "pool", "lrn"))
    with pytest.raises(B.WeightsError, match=r"pool_then_lrn\.mat: layers up to conv5 are conv relu pool lrn"):
        B.load_backbone("alexnet_matconvnet", str(path))
    vgg_sized = tmp_path / "other.mat"
    wide = B.load_backbone("alexnet_matconvnet", B.RANDOM).trunk
    wide.features[0] = torch.nn.Conv2d(3, 64, 11, stride=4)
    wide.features[4] = torch.nn.Conv2d(64, 256, 5, padding=2, groups=2)
    write_simplenn(vgg_sized, wide)
    with pytest.raises(B.WeightsError,
                       match=r"other\.mat: layer conv1 \(conv1\) has filters \(11, 11, 3, 64\).*expected \(11, 11, 3, 96\)"):
        B.load_backbone("alexnet_matconvnet", str(vgg_sized))


def test_a_missing_weights_folder_is_reported_before_any_work(tmp_path):
    assert "not found" in B.weights_problem("alexnet_caffenet", str(tmp_path / "nowhere"))
    assert B.weights_problem("alexnet_caffenet", str(tmp_path)) is None
