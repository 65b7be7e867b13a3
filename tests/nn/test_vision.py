"""Image condition encoders: ResNet-18 with GroupNorm, crops, spatial softmax, multi-view, combiner."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from dmzoo.nn import ImageLowDimCondition, MultiViewImageCondition, ResNet18GN
from dmzoo.nn.vision import SpatialSoftmax, crop

TINY = dict(widths=(8, 16, 16, 32), blocks=(1, 1, 1, 1), num_keypoints=4, feature_dim=8)


def _images(batch, views, size, steps=None, seed=0):
    g = torch.Generator().manual_seed(seed)
    shape = (batch, views, 3, size, size) if steps is None else (batch, steps, views, 3, size, size)
    return torch.randint(0, 256, shape, generator=g, dtype=torch.uint8)


@pytest.mark.parametrize("size,crop_shape", [(84, (76, 76)), (96, (84, 84))])
@pytest.mark.parametrize("pool", ["spatial_softmax", "avg"])
def test_multiview_uint8_at_84_and_96_pixels(size, crop_shape, pool):
    torch.manual_seed(0)
    enc = MultiViewImageCondition(n_views=2, crop_shape=crop_shape, pool=pool, **TINY)
    images = _images(3, 2, size)
    out = enc(images)
    assert out.shape == (3, 2 * 8) and out.dtype == torch.float32 and torch.isfinite(out).all()
    out.square().sum().backward()
    dead = [n for n, p in enc.named_parameters() if n != "null_embedding" and (p.grad is None or not torch.any(p.grad != 0))]
    assert not dead


def test_random_crop_at_training_and_centre_crop_at_evaluation():
    torch.manual_seed(0)
    enc = MultiViewImageCondition(n_views=1, crop_shape=(76, 76), **TINY)
    images = _images(4, 1, 84)
    torch.manual_seed(1)
    a = enc(images)
    torch.manual_seed(2)
    b = enc(images)
    torch.manual_seed(1)
    a_again = enc(images)
    assert (a - b).abs().max() > 0  # different random crops
    torch.testing.assert_close(a, a_again)  # but reproducible under a seed
    enc.eval()
    torch.testing.assert_close(enc(images), enc(images))


def test_crop_windows_are_contiguous_sub_images():
    rows = torch.arange(10.0)[:, None] * 1000
    cols = torch.arange(12.0)[None, :]
    image = (rows + cols).expand(5, 2, 10, 12).contiguous()
    torch.manual_seed(0)
    out = crop(image, (4, 6), random=True)
    assert out.shape == (5, 2, 4, 6)
    offsets = out - out[:, :, :1, :1]
    expected = (torch.arange(4.0)[:, None] * 1000 + torch.arange(6.0)[None, :]).expand_as(offsets)
    torch.testing.assert_close(offsets, expected)
    assert len({float(v) for v in out[:, 0, 0, 0]}) > 1  # per-image windows, not one for the batch
    centre = crop(image, (4, 6), random=False)
    torch.testing.assert_close(centre, image[:, :, 3:7, 3:9])
    with pytest.raises(ValueError, match="larger than the images"):
        crop(image, (11, 6), random=False)


def test_spatial_softmax_finds_the_hot_spot():
    ss = SpatialSoftmax(1, num_keypoints=1)
    with torch.no_grad():
        ss.keypoints.weight.fill_(50.0)
        ss.keypoints.bias.zero_()
    fmap = torch.zeros(1, 1, 5, 7)
    fmap[0, 0, 0, 6] = 1.0  # top-right corner: x = +1, y = -1
    torch.testing.assert_close(ss(fmap), torch.tensor([[1.0, -1.0]]), atol=1e-3, rtol=0)


def test_group_norm_only_and_resnet18_size():
    enc = MultiViewImageCondition(n_views=2, **TINY)
    assert not any(isinstance(m, nn.modules.batchnorm._BatchNorm) for m in enc.modules())
    assert any(isinstance(m, nn.GroupNorm) for m in enc.modules())
    with torch.device("meta"):
        trunk = ResNet18GN()
    # torchvision's resnet18 without its fc layer has 11,176,512 parameters (GroupNorm has the same
    # affine parameters as BatchNorm).
    assert sum(p.numel() for p in trunk.parameters()) == 11_176_512


def test_observation_history_of_images_and_shared_encoder():
    torch.manual_seed(0)
    enc = MultiViewImageCondition(n_views=2, obs_steps=2, embed_dim=12, share_encoder=True, **TINY)
    assert len(enc.images.encoders) == 1
    out = enc(_images(3, 2, 84, steps=2))
    assert out.shape == (3, 12)
    with pytest.raises(ValueError, match=r"\(batch, 2, 2, 3, H, W\)"):
        enc(_images(3, 2, 84))


def test_image_lowdim_combiner_and_null_path():
    torch.manual_seed(0)
    enc = ImageLowDimCondition(n_views=2, lowdim_dim=5, obs_steps=1, embed_dim=16, **TINY)
    cond = {"image": _images(4, 2, 84), "lowdim": torch.randn(4, 5)}
    out = enc(cond)
    assert out.shape == (4, 16)
    changed = dict(cond, lowdim=cond["lowdim"] + 1.0)
    enc.eval()
    assert (enc(changed) - enc(cond)).abs().amax(dim=1).min() > 0  # the low-dim part matters
    keep = torch.tensor([True, False, True, False])
    dropped = enc(cond, keep=keep)
    torch.testing.assert_close(dropped[~keep], enc.null_embedding.expand(2, 16))
    raw = ImageLowDimCondition(n_views=2, lowdim_dim=5, **TINY)
    assert raw.embed_dim == 2 * 8 + 5
    with pytest.raises(ValueError, match=r"keys \['image', 'lowdim'\]"):
        enc({"image": cond["image"]})
    with pytest.raises(ValueError, match=r"lowdim must be \(batch, 1, 5\)"):
        enc({"image": cond["image"], "lowdim": torch.randn(4, 6)})
