# The CPU demos' schedule and runtime: the paper's AdamW at a 10x learning rate for batch 2,
# iteration based, step x0.1 at 80%, seeded, gloo, one checkpoint at the end.
_base_ = ['./adamw_24e.py', '../default_runtime.py']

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
randomness = dict(seed=0)  # as default_runtime.py: two runs at the default threads are identical
env_cfg = dict(dist_cfg=dict(backend='gloo'))
