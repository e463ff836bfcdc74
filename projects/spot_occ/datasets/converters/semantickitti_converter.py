"""Per-split SemanticKITTI info pkls (the frames found on disk, with their calibration)."""
import os
import os.path as osp
from typing import Dict, Sequence

import mmengine

from ..class_names import KITTI_SPLITS
from ..semantickitti_occ_dataset import scan_semantickitti


def create_semantickitti_infos(root_path: str,
                               out_dir: str,
                               splits: Sequence[str] = ('train', 'val', 'test')) -> Dict[str, str]:
    """Write ``semantickitti_infos_{split}.pkl`` for each split.

    Args:
        root_path (str): the dataset root holding ``sequences/``.
        out_dir (str): where the pkls go (created).
        splits (Sequence[str]): splits to write. Defaults to all three.

    Returns:
        dict[str, str]: split -> written pkl path.
    """
    os.makedirs(out_dir, exist_ok=True)
    written = {}
    for split in splits:
        if split not in KITTI_SPLITS:
            raise ValueError(f'create_semantickitti_infos: unknown split {split!r}')
        infos = []
        for sequence in mmengine.track_iter_progress(list(KITTI_SPLITS[split])):
            infos.extend(scan_semantickitti(root_path, [sequence], split != 'test'))
        path = osp.join(out_dir, f'semantickitti_infos_{split}.pkl')
        mmengine.dump(
            dict(data_list=infos, metainfo=dict(dataset='semantickitti', split=split)), path)
        print(f'{split}: {len(infos)} frames -> {path}')
        written[split] = path
    return written
