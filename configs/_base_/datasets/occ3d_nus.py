# Occ3D-nuScenes (docs/design.md sec 10): 6 cameras at 256x704, GT 200x200x16 at 0.4 m over
# [-40, -40, -1, 40, 40, 5.4] m of the ego frame, 18 train ids (Occ3D free -> 0 empty, the 16
# nuScenes classes keep their ids, others -> 17). Info pkls: tools/create_data.py occ3d.
# train_mask says whether training ignores the GT outside mask_camera; a model trained with it
# and one without differ by many mIoU points, so every reported number must say which.
dataset_type = 'Occ3DNuScenesDataset'
data_root = 'data/nuscenes/'
occ_root = 'data/gts'
class_names = [
    'empty', 'barrier', 'bicycle', 'bus', 'car', 'construction_vehicle', 'motorcycle', 'pedestrian',
    'traffic_cone', 'trailer', 'truck', 'driveable_surface', 'other_flat', 'sidewalk', 'terrain',
    'manmade', 'vegetation', 'others'
]
num_classes = len(class_names)  # 18, empty included
point_cloud_range = [-40.0, -40.0, -1.0, 40.0, 40.0, 5.4]
occ_size = [200, 200, 16]
voxel_size = 0.4
camera_order = [
    'CAM_FRONT', 'CAM_FRONT_RIGHT', 'CAM_FRONT_LEFT', 'CAM_BACK', 'CAM_BACK_LEFT', 'CAM_BACK_RIGHT'
]
num_cameras = len(camera_order)
input_size = (256, 704)  # (H, W) from 900x1600
num_point_features = 5  # x, y, z, intensity, ring
depth_range = (2.0, 58.0)  # the LSS depth bins
# 'camera': GT voxels outside mask_camera are 255, ignored by the loss (the usual Occ3D camera
# training); 'none': every voxel is supervised. A child config that changes it redefines
# train_pipeline (or: --cfg-options train_dataloader.dataset.pipeline.2.train_mask=none).
train_mask = 'camera'

train_pipeline = [
    dict(type='LoadMultiViewImages', num_cameras=num_cameras),
    dict(
        type='ImageAugmentation',
        final_size=input_size,
        is_train=True,
        resize_jitter=(-0.06, 0.11),
        flip_ratio=0.5,
        rotate_range=(-5.4, 5.4)),
    dict(type='LoadOcc3DOccupancy', train_mask=train_mask, grid_size=occ_size),
    # 3D (BDA) augmentation is off, as for nuScenes-Occupancy: bda_matrix stays the identity.
    dict(type='BEVAugmentation', point_cloud_range=point_cloud_range),
    dict(
        type='LoadDepthFromPoints',
        num_features=num_point_features,
        min_depth=depth_range[0],
        max_depth=depth_range[1]),
    dict(type='PackOccInputs'),
]
# The full GT and both masks: the metric applies the camera mask itself.
test_pipeline = [
    dict(type='LoadMultiViewImages', num_cameras=num_cameras),
    dict(type='ImageAugmentation', final_size=input_size, is_train=False),
    dict(type='LoadOcc3DOccupancy', train_mask='none', grid_size=occ_size),
    dict(type='PackOccInputs'),
]

_dataset = dict(type=dataset_type, data_root=data_root, occ_root=occ_root, cameras=camera_order)
train_dataloader = dict(
    batch_size=1,
    num_workers=4,
    persistent_workers=True,
    sampler=dict(type='DefaultSampler', shuffle=True),
    dataset=dict(
        _dataset, ann_file='occ_infos_temporal_train.pkl', pipeline=train_pipeline,
        test_mode=False))
val_dataloader = dict(
    batch_size=1,
    num_workers=4,
    persistent_workers=True,
    drop_last=False,
    sampler=dict(type='DefaultSampler', shuffle=False),
    dataset=dict(
        _dataset, ann_file='occ_infos_temporal_val.pkl', pipeline=test_pipeline, test_mode=True))
test_dataloader = val_dataloader

# Occ3D's scores (OccupancyMetric benchmark='occ3d'): mIoU inside mask_camera over Occ3D labels
# 0-16 (mIoU_camera_mask, the official number; also with the LiDAR mask and with none) and
# RayIoU from each sample's ray_origins. Which mask the model was trained with is the dataset's
# train_mask, logged when the dataset is built.
val_evaluator = dict(type='OccupancyMetric', benchmark='occ3d', point_cloud_range=point_cloud_range)
test_evaluator = val_evaluator
