# The SemanticKITTI-layout demo trained twice as long: 2400 iterations of batch 2, the step x0.1
# at 1920 (80%), a checkpoint every 600 (about 62 min on 2 CPU cores in float32). The demo
# underfits (its training frames score as its held-out ones, README, Demo): this measures what
# training length buys.
#   python tools/train.py configs/spot_occ_kitti_demo_long.py --work-dir work_dirs/demo_kitti_long
_base_ = ['./spot_occ_kitti_demo.py']

max_iters = 2400
step = _base_.param_scheduler[0]  # the demo's step x0.1 at 80%, stretched to the new length
param_scheduler = [dict(step, end=max_iters, milestones=[int(0.8 * max_iters)])]
train_cfg = dict(max_iters=max_iters, val_interval=max_iters)
default_hooks = dict(checkpoint=dict(interval=600, max_keep_ckpts=4))
