"""Pack a processed sample into ``inputs`` and a ``Det3DDataSample``.

Glossary: N cameras, (H, W) augmented image size, (X, Y, Z) GT grid shape.
"""
from typing import Dict, Sequence

import numpy as np
import torch
from mmcv.transforms import BaseTransform
from mmdet3d.registry import TRANSFORMS
from mmdet3d.structures import Det3DDataSample

REQUIRED_META_KEYS = ('cam2img', 'cam2lidar', 'lidar2img', 'img_aug_matrix', 'bda_matrix',
                      'sample_idx')
EXTRA_META_KEYS = ('token', 'scene_token', 'lidar_token', 'frame_id', 'sequence', 'ori_shape',
                   'img_paths', 'lidar_path', 'occ_path', 'ray_origins')
_FLOAT32_KEYS = ('cam2img', 'cam2lidar', 'lidar2img', 'img_aug_matrix', 'bda_matrix', 'ray_origins')
_MASK_KEYS = ('gt_mask_camera', 'gt_mask_lidar')


@TRANSFORMS.register_module()
class PackOccInputs(BaseTransform):
    """Produce ``{'inputs': {'img': (N, 3, H, W) uint8}, 'data_samples': Det3DDataSample}``.

    Metainfo: the matrices of ``meta_keys`` as float32 numpy arrays (``cam2img``,
    ``cam2lidar``, ``lidar2img``, ``img_aug_matrix`` (N, 4, 4), ``bda_matrix`` (4, 4)),
    ``img_shape`` ``(H, W)``, ``sample_idx``, plus each of ``extra_meta_keys`` the sample has
    (Occ3D: ``ray_origins`` (K, 3) float32, the RayIoU origins in metres of the grid frame).
    Data fields, when loaded: ``gt_occ`` torch.uint8 (X, Y, Z), ``gt_depth`` torch.float32
    (N, H, W) and, for Occ3D, ``gt_mask_camera`` / ``gt_mask_lidar`` torch.bool (X, Y, Z).

    Args:
        meta_keys (Sequence[str]): keys that must be present. Defaults to REQUIRED_META_KEYS.
        extra_meta_keys (Sequence[str]): keys copied when present. Defaults to
            EXTRA_META_KEYS.
    """

    def __init__(self,
                 *,
                 meta_keys: Sequence[str] = REQUIRED_META_KEYS,
                 extra_meta_keys: Sequence[str] = EXTRA_META_KEYS) -> None:
        self.meta_keys = tuple(meta_keys)
        self.extra_meta_keys = tuple(extra_meta_keys)

    def transform(self, results: Dict) -> Dict:
        shapes = {image.shape for image in results['img']}
        if len(shapes) != 1:
            raise ValueError(f'PackOccInputs: sample {results.get("sample_idx")} has images of '
                             f'different shapes {sorted(shapes)}; add ImageAugmentation')
        images = np.stack(results['img'])  # (N, H, W, 3)
        missing = [key for key in self.meta_keys if key not in results]
        if missing:
            raise KeyError(f'PackOccInputs: sample {results.get("sample_idx")} lacks {missing}')
        metainfo = {key: results[key] for key in self.meta_keys}
        metainfo.update({key: results[key] for key in self.extra_meta_keys if key in results})
        for key in _FLOAT32_KEYS:
            if key in metainfo:
                metainfo[key] = np.asarray(metainfo[key], dtype=np.float32)
        metainfo['img_shape'] = images.shape[1:3]
        data_sample = Det3DDataSample(metainfo=metainfo)
        if 'gt_occ' in results:
            data_sample.gt_occ = torch.from_numpy(
                np.ascontiguousarray(results['gt_occ'], dtype=np.uint8))
        if 'gt_depth' in results:
            data_sample.gt_depth = torch.from_numpy(results['gt_depth'].astype(np.float32))
        for key in _MASK_KEYS:
            if key in results:
                data_sample.set_data(
                    {key: torch.from_numpy(np.ascontiguousarray(results[key], dtype=bool))})
        img = torch.from_numpy(images).permute(0, 3, 1, 2).contiguous()  # (N, 3, H, W)
        return {'inputs': {'img': img}, 'data_samples': data_sample}

    def __repr__(self) -> str:
        return (f'{self.__class__.__name__}(meta_keys={self.meta_keys}, '
                f'extra_meta_keys={self.extra_meta_keys})')
