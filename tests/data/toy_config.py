# Exercises tools/train.py, tools/test.py, --resume and tools/dist_train.sh in seconds.
default_scope = 'mmdet3d'
custom_imports = dict(
    imports=['projects.spot_occ', 'tests.tools.toy_components'], allow_failed_imports=False)

model = dict(type='ToyLinearModel', in_features=4)
_loader = dict(
    batch_size=2,
    num_workers=0,
    sampler=dict(type='DefaultSampler', shuffle=True),
    dataset=dict(type='ToyLinearDataset', num_samples=16))
train_dataloader = _loader
val_dataloader = dict(_loader, sampler=dict(type='DefaultSampler', shuffle=False))
test_dataloader = val_dataloader
val_evaluator = dict(type='ToyMSEMetric')
test_evaluator = val_evaluator

train_cfg = dict(type='IterBasedTrainLoop', max_iters=4, val_interval=4)
val_cfg = dict(type='ValLoop')
test_cfg = dict(type='TestLoop')
optim_wrapper = dict(optimizer=dict(type='SGD', lr=0.01))
default_hooks = dict(
    logger=dict(type='LoggerHook', interval=1),
    checkpoint=dict(type='CheckpointHook', interval=2, by_epoch=False))
log_processor = dict(by_epoch=False)
env_cfg = dict(dist_cfg=dict(backend='nccl'))
randomness = dict(seed=0)
