# A diagnostic, not a model: the SemanticKITTI-layout demo trained with the GT depth in place of
# its depth net's (OracleDepthTrainingHook, projects/spot_occ/engine/gt_depth.py) at every feature
# pixel with a depth target, LiDAR or ray-cast through the GT grid (the depth-fill config). What
# the rest of the model makes of exact depth when it also trains on it: the upper bound of what a
# better depth net buys at this demo size. Score it with the GT depth as well:
#   python tools/train.py configs/spot_occ_kitti_demo_oracle_depth.py --work-dir W
#   python tools/visibility_metrics.py configs/spot_occ_kitti_demo_oracle_depth.py \
#       W/iter_1200.pth --layout kitti --oracle-depth
_base_ = ['./spot_occ_kitti_demo_depth_fill.py']

custom_hooks = _base_.custom_hooks + [dict(type='OracleDepthTrainingHook')]
