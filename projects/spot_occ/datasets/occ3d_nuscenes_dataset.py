"""Occ3D-nuScenes dataset: nuScenes cameras with Occ3D labels in the ego frame (docs/design.md
section 10), and the RayIoU ray origins of every sample.

Glossary: N cameras (6), T frames of one scene, K ray origins of one sample.
"""
import os.path as osp
from collections import defaultdict
from pathlib import PurePath
from typing import Dict, List, Sequence

import numpy as np
from mmdet3d.registry import DATASETS
from mmengine.logging import print_log

from .calibration_checks import as_matrix
from .class_names import NUSCENES_CAMERAS, OCC3D_TRAIN_CLASSES
from .converters.nuscenes_occ_converter import pose_matrix, relative_to_root
from .nuscenes_occ_dataset import NuScenesOccDataset
from .occ3d_io import occ3d_labels_path

_SAMPLE_KEYS = ('token', 'lidar_path', 'scene_token', 'timestamp', 'cams', 'lidar2ego_translation',
                'lidar2ego_rotation', 'ego2global_translation', 'ego2global_rotation')
MAX_ORIGINS = 8  # RayIoU: at most 8 origins per sample (docs/design.md sec 10)
ORIGIN_RANGE = 39.0  # m, RayIoU: origins within 39 m, i.e. inside the +-40 m grid


def ray_origins(ego2globals: np.ndarray,
                lidar2egos: np.ndarray,
                current: int,
                max_origins: int = MAX_ORIGINS,
                origin_range: float = ORIGIN_RANGE) -> np.ndarray:
    """The RayIoU origins of one frame: the LiDAR positions of its scene's frames, in its ego
    frame (docs/design.md sec 10).

    A frame's LiDAR stands at ``inv(ego2global[current]) @ ego2global[t] @ lidar2ego[t] @ 0``.
    Those with ``|x| < origin_range`` and ``|y| < origin_range`` (inside the grid, less a
    margin) are kept; of more than ``max_origins``, that many evenly spaced in time (the first
    and the last kept among them). The frame's own LiDAR is always one of them.

    Args:
        ego2globals (np.ndarray): (T, 4, 4) ego -> global of the scene's frames, in time order.
        lidar2egos (np.ndarray): (T, 4, 4) lidar -> ego of the same frames.
        current (int): the frame whose ego frame the origins are given in.
        max_origins (int): K at most. Defaults to 8.
        origin_range (float): metres along x and along y. Defaults to 39.

    Returns:
        np.ndarray: (K, 3) float32 origins in metres, 1 <= K <= ``max_origins``, in time order.
    """
    to_current = np.linalg.inv(ego2globals[current]) @ ego2globals  # (T, 4, 4)
    origins = (to_current @ lidar2egos)[:, :3, 3]  # (T, 3): each LiDAR's position
    inside = np.all(np.abs(origins[:, :2]) < origin_range, axis=1)
    if not inside[current]:
        raise ValueError(f'the LiDAR of frame {current} stands at {origins[current]} of its '
                         f'ego frame, not within {origin_range} m: check lidar2ego')
    origins = origins[inside]
    if len(origins) > max_origins:
        origins = origins[np.round(np.linspace(0, len(origins) - 1, max_origins)).astype(int)]
    return origins.astype(np.float32)


def add_ray_origins(data_list: List[Dict], max_origins: int, origin_range: float) -> None:
    """Set ``ray_origins`` (K, 3) of every data info from the infos of its scene.

    Args:
        data_list (list[dict]): data infos with ``scene_token``, ``timestamp``, ``ego2global``
            and ``lidar2grid`` (lidar -> ego), all the frames of the file.
        max_origins (int): see :func:`ray_origins`.
        origin_range (float): see :func:`ray_origins`.
    """
    scenes = defaultdict(list)
    for info in data_list:
        scenes[info['scene_token']].append(info)
    for frames in scenes.values():
        frames.sort(key=lambda info: info['timestamp'])
        ego2globals = np.stack([info['ego2global'] for info in frames])  # (T, 4, 4)
        lidar2egos = np.stack([info['lidar2grid'] for info in frames])  # (T, 4, 4)
        for current, info in enumerate(frames):
            try:
                info['ray_origins'] = ray_origins(ego2globals, lidar2egos, current, max_origins,
                                                  origin_range)
            except ValueError as err:
                raise ValueError(f'token {info["token"]}: {err}') from None


def _pose(info: Dict, name: str) -> np.ndarray:
    """(4, 4) float64 pose of the info's ``{name}_translation`` / ``{name}_rotation`` (wxyz)."""
    translation = as_matrix(info[f'{name}_translation'], f'{name}_translation', [(3, )])
    rotation = as_matrix(info[f'{name}_rotation'], f'{name}_rotation', [(4, )])
    if np.linalg.norm(rotation) < 1e-6:
        raise ValueError(f'{name}_rotation {rotation.tolist()} is not a quaternion')
    return pose_matrix(translation, rotation)


