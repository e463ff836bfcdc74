# SemanticKITTI schedule (docs/design.md sec 5): the 24-epoch AdamW schedule run for 30 epochs with
# steps at 20 and 25.
_base_ = ['./adamw_24e.py']

max_epochs = 30
lr_steps = [20, 25]

param_scheduler = [
    dict(
        type='MultiStepLR', by_epoch=True, begin=0, end=max_epochs, milestones=lr_steps, gamma=0.1)
]
train_cfg = dict(type='EpochBasedTrainLoop', max_epochs=max_epochs, val_interval=max_epochs)
