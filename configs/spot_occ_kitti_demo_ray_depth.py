# The SemanticKITTI-layout demo with a depth net that knows where each pixel looks: the unit
# direction of every feature pixel's ray (lidar frame) goes through a two-layer 1x1 MLP into the
# depth net's reduced features (`LSSViewTransformer(ray_embedding=True)`; ours, not the paper's).
# With one camera at a fixed height the ground's depth at a pixel is the same in every frame, and
# the per-pixel prior beats the demo's depth net on the ground and at 10-40 m; exact depth is the
# one change that moved the demo's SC IoU bounds (README, Demo). Everything else is the demo's.
#   DATASET=kitti DEMO_CONFIG=configs/spot_occ_kitti_demo_ray_depth.py make demo
_base_ = ['./spot_occ_kitti_demo.py']

model = dict(view_transformer=dict(ray_embedding=True))
