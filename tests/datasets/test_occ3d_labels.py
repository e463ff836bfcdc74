import numpy as np
import torch

from projects.spot_occ.datasets.class_names import (NUSCENES_OCC_CLASSES, OCC3D_CLASSES, OCC3D_FREE,
                                                    OCC3D_TRAIN_CLASSES, occ3d_to_train_ids,
                                                    train_ids_to_occ3d)


def test_occ3d_label_map_is_a_bijection_with_free_as_empty():
    occ3d = np.arange(OCC3D_FREE + 1, dtype=np.uint8)
    train = occ3d_to_train_ids(occ3d)
    assert train[OCC3D_FREE] == 0
    assert np.array_equal(np.sort(train), occ3d)
    assert np.array_equal(train_ids_to_occ3d(train), occ3d)
    for occ3d_id, name in enumerate(OCC3D_CLASSES):
        assert OCC3D_TRAIN_CLASSES[train[occ3d_id]] == ('empty' if name == 'free' else name)
    # the 16 named classes keep their nuScenes-Occupancy train ids
    assert OCC3D_TRAIN_CLASSES[:OCC3D_FREE] == NUSCENES_OCC_CLASSES


def test_occ3d_label_map_keeps_tensor_type():
    labels = torch.tensor([0, 16, 17], dtype=torch.uint8)
    out = occ3d_to_train_ids(labels)
    assert out.dtype == torch.uint8 and out.tolist() == [17, 16, 0]
