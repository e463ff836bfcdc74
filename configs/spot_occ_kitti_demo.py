# Tiny CPU SPOT-Occ on the synthetic demo world in the SemanticKITTI layout
# (tools/make_demo_data.py --building-shell 1.0): one front camera at 128x416 over
# SemanticKITTI's 51.2 m x 51.2 m, GT 128x128x16 (0.4 m), LSS grid 64x64x8 (0.8 m) = GT / 2,
# the paper's KITTI factor. The model is the nuScenes demo's
# (configs/_base_/models/spot_occ_demo.py: ResNet-18 at quarter width in place of
# EfficientNet-B7, 48-channel pyramid and head, 3 decoder layers, 20 queries) with the KITTI
# training choices (x/y/z flips); batch 2 (the depth net's BatchNorm of camera parameters needs
# 2 images).
_base_ = [
    './_base_/datasets/kitti_occ.py', './_base_/models/spot_occ_demo.py',
    './_base_/schedules/demo_cpu.py'
]

data_root = 'data/demo/kitti/'
point_cloud_range = _base_.point_cloud_range  # 51.2 m ahead, +-25.6 m aside
input_size = (128, 416)  # (H, W): the synthetic images at full size
occ_size = [128, 128, 16]
upsample_factor = 2  # GT grid / LSS grid
lss_grid_size = [size // upsample_factor for size in occ_size]  # 64 x 64 x 8
depth_range = (1.0, 58.0)  # the grid's far corners are 57.2 m from the camera
depth_bins = (*depth_range, 1.0)  # 57 bins
# Voxel counts per class of the demo's 40 training frames and the CE weights made from them
# (docs/design.md sec 4, `tools/class_frequencies.py configs/spot_occ_kitti_demo.py`), then the
# no-object weight.
class_frequencies = [
    4913991, 10653, 667, 887, 6929, 17494, 1779, 581, 879, 128899, 17930, 67967, 3385, 51856, 4856,
    13333, 1793, 84181, 2877, 215
]
class_weight = [
    1.0000, 1.6614, 2.3694, 2.2699, 1.7423, 1.5771, 2.0588, 2.4208, 2.2729, 1.3094, 1.5731, 1.3847,
    1.8958, 1.4192, 1.8152, 1.6222, 2.0566, 1.3586, 1.9345, 2.8689, 0.1
]

model = dict(
    view_transformer=dict(
        image_size=input_size,
        depth_bins=depth_bins,
        point_cloud_range=point_cloud_range,
        grid_size=lss_grid_size),
    occ_head=dict(
        num_classes=_base_.num_classes,
        upsample_factor=upsample_factor,
        criterion=dict(
            class_frequencies=class_frequencies, loss_cls=dict(class_weight=class_weight))))

# the base pipelines at the demo's sizes
train_pipeline = _base_.train_pipeline
test_pipeline = _base_.test_pipeline
_sizes = dict(
    ImageAugmentation=dict(final_size=input_size),
    LoadOccupancyGT=dict(grid_size=occ_size),
    BEVAugmentation=dict(point_cloud_range=point_cloud_range),
    LoadDepthFromPoints=dict(min_depth=depth_range[0], max_depth=depth_range[1]))
for _step in train_pipeline + test_pipeline:
    _step.update(_sizes.get(_step['type'], {}))
del _sizes, _step
_dataset = dict(data_root=data_root)
train_dataloader = dict(
    batch_size=2,
    num_workers=0,
    persistent_workers=False,
    sampler=dict(_delete_=True, type='InfiniteSampler', shuffle=True),
    dataset=dict(_dataset, sequences=['00'], pipeline=train_pipeline))  # the demo's train frames
val_dataloader = dict(
    num_workers=0,
    persistent_workers=False,
    dataset=dict(_dataset, sequences=['08'], pipeline=test_pipeline))  # its held-out frames
test_dataloader = val_dataloader
