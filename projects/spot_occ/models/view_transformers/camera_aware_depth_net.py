"""BEVDepth-style camera-aware depth and context network.

Glossary: M = B * N camera images, C_in image feature channels, C_mid hidden channels,
D depth bins, C context channels, (h, w) image feature size.

Differs from BEVDepth's DepthNet in using a plain 3x3 convolution where BEVDepth has a
deformable one (no CUDA-only op on this path) and mmdet's DetectoRS ASPP.

``ray_embedding`` (ours, off by default, not the paper's): every feature pixel also gets an
embedding of the unit direction of its ray in the (augmented) lidar frame, added to the reduced
features. The camera gates see one parameter vector per image; the ray tells each pixel where it
looks, which with a camera at a fixed height is most of the ground's depth (a flat ground at
height -h along a ray of elevation component ``r_z < 0`` lies at range ``h / -r_z``).
"""
from typing import Optional, Sequence, Tuple

import torch
from mmcv.cnn import ConvModule
from mmdet.models.backbones.resnet import BasicBlock
from mmdet.models.necks.rfp import ASPP
from torch import nn

from .lss_functional import NUM_CAMERA_PARAMS


class CameraGate(nn.Module):
    """An MLP of camera parameters followed by squeeze-and-excitation gating of a feature map.

    Args:
        channels (int): C_mid, channels of the gated map and of the MLP.
        num_params (int): length of the camera-parameter vector.
    """

    def __init__(self, channels: int, num_params: int = NUM_CAMERA_PARAMS) -> None:
        super().__init__()
        self.mlp = nn.Sequential(
            nn.Linear(num_params, channels), nn.ReLU(inplace=True), nn.Linear(channels, channels))
        self.reduce = nn.Conv2d(channels, channels, 1)
        self.expand = nn.Conv2d(channels, channels, 1)

    def forward(self, x: torch.Tensor, camera_params: torch.Tensor) -> torch.Tensor:
        """Gate ``x`` (M, C_mid, h, w) by ``camera_params`` (M, 27); returns (M, C_mid, h, w)."""
        embedding = self.mlp(camera_params)[:, :, None, None]  # (M, C_mid, 1, 1)
        gate = self.expand(torch.relu(self.reduce(embedding))).sigmoid()
        return x * gate


class CameraAwareDepthNet(nn.Module):
    """Predicts depth logits and context features from image features and camera parameters.

    ``reduce_conv (3x3) -> [depth gate -> 3 residual blocks -> ASPP -> 3x3 conv -> 1x1 to D]``
    and ``[context gate -> 1x1 to C]``.

    Args:
        in_channels (int): C_in.
        mid_channels (int): C_mid.
        depth_channels (int): D.
        context_channels (int): C.
        num_res_blocks (int): residual blocks of the depth branch. Defaults to 3.
        aspp_dilations (Sequence[int]): dilations of the ASPP branches, the last one being the
            global-pool branch (must be 1). Defaults to (1, 6, 12, 1).
        ray_embedding (bool): add a two-layer 1x1 MLP of each pixel's ray direction to the
            reduced features (module docstring). Defaults to False.
    """

    def __init__(self,
                 in_channels: int,
                 mid_channels: int,
                 depth_channels: int,
                 context_channels: int,
                 num_res_blocks: int = 3,
                 aspp_dilations: Sequence[int] = (1, 6, 12, 1),
                 ray_embedding: bool = False) -> None:
        super().__init__()
        norm_cfg = dict(type='BN')
        self.reduce_conv = ConvModule(in_channels, mid_channels, 3, padding=1, norm_cfg=norm_cfg)
        self.param_norm = nn.BatchNorm1d(NUM_CAMERA_PARAMS)
        self.depth_gate = CameraGate(mid_channels)
        self.context_gate = CameraGate(mid_channels)
        self.context_conv = nn.Conv2d(mid_channels, context_channels, 1)
        self.ray_embed = None  # (M, 3, h, w) ray directions -> (M, C_mid, h, w)
        if ray_embedding:
            self.ray_embed = nn.Sequential(
                nn.Conv2d(3, mid_channels, 1), nn.ReLU(inplace=True),
                nn.Conv2d(mid_channels, mid_channels, 1))
        blocks = [BasicBlock(mid_channels, mid_channels) for _ in range(num_res_blocks)]
        self.depth_conv = nn.Sequential(
            *blocks, ASPP(mid_channels, mid_channels, dilations=tuple(aspp_dilations)),
            ConvModule(mid_channels * len(aspp_dilations), mid_channels, 1, norm_cfg=norm_cfg),
            ConvModule(mid_channels, mid_channels, 3, padding=1, norm_cfg=norm_cfg),
            nn.Conv2d(mid_channels, depth_channels, 1))

    def forward(self,
                x: torch.Tensor,
                camera_params: torch.Tensor,
                rays: Optional[torch.Tensor] = None) -> Tuple[torch.Tensor, torch.Tensor]:
        """Run the net.

        Args:
            x (torch.Tensor): (M, C_in, h, w) image features.
            camera_params (torch.Tensor): (M, 27) camera parameters.
            rays (torch.Tensor, optional): (M, 3, h, w) unit ray directions; required with
                ``ray_embedding``, ignored without.

        Returns:
            tuple[torch.Tensor, torch.Tensor]: (M, D, h, w) depth logits and (M, C, h, w)
            context features.
        """
        params = self.param_norm(camera_params)
        x = self.reduce_conv(x)  # (M, C_mid, h, w)
        if self.ray_embed is not None:
            if rays is None:
                raise ValueError('camera_aware_depth_net.py: ray_embedding needs the rays')
            x = x + self.ray_embed(rays)
        context = self.context_conv(self.context_gate(x, params))  # (M, C, h, w)
        depth_logits = self.depth_conv(self.depth_gate(x, params))  # (M, D, h, w)
        return depth_logits, context
