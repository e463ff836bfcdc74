"""Shared base of the occupancy datasets: info-file loading and optional bad-sample skipping."""
from typing import Dict, List, Tuple

import mmengine
from mmengine.dataset import BaseDataset
from mmengine.logging import MMLogger


def load_info_file(path: str) -> Tuple[List[Dict], Dict]:
    """Read an info pkl: a list of infos, or a dict with ``infos`` or ``data_list``.

    A dict's ``metainfo`` (mmdet3d 1.x) or ``metadata`` (mmdet3d 0.x) is returned with it.

    Args:
        path (str): the pkl file.

    Returns:
        tuple[list[dict], dict]: the per-sample infos and the file's metainfo (may be empty).
    """
    content = mmengine.load(path, file_format='pkl')
    if isinstance(content, list):
        return content, {}
    if not isinstance(content, dict):
        raise ValueError(f'{path}: expected a list or a dict of infos, got {type(content)}')
    list_keys = [key for key in ('infos', 'data_list') if key in content]
    if len(list_keys) != 1:
        raise ValueError(f'{path}: expected exactly one of the keys "infos" / "data_list", '
                         f'found keys {sorted(content)}')
    metainfo = content.get('metainfo', content.get('metadata', {}))
    return list(content[list_keys[0]]), dict(metainfo)


class BaseOccDataset(BaseDataset):
    """``BaseDataset`` with ``skip_bad_samples``.

    Args:
        skip_bad_samples (bool): when True, a sample whose files fail to load (``OSError`` or
            ``ValueError``) is replaced by the next index, and a warning with the running count
            of skipped samples (per worker process) is logged. When False the error
            propagates. Defaults to False.
        **kwargs: the arguments of :class:`mmengine.dataset.BaseDataset`.
    """

    def __init__(self, *, skip_bad_samples: bool = False, **kwargs) -> None:
        self.skip_bad_samples = skip_bad_samples
        self.num_skipped = 0
        super().__init__(**kwargs)

    def load_data_list(self) -> List[dict]:
        """Parse every info of ``self.ann_file`` with :meth:`parse_data_info`."""
        infos, file_metainfo = load_info_file(self.ann_file)
        for key, value in file_metainfo.items():
            self._metainfo.setdefault(key, value)
        return [self.parse_data_info(info) for info in infos]

    def __getitem__(self, idx: int) -> dict:
        if not self.skip_bad_samples:
            return super().__getitem__(idx)
        for offset in range(len(self)):
            current = (idx + offset) % len(self)
            try:
                return super().__getitem__(current)
            except (OSError, ValueError) as err:
                self.num_skipped += 1
                MMLogger.get_current_instance().warning(
                    f'{type(self).__name__}: skipped sample {current} ({err}); '
                    f'{self.num_skipped} samples skipped so far')
        raise RuntimeError(f'{type(self).__name__}: every one of the {len(self)} samples '
                           f'failed to load')
