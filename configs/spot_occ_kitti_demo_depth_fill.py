# The SemanticKITTI-layout demo with depth targets where the LiDAR has none, ray-cast through the
# GT grid (FillDepthFromOccupancy, projects/spot_occ/datasets/transforms; a departure from the
# paper's LiDAR-only depth loss). The KITTI LiDAR's top beam is +2 degrees: 38.6% of the demo's
# feature patches have no LiDAR depth, and those unsupervised pixels made most of the demo's false
# positives (README, Demo). Of them 41.0% meet an occupied voxel (the depth of the first one),
# 52.5% only empty ones (the last bin's centre, beyond the grid: splat nothing), 6.5% an unknown
# one first (no target); 20 of the training frames, augmented. Measured (README, Demo): the depth
# net learns the filled targets, the SC IoU does not rise.
#   DATASET=kitti DEMO_CONFIG=configs/spot_occ_kitti_demo_depth_fill.py bash tools/demo.sh
_base_ = ['./spot_occ_kitti_demo.py']

train_pipeline = [dict(step) for step in _base_.train_pipeline]
train_pipeline.insert([step['type'] for step in train_pipeline].index('LoadDepthFromPoints') + 1,
                      dict(
                          type='FillDepthFromOccupancy',
                          point_cloud_range=_base_.point_cloud_range,
                          downsample=_base_.image_downsample,
                          min_depth=_base_.depth_range[0],
                          max_depth=_base_.depth_range[1],
                          free_depth=_base_.depth_range[1] - 0.5))
train_dataloader = dict(dataset=dict(pipeline=train_pipeline))
