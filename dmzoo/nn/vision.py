"""Image condition encoders for multi-view RGB observations, written on plain torch.

* :class:`ResNet18GN` is a ResNet-18 with GroupNorm in place of BatchNorm: BatchNorm's running
  statistics are not parameters, so an EMA copy of the weights would pair averaged weights with
  stale statistics (Diffusion Policy makes the same replacement).
* :class:`ImageEncoder` crops (random at training, centred at evaluation), runs the trunk and reads
  out either a spatial softmax (expected 2-D positions of learned keypoints, robomimic style) or a
  global average pool, then a linear layer to ``feature_dim``.
* :class:`MultiViewImageCondition` encodes ``(batch, views, 3, H, W)`` or
  ``(batch, obs_steps, views, 3, H, W)`` uint8 images; :class:`ImageLowDimCondition` combines
  them with low-dimensional observations (proprioception).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from .base import ConditionEncoder
from .common import group_norm
from .registry import CONDITION_ENCODERS

POOLS = ("spatial_softmax", "avg")


class _BasicBlock(nn.Module):
    """ResNet basic block (two 3x3 convs) with GroupNorm (groups of 16 channels)."""

    def __init__(self, in_dim: int, out_dim: int, stride: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(in_dim, out_dim, 3, stride, 1, bias=False)
        self.norm1 = group_norm(out_dim, max(1, out_dim // 16))
        self.conv2 = nn.Conv2d(out_dim, out_dim, 3, 1, 1, bias=False)
        self.norm2 = group_norm(out_dim, max(1, out_dim // 16))
        self.act = nn.ReLU()
        self.down = None
        if stride != 1 or in_dim != out_dim:
            self.down = nn.Sequential(nn.Conv2d(in_dim, out_dim, 1, stride, bias=False), group_norm(out_dim, max(1, out_dim // 16)))

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        out = self.act(self.norm1(self.conv1(h)))
        out = self.norm2(self.conv2(out))
        return self.act(out + (h if self.down is None else self.down(h)))


class ResNet18GN(nn.Module):
    """ResNet-18 trunk (stem conv 7x7/2 + max-pool, four stages) with GroupNorm; output stride 32.

    ``widths`` / ``blocks`` default to ResNet-18's (64-128-256-512, two blocks per stage); tests
    use smaller widths.
    """

    def __init__(self, widths: Sequence[int] = (64, 128, 256, 512), blocks: Sequence[int] = (2, 2, 2, 2), in_channels: int = 3) -> None:
        super().__init__()
        if len(widths) != len(blocks) or not widths or min(blocks) < 1:
            raise ValueError(f"ResNet18GN needs one block count >= 1 per width, got widths={list(widths)}, blocks={list(blocks)}")
        self.stem = nn.Sequential(
            nn.Conv2d(in_channels, widths[0], 7, 2, 3, bias=False), group_norm(widths[0], max(1, widths[0] // 16)),
            nn.ReLU(), nn.MaxPool2d(3, 2, 1),
        )
        stages: list[nn.Module] = []
        dim = widths[0]
        for i, (width, n) in enumerate(zip(widths, blocks)):
            stride = 1 if i == 0 else 2
            stages.append(nn.Sequential(*[_BasicBlock(dim if j == 0 else width, width, stride if j == 0 else 1) for j in range(n)]))
            dim = width
        self.stages = nn.Sequential(*stages)
        self.out_channels = dim

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.stages(self.stem(images))


class SpatialSoftmax(nn.Module):
    """Keypoints from a feature map: a 1x1 conv to ``num_keypoints`` maps, a softmax over positions
    and the expected ``(x, y)`` in [-1, 1] of each map; output ``(N, 2 * num_keypoints)``."""

    def __init__(self, in_channels: int, num_keypoints: int = 32) -> None:
        super().__init__()
        self.keypoints = nn.Conv2d(in_channels, num_keypoints, 1)
        self.num_keypoints = num_keypoints

    def forward(self, fmap: torch.Tensor) -> torch.Tensor:
        n, _, h, w = fmap.shape
        attention = self.keypoints(fmap).flatten(2).softmax(dim=-1)  # (N, K, H*W)
        ys, xs = torch.meshgrid(
            torch.linspace(-1, 1, h, device=fmap.device, dtype=fmap.dtype),
            torch.linspace(-1, 1, w, device=fmap.device, dtype=fmap.dtype),
            indexing="ij",
        )
        grid = torch.stack([xs.flatten(), ys.flatten()], dim=-1)  # (H*W, 2)
        return (attention @ grid).reshape(n, 2 * self.num_keypoints)


def crop(images: torch.Tensor, size: tuple[int, int], random: bool) -> torch.Tensor:
    """Crop ``(N, C, H, W)`` to ``size``: an independent random window per image, or the centre."""
    n, c, h, w = images.shape
    ch, cw = size
    if ch > h or cw > w:
        raise ValueError(f"crop {size} is larger than the images ({h}, {w})")
    if (ch, cw) == (h, w):
        return images
    if not random:
        top, left = (h - ch) // 2, (w - cw) // 2
        return images[:, :, top : top + ch, left : left + cw]
    top = torch.randint(0, h - ch + 1, (n,), device=images.device)
    left = torch.randint(0, w - cw + 1, (n,), device=images.device)
    rows = (top[:, None] + torch.arange(ch, device=images.device))[:, None, :, None].expand(n, c, ch, w)
    images = images.gather(2, rows)
    cols = (left[:, None] + torch.arange(cw, device=images.device))[:, None, None, :].expand(n, c, ch, cw)
    return images.gather(3, cols)


class ImageEncoder(nn.Module):
    """One view: uint8 (or [0, 1] float) ``(N, 3, H, W)`` -> ``(N, feature_dim)``."""

    def __init__(
        self,
        feature_dim: int = 64,
        crop_shape: Sequence[int] | None = (76, 76),
        pool: str = "spatial_softmax",
        widths: Sequence[int] = (64, 128, 256, 512),
        blocks: Sequence[int] = (2, 2, 2, 2),
        num_keypoints: int = 32,
    ) -> None:
        super().__init__()
        if pool not in POOLS:
            raise ValueError(f"unknown pool {pool!r}; expected one of {POOLS}")
        if crop_shape is not None and (len(crop_shape) != 2 or min(crop_shape) < 1):
            raise ValueError(f"crop_shape must be (height, width) or None, got {crop_shape}")
        self.crop_shape = None if crop_shape is None else (int(crop_shape[0]), int(crop_shape[1]))
        self.trunk = ResNet18GN(widths, blocks)
        if pool == "spatial_softmax":
            self.pool: nn.Module = SpatialSoftmax(self.trunk.out_channels, num_keypoints)
            pooled = 2 * num_keypoints
        else:
            self.pool = nn.Sequential(nn.AdaptiveAvgPool2d(1), nn.Flatten())
            pooled = self.trunk.out_channels
        self.head = nn.Linear(pooled, feature_dim)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        if images.dim() != 4 or images.shape[1] != 3:
            raise ValueError(f"ImageEncoder expects (N, 3, H, W) images, got {tuple(images.shape)}")
        x = images.float() / 255.0 if images.dtype == torch.uint8 else images.float()
        if self.crop_shape is not None:
            x = crop(x, self.crop_shape, random=self.training)
        # [0, 1] -> [-1, 1]: zero-centred input for the first conv.
        return self.head(self.pool(self.trunk(2.0 * x - 1.0)))


class MultiViewImageEncoder(nn.Module):
    """Encodes ``(batch, [obs_steps,] views, 3, H, W)`` images to ``(batch, obs_steps * views * feature_dim)``.

    Each view has its own :class:`ImageEncoder` (``share_encoder=False``, Diffusion Policy's
    default) or all views share one.
    """

    def __init__(
        self,
        n_views: int,
        obs_steps: int = 1,
        feature_dim: int = 64,
        crop_shape: Sequence[int] | None = (76, 76),
        pool: str = "spatial_softmax",
        share_encoder: bool = False,
        widths: Sequence[int] = (64, 128, 256, 512),
        blocks: Sequence[int] = (2, 2, 2, 2),
        num_keypoints: int = 32,
    ) -> None:
        super().__init__()
        if n_views < 1 or obs_steps < 1:
            raise ValueError(f"need n_views >= 1 and obs_steps >= 1, got {n_views} and {obs_steps}")
        self.n_views, self.obs_steps, self.feature_dim = n_views, obs_steps, feature_dim
        n_encoders = 1 if share_encoder else n_views
        self.encoders = nn.ModuleList(
            [ImageEncoder(feature_dim, crop_shape, pool, widths, blocks, num_keypoints) for _ in range(n_encoders)]
        )
        self.out_dim = obs_steps * n_views * feature_dim

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        if images.dim() == 5 and self.obs_steps == 1:
            images = images[:, None]
        if images.dim() != 6 or images.shape[1:4] != (self.obs_steps, self.n_views, 3):
            raise ValueError(
                f"expected images of shape (batch, {self.obs_steps}, {self.n_views}, 3, H, W)"
                + (f" or (batch, {self.n_views}, 3, H, W)" if self.obs_steps == 1 else "")
                + f", got {tuple(images.shape)}"
            )
        b = images.shape[0]
        features = []
        for v in range(self.n_views):
            encoder = self.encoders[0 if len(self.encoders) == 1 else v]
            view = images[:, :, v].flatten(0, 1)  # (batch * obs_steps, 3, H, W)
            features.append(encoder(view).reshape(b, self.obs_steps, self.feature_dim))
        return torch.stack(features, dim=2).flatten(1)  # ordered (step, view, feature)


@CONDITION_ENCODERS.register("multiview_image", "image")
class MultiViewImageCondition(ConditionEncoder):
    """Condition encoder for multi-view RGB observations; see :class:`MultiViewImageEncoder`.

    With ``embed_dim=None`` the concatenated view features are the embedding (Diffusion Policy);
    otherwise a linear layer maps them to ``embed_dim``.
    """

    def __init__(
        self,
        n_views: int,
        obs_steps: int = 1,
        embed_dim: int | None = None,
        feature_dim: int = 64,
        crop_shape: Sequence[int] | None = (76, 76),
        pool: str = "spatial_softmax",
        share_encoder: bool = False,
        widths: Sequence[int] = (64, 128, 256, 512),
        blocks: Sequence[int] = (2, 2, 2, 2),
        num_keypoints: int = 32,
        dropout: float = 0.0,
        null: str = "learned",
    ) -> None:
        encoder = MultiViewImageEncoder(n_views, obs_steps, feature_dim, crop_shape, pool, share_encoder, widths, blocks, num_keypoints)
        super().__init__(embed_dim or encoder.out_dim, dropout, null)
        self.images = encoder
        self.proj = nn.Linear(encoder.out_dim, embed_dim) if embed_dim else nn.Identity()

    def encode(self, condition: torch.Tensor) -> torch.Tensor:
        return self.proj(self.images(condition))


@CONDITION_ENCODERS.register("image_lowdim")
class ImageLowDimCondition(ConditionEncoder):
    """Combines multi-view images with low-dim observations.

    The condition is a dict ``{"image": (batch, [obs_steps,] views, 3, H, W) uint8,
    "lowdim": (batch, [obs_steps,] lowdim_dim)}``; the image features and the flattened low-dim
    history are concatenated, then mapped to ``embed_dim`` by a linear layer (or kept as they are
    with ``embed_dim=None``).
    """

    def __init__(
        self,
        n_views: int,
        lowdim_dim: int,
        obs_steps: int = 1,
        embed_dim: int | None = None,
        feature_dim: int = 64,
        crop_shape: Sequence[int] | None = (76, 76),
        pool: str = "spatial_softmax",
        share_encoder: bool = False,
        widths: Sequence[int] = (64, 128, 256, 512),
        blocks: Sequence[int] = (2, 2, 2, 2),
        num_keypoints: int = 32,
        dropout: float = 0.0,
        null: str = "learned",
    ) -> None:
        encoder = MultiViewImageEncoder(n_views, obs_steps, feature_dim, crop_shape, pool, share_encoder, widths, blocks, num_keypoints)
        joint = encoder.out_dim + obs_steps * lowdim_dim
        super().__init__(embed_dim or joint, dropout, null)
        self.images = encoder
        self.lowdim_dim, self.obs_steps = lowdim_dim, obs_steps
        self.proj = nn.Linear(joint, embed_dim) if embed_dim else nn.Identity()

    def encode(self, condition: dict[str, torch.Tensor]) -> torch.Tensor:  # type: ignore[override]
        if not isinstance(condition, dict) or set(condition) != {"image", "lowdim"}:
            got = sorted(condition) if isinstance(condition, dict) else type(condition).__name__
            raise ValueError(f"ImageLowDimCondition expects a dict with keys ['image', 'lowdim'], got {got}")
        lowdim = condition["lowdim"]
        if lowdim.dim() == 2 and self.obs_steps == 1:
            lowdim = lowdim[:, None]
        if lowdim.dim() != 3 or lowdim.shape[1:] != (self.obs_steps, self.lowdim_dim):
            raise ValueError(f"lowdim must be (batch, {self.obs_steps}, {self.lowdim_dim}), got {tuple(lowdim.shape)}")
        return self.proj(torch.cat([self.images(condition["image"]), lowdim.float().flatten(1)], dim=-1))