@DATASETS.register_module()
class Occ3DNuScenesDataset(NuScenesOccDataset):
    """nuScenes samples with Occ3D-nuScenes labels, from an Occ3D-challenge info pkl.

    Differs from :class:`NuScenesOccDataset` in:

    - the infos: the Occ3D challenge's layout (``occ_infos_temporal_{split}.pkl`` of
      ``tools/create_data.py occ3d`` or of the challenge code): per sample ``token``,
      ``lidar_path``, ``scene_token``, ``timestamp``, ``cams`` (as for NuScenesOccDataset),
      ``lidar2ego_*``, ``ego2global_*`` and ``scene_name`` or ``occ_gt_path``
      (``.../{scene_name}/{token}/labels.npz``). File paths may carry a prefix before
      ``samples/`` (the challenge pkls hold ``./data/nuscenes/samples/...``); it is dropped.
    - the grid frame: Occ3D's grid is in the ego frame, so ``cam2lidar`` and ``lidar2img`` (the
      model's names for camera -> grid frame and grid frame -> image) hold camera -> ego
      (``lidar2ego @ sensor2lidar``) and ego -> image; ``lidar2grid`` (4, 4) float64 =
      lidar2ego takes the LiDAR points there (:class:`.transforms.LoadDepthFromPoints`).
    - the GT: ``occ_path`` = ``{occ_root}/{scene_name}/{token}/labels.npz``, read by
      :class:`.transforms.LoadOcc3DOccupancy`.
    - ``ray_origins`` (K, 3) float32: the RayIoU origins (:func:`ray_origins`) among the
      frames of the sample's scene in the info file; and ``ego2global`` (4, 4) float64,
      ``scene_token``, ``scene_name``, ``timestamp``.

    At build time it logs the ``train_mask`` of its pipeline's LoadOcc3DOccupancy (a model
    trained with the camera mask and one without differ by many points, docs/design.md sec 10).

    Args:
        ann_file (str): the info pkl, relative to ``data_root`` unless absolute.
        data_root (str): the nuScenes root. Defaults to 'data/nuscenes'.
        occ_root (str): the Occ3D ``gts`` folder, used as given. Defaults to 'data/gts'.
        cameras (Sequence[str]): camera order. Defaults to NUSCENES_CAMERAS.
        with_occ (bool): whether samples carry ``occ_path``. Defaults to True.
        max_origins (int): ray origins per sample at most. Defaults to 8.
        origin_range (float): ray origins within this many metres along x and y.
            Defaults to 39.
        **kwargs: the arguments of :class:`BaseOccDataset`.
    """

    METAINFO = dict(classes=OCC3D_TRAIN_CLASSES)

    def __init__(self,
                 *,
                 ann_file: str,
                 data_root: str = 'data/nuscenes',
                 occ_root: str = 'data/gts',
                 cameras: Sequence[str] = NUSCENES_CAMERAS,
                 with_occ: bool = True,
                 max_origins: int = MAX_ORIGINS,
                 origin_range: float = ORIGIN_RANGE,
                 **kwargs) -> None:
        self.max_origins = max_origins
        self.origin_range = origin_range
        super().__init__(
            ann_file=ann_file,
            data_root=data_root,
            occ_root=occ_root,
            cameras=cameras,
            with_occ=with_occ,
            **kwargs)
        self._log_train_mask()

    def _log_train_mask(self) -> None:
        """Log (print) which GT training mask the pipeline applies."""
        from .transforms.load_occ3d_occupancy import TRAIN_MASKS
        masks = [t.train_mask for t in self.pipeline.transforms if hasattr(t, 'train_mask')]
        what = '; '.join(f'train_mask={mask!r}: {TRAIN_MASKS[mask]}' for mask in masks)
        print_log(
            f'{type(self).__name__} ({self.ann_file}, test_mode={self.test_mode}): '
            f'{what or "no LoadOcc3DOccupancy in the pipeline, no GT"}',
            logger='current')

    def load_data_list(self) -> List[dict]:
        data_list = super().load_data_list()
        add_ray_origins(data_list, self.max_origins, self.origin_range)
        return data_list

    @staticmethod
    def _scene_name(info: Dict) -> str:
        """``scene_name`` of the info, else the scene folder of its ``occ_gt_path``."""
        if 'scene_name' in info:
            return info['scene_name']
        if 'occ_gt_path' in info:
            return PurePath(info['occ_gt_path']).parts[-3]  # .../{scene}/{token}/labels.npz
        raise ValueError(f'token {info["token"]} has neither scene_name nor occ_gt_path')

    def parse_data_info(self, info: Dict) -> Dict:
        token = info.get('token', '?')
        self._require(info, _SAMPLE_KEYS, f'token {token}')
        lidar2ego, ego2global = _pose(info, 'lidar2ego'), _pose(info, 'ego2global')
        data_paths, matrices = self._cameras(info, token)
        cam2grid = lidar2ego @ matrices['cam2lidar']  # (N, 4, 4) camera -> ego
        scene_name = self._scene_name(info)
        occ_path = occ3d_labels_path(self.occ_root, scene_name, token) if self.with_occ else None
        return dict(
            token=token,
            scene_token=info['scene_token'],
            scene_name=scene_name,
            timestamp=info['timestamp'],
            img_paths=[osp.join(self.data_root, relative_to_root(path)) for path in data_paths],
            cam_names=list(self.cameras),
            lidar_path=osp.join(self.data_root, relative_to_root(info['lidar_path'])),
            occ_path=occ_path,
            bda_matrix=np.eye(4, dtype=np.float32),
            cam2img=matrices['cam2img'].astype(np.float32),
            cam2lidar=cam2grid.astype(np.float32),
            lidar2img=(matrices['cam2img'] @ np.linalg.inv(cam2grid)).astype(np.float32),
            lidar2grid=lidar2ego,
            ego2global=ego2global)
