# AdamW with step decay x0.1 (docs/design.md sec 5): nuScenes, 24 epochs, steps at 20 and 23.
# lr 2e-4 is the paper's value (the released configs use 1e-4). Batch: 8 GPUs x 1 sample.
lr = 2e-4
max_epochs = 24
lr_steps = [20, 23]

optim_wrapper = dict(
    type='OptimWrapper',
    optimizer=dict(type='AdamW', lr=lr, weight_decay=0.01),
    # error_if_nonfinite: a NaN/inf gradient norm stops the step before it is applied
    # (SPOTOcc.non_finite; tools/train.py --amp turns it off, the loss scaler handles overflow)
    clip_grad=dict(max_norm=35, norm_type=2, error_if_nonfinite=True),
    # no weight decay on norms and on the head's query / level / DN label embeddings
    paramwise_cfg=dict(
        norm_decay_mult=0.0,
        custom_keys={
            'query_feat': dict(decay_mult=0.0),
            'query_embed': dict(decay_mult=0.0),
            'level_embed': dict(decay_mult=0.0),
            'label_embed': dict(decay_mult=0.0),
        }))

param_scheduler = [
    dict(
        type='MultiStepLR', by_epoch=True, begin=0, end=max_epochs, milestones=lr_steps, gamma=0.1)
]

train_cfg = dict(type='EpochBasedTrainLoop', max_epochs=max_epochs, val_interval=max_epochs)
val_cfg = dict(type='ValLoop')
test_cfg = dict(type='TestLoop')
auto_scale_lr = dict(enable=False, base_batch_size=8)
