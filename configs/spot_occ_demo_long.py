# The nuScenes-layout demo trained longer: 1500 iterations of batch 2, the step x0.1 at 1200,
# a checkpoint every 300 (about 40 min on 2 CPU cores in float32, 27 min with --amp's bf16).
# Where the thin building walls (manmade) appear: README, Demo, "What limits the demo".
#   python tools/train.py configs/spot_occ_demo_long.py --work-dir work_dirs/demo_long
_base_ = ['./spot_occ_demo.py']

max_iters = 1500
step = _base_.param_scheduler[0]  # the demo's step x0.1 at 80%, stretched to the new length
param_scheduler = [dict(step, end=max_iters, milestones=[int(0.8 * max_iters)])]
train_cfg = dict(max_iters=max_iters, val_interval=max_iters)
default_hooks = dict(checkpoint=dict(interval=300, max_keep_ckpts=5))
