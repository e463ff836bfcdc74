"""The no-cameras control: every camera image replaced by one flat grey value.

A model scored on such inputs can only use what it learnt about the scene layout in general
(the prior), not what its cameras see; ``tools/test.py --no-cameras`` inserts this step right
after :class:`LoadMultiViewImages`.

Glossary: N cameras, (H0, W0) image size.
"""
from typing import Dict

import numpy as np
from mmcv.transforms import BaseTransform
from mmdet3d.registry import TRANSFORMS


@TRANSFORMS.register_module()
class FlatImages(BaseTransform):
    """Replace each image of ``results['img']`` by a flat one of the same shape and dtype.

    ``img`` is a list of N (H0, W0, 3) uint8 arrays (as :class:`LoadMultiViewImages` writes
    it) or one (N, H0, W0, 3) array; the output has the same type. Adds ``flat_images``: the
    ``img_paths`` of the replaced images, or their indices when the sample has no paths, so
    a log or a test can tell which inputs were blanked.

    Args:
        value (int): the grey value of every pixel and channel. Defaults to 128 (about the
            ImageNet mean the data preprocessor subtracts).
    """

    def __init__(self, *, value: int = 128) -> None:
        if not 0 <= value <= 255:
            raise ValueError(f'FlatImages: value must be in [0, 255] (uint8), got {value}')
        self.value = value

    def transform(self, results: Dict) -> Dict:
        if 'img' not in results:
            raise KeyError(f'FlatImages: sample {results.get("sample_idx")} has no "img"; put '
                           'this step after LoadMultiViewImages')
        images = results['img']
        flat = [np.full_like(image, self.value) for image in images]  # N x (H0, W0, 3)
        results['img'] = np.stack(flat) if isinstance(images, np.ndarray) else flat
        results['flat_images'] = list(results.get('img_paths', range(len(flat))))
        return results

    def __repr__(self) -> str:
        return f'{self.__class__.__name__}(value={self.value})'
