# Tiny CPU SPOT-Occ on the synthetic demo world (tools/make_demo_data.py --range-scale 0.5,
# nuScenes layout): 6 cameras at 128x352 over +-25.6 m, GT 128x128x16 (0.4 m), LSS grid
# 64x64x8 (0.8 m, the paper's nuScenes LSS voxel) = GT / 2; ResNet-18 at quarter width,
# 48-channel pyramid and head with 3 decoder layers and 20 queries. It inherits the paper model
# and only shrinks sizes (tools/demo.sh gives the wall time).
_base_ = [
    './_base_/datasets/nus_occ.py', './_base_/models/spot_occ_r50.py',
    './_base_/schedules/adamw_24e.py', './_base_/default_runtime.py'
]

data_root = 'data/demo/nuscenes/'
occ_root = 'data/demo/nuscenes/nuScenes-Occupancy'
point_cloud_range = [-25.6, -25.6, -5.0, 25.6, 25.6, 3.0]  # the nuScenes range x 0.5 in x, y
input_size = (128, 352)  # (H, W): the synthetic images at full size (W, H multiples of 32)
occ_size = [128, 128, 16]
upsample_factor = 2  # GT grid / LSS grid
lss_grid_size = [size // upsample_factor for size in occ_size]  # 64 x 64 x 8
depth_range = (1.0, 37.0)  # the grid's corners are 36.2 m from the LiDAR
depth_bins = (*depth_range, 1.0)  # 36 bins
embed_dims = 48  # pyramid = head channels (3 x 16 sine features, 3 heads of 16)
context_channels = 32
encoder_channels = (32, 48, 64, 96)
backbone_channels = [16, 32, 64, 128]  # ResNet-18 with base_channels 16
num_points = 4096  # mask points per query (paper: 50176 at 512x512x40)
# Voxel counts per class of the demo's 40 training scenes and the CE weights of REFERENCE sec 4
# made from them, w_c = ln(n_0) / ln(n_c) (`tools/class_frequencies.py configs/spot_occ_demo.py`
# after `make demo` has written the data), then the no-object weight.
class_frequencies = [
    9292463, 1723, 1319, 48945, 25675, 16408, 2119, 1483, 446, 33886, 36471, 223364, 3176, 120653,
    430687, 166394, 75786
]
class_weight = [
    1.0, 2.1531, 2.2332, 1.4858, 1.5803, 1.6532, 2.0950, 2.1974, 2.6301, 1.5382, 1.5274, 1.3027,
    1.9898, 1.3713, 1.2368, 1.3346, 1.4280, 0.1
]

model = dict(
    img_backbone=dict(depth=18, base_channels=16, init_cfg=None),
    img_neck=dict(in_channels=backbone_channels, out_channels=[32] * 4),
    view_transformer=dict(
        in_channels=32 * 4,
        mid_channels=64,
        context_channels=context_channels,
        image_size=input_size,
        depth_bins=depth_bins,
        point_cloud_range=point_cloud_range,
        grid_size=lss_grid_size),
    sparse_encoder=dict(
        in_channels=context_channels, channels=encoder_channels, num_blocks=(1, 1, 0, 0)),
    sparse_pyramid=dict(in_channels=encoder_channels, out_channels=embed_dims, num_groups=8),
    occ_head=dict(
        embed_dims=embed_dims,
        num_queries=20,
        num_heads=3,
        num_layers=3,
        ffn_dims=4 * embed_dims,
        num_pos_feats=embed_dims // 3,
        upsample_factor=upsample_factor,
        criterion=dict(
            num_points=num_points,
            num_matching_points=num_points,
            class_frequencies=class_frequencies,
            loss_cls=dict(class_weight=class_weight))))

train_pipeline = [
    dict(type='LoadMultiViewImages', num_cameras=_base_.num_cameras),
    dict(
        type='ImageAugmentation',
        final_size=input_size,
        is_train=True,
        resize_jitter=(-0.06, 0.11),
        flip_ratio=0.5,
        rotate_range=(-5.4, 5.4)),
    dict(
        type='LoadOccupancyGT',
        dataset='nuscenes',
        grid_size=occ_size,
        num_classes=_base_.num_classes),
    dict(type='BEVAugmentation', point_cloud_range=point_cloud_range),
    dict(
        type='LoadDepthFromPoints',
        num_features=_base_.num_point_features,
        min_depth=depth_range[0],
        max_depth=depth_range[1]),
    dict(type='PackOccInputs'),
]
test_pipeline = [
    dict(type='LoadMultiViewImages', num_cameras=_base_.num_cameras),
    dict(type='ImageAugmentation', final_size=input_size, is_train=False),
    dict(
        type='LoadOccupancyGT',
        dataset='nuscenes',
        grid_size=occ_size,
        num_classes=_base_.num_classes),
    dict(type='PackOccInputs'),
]
# num_workers=0: on 2 cores a loader process would take a core from the two compute threads.
train_dataloader = dict(
    batch_size=2,
    num_workers=0,
    persistent_workers=False,
    sampler=dict(_delete_=True, type='InfiniteSampler', shuffle=True),
    dataset=dict(data_root=data_root, occ_root=occ_root, pipeline=train_pipeline))
val_dataloader = dict(
    num_workers=0,
    persistent_workers=False,
    dataset=dict(data_root=data_root, occ_root=occ_root, pipeline=test_pipeline))
test_dataloader = val_dataloader

max_iters = 600
lr = 2e-3
optim_wrapper = dict(optimizer=dict(lr=lr))
param_scheduler = [
    dict(
        type='MultiStepLR',
        by_epoch=False,
        begin=0,
        end=max_iters,
        milestones=[int(0.8 * max_iters)],
        gamma=0.1)
]
train_cfg = dict(
    _delete_=True, type='IterBasedTrainLoop', max_iters=max_iters, val_interval=max_iters)
default_hooks = dict(
    logger=dict(interval=10), checkpoint=dict(by_epoch=False, interval=max_iters, max_keep_ckpts=1))
log_processor = dict(by_epoch=False)
randomness = dict(seed=0)  # with the default threads two runs are identical (README, Demo)
env_cfg = dict(dist_cfg=dict(backend='gloo'))
