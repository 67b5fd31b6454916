"""Image layers: DrQ's random-shift augmentation and a DrQ-v2 style convolutional features extractor.

:class:`DrQEncoder` is the default features extractor of ``CnnPolicy`` (CPL, SFT, P-IQL). Its random
shift runs inside ``forward`` on whatever device the batch is on (the training device), and only in
training mode: SB3's ``predict`` and the validation metrics put the policy in evaluation mode, where the
encoder sees the images unchanged.
"""

from __future__ import annotations

import torch as th
import torch.nn.functional as F
from gymnasium import spaces
from stable_baselines3.common.preprocessing import is_image_space
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn


class RandomShift(nn.Module):
    """DrQ's augmentation: pad by ``pad`` pixels (replicating the border), then crop back to the original size
    at a random integer offset, independently for every image of the batch, or for every group of
    ``group_size`` consecutive images (the frames of one segment: see :func:`~sb3_cpl.common.policies.shift_per_segment`).

    Every output image is its input shifted by ``(dy, dx)`` with ``|dy|, |dx| <= pad``, the border pixels
    repeated where the shift uncovers the edge. ``pad = 0`` is the identity.

    :param pad: the largest shift in pixels along each axis (DrQ: 4 for 84x84 images)
    """

    def __init__(self, pad: int = 4) -> None:
        super().__init__()
        if pad < 0:
            raise ValueError(f"pad must be >= 0, got {pad}")
        self.pad = int(pad)
        self.group_size = 1  # consecutive images sharing one offset (set by shift_per_segment)

    def sample_offsets(self, n: int, device: th.device, generator: th.Generator | None = None) -> th.Tensor:
        """(n, 2) integer offsets (row, column) of the crops in the padded images, each in ``[0, 2 * pad]``."""
        return th.randint(0, 2 * self.pad + 1, (n, 2), device=device, generator=generator)

    def shift(self, x: th.Tensor, offsets: th.Tensor) -> th.Tensor:
        """Crop ``x`` (B, C, H, W), padded by ``pad``, at the given (B, 2) offsets (shift = offset - pad)."""
        if self.pad == 0:
            return x
        b, c, h, w = x.shape
        padded = F.pad(x, (self.pad,) * 4, mode="replicate")
        crops = padded.unfold(2, h, 1).unfold(3, w, 1)  # (B, C, 2 pad + 1, 2 pad + 1, H, W), a view
        return crops[th.arange(b, device=x.device), :, offsets[:, 0], offsets[:, 1]]

    def forward(self, x: th.Tensor) -> th.Tensor:
        """Randomly shifted copies of the float images ``x`` (B, C, H, W)."""
        if x.ndim != 4:
            raise ValueError(f"RandomShift expects images of shape (B, C, H, W), got {tuple(x.shape)}")
        if not x.is_floating_point():
            x = x.float()
        g = self.group_size
        if g > 1 and x.shape[0] % g == 0:  # one offset per segment, the same for all its frames
            return self.shift(x, self.sample_offsets(x.shape[0] // g, x.device).repeat_interleave(g, dim=0))
        return self.shift(x, self.sample_offsets(x.shape[0], x.device))

    def extra_repr(self) -> str:
        return f"pad={self.pad}"


class DrQEncoder(BaseFeaturesExtractor):
    """DrQ-v2's convolutional encoder as an SB3 features extractor, with random-shift augmentation.

    ``n_layers`` 3x3 convolutions of ``n_filters`` channels (the first with stride 2, the others with
    stride 1), ReLU after each, on images centred to ``[-0.5, 0.5]``; then DrQ-v2's trunk,
    ``Linear -> LayerNorm -> Tanh``, to ``features_dim`` features. For 64x64 images and the defaults, the
    convolutions give 32 x 25 x 25 features.

    In training mode (``module.train()``, which the offline loop sets before every gradient step) and with
    ``augment=True``, the images are first shifted at random by up to ``pad`` pixels (:class:`RandomShift`);
    in evaluation mode (``predict``, validation) they are not.

    The input is what SB3 hands a features extractor: images already divided by 255 (``normalize_images=True``).

    :param observation_space: a channel-first image space (uint8, values 0..255), e.g. ``Box(0, 255, (3, 64, 64))``
    :param features_dim: size of the output (DrQ-v2: 50)
    :param n_filters: channels of every convolution (DrQ-v2: 32)
    :param n_layers: number of convolutions (DrQ-v2: 4)
    :param augment: apply :class:`RandomShift` in training mode
    :param pad: the shift's padding in pixels (DrQ: 4)
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        features_dim: int = 50,
        n_filters: int = 32,
        n_layers: int = 4,
        augment: bool = True,
        pad: int = 4,
    ) -> None:
        if not isinstance(observation_space, spaces.Box) or len(observation_space.shape) != 3:
            raise ValueError(f"DrQEncoder needs a channel-first image observation space (C, H, W), got {observation_space}")
        if not is_image_space(observation_space, check_channels=False):
            raise ValueError(
                f"DrQEncoder needs uint8 images with values in [0, 255], got {observation_space} "
                "(a float observation space: use MlpPolicy, or a features extractor of your own)"
            )
        if n_layers < 1 or n_filters < 1 or features_dim < 1:
            raise ValueError(f"n_layers, n_filters and features_dim must be >= 1, got {n_layers}, {n_filters}, {features_dim}")
        super().__init__(observation_space, features_dim)
        n_channels, height, width = observation_space.shape
        layers: list[nn.Module] = []
        for i in range(n_layers):
            layers += [nn.Conv2d(n_channels if i == 0 else n_filters, n_filters, 3, stride=2 if i == 0 else 1), nn.ReLU()]
        self.convs = nn.Sequential(*layers, nn.Flatten())
        with th.no_grad():
            try:
                n_flat = int(self.convs(th.zeros(1, n_channels, height, width)).shape[1])
            except RuntimeError as e:
                raise ValueError(
                    f"images of {height}x{width} are too small for {n_layers} convolutions (3x3, the first with stride 2)"
                ) from e
        self.trunk = nn.Sequential(nn.Linear(n_flat, features_dim), nn.LayerNorm(features_dim), nn.Tanh())
        self.augment = bool(augment)
        self.pad = int(pad)
        self.shift = RandomShift(pad)

    def forward(self, observations: th.Tensor) -> th.Tensor:
        x = observations.float()
        if self.training and self.augment:
            x = self.shift(x)
        return self.trunk(self.convs(x - 0.5))
