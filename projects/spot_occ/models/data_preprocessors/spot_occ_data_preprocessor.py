"""Data preprocessor of SPOT-Occ: stacks and normalises multi-camera images.

Glossary: B batch, N cameras, (H, W) augmented image size.
"""
from typing import Sequence

import torch
from mmdet3d.registry import MODELS
from mmengine.model import BaseDataPreprocessor


@MODELS.register_module()
class SPOTOccDataPreprocessor(BaseDataPreprocessor):
    """Moves a batch to the device, stacks the camera images and normalises them.

    Differs from mmdet3d's ``Det3DDataPreprocessor`` in doing no voxelisation, padding or
    channel swapping: the pipeline already produces RGB images of one size.

    Args:
        mean (Sequence[float]): per-channel RGB mean. Defaults to ImageNet.
        std (Sequence[float]): per-channel RGB std. Defaults to ImageNet.
    """

    def __init__(
        self,
        mean: Sequence[float] = (123.675, 116.28, 103.53),
        std: Sequence[float] = (58.395, 57.12, 57.375)
    ) -> None:
        super().__init__()
        self.register_buffer('mean', torch.tensor(mean).view(1, 1, 3, 1, 1), persistent=False)
        self.register_buffer('std', torch.tensor(std).view(1, 1, 3, 1, 1), persistent=False)

    def forward(self, data: dict, training: bool = False) -> dict:
        """Preprocess.

        Args:
            data (dict): ``inputs = {'img': list of B uint8 (N, 3, H, W)}`` (or a stacked
                (B, N, 3, H, W) tensor) and ``data_samples`` (list of ``Det3DDataSample``).
            training (bool): unused, images are processed the same way. Defaults to False.

        Returns:
            dict: ``inputs = {'img': float (B, N, 3, H, W)}`` normalised, and the data samples
            (their tensors, e.g. ``gt_occ`` and ``gt_depth``, on the device).
        """
        data = self.cast_data(data)
        inputs = data['inputs']
        if 'img' not in inputs:
            raise KeyError("spot_occ_data_preprocessor.py: data['inputs'] has no 'img'")
        images = inputs['img']
        if isinstance(images, (list, tuple)):
            shapes = {tuple(img.shape) for img in images}
            if len(shapes) != 1:
                raise ValueError(f'spot_occ_data_preprocessor.py: images of one batch must '
                                 f'share (N, 3, H, W), got {sorted(shapes)}')
            images = torch.stack(list(images))  # (B, N, 3, H, W)
        if images.dim() != 5 or images.shape[2] != 3:
            raise ValueError(f'spot_occ_data_preprocessor.py: expected (B, N, 3, H, W) images, '
                             f'got {tuple(images.shape)}')
        images = (images.float() - self.mean) / self.std
        return dict(inputs=dict(img=images), data_samples=data.get('data_samples'))
