"""RNG states in every checkpoint, restored on resume, so that a resumed run logs the same
losses as the uninterrupted one.

Which state is restored when (the data side draws from numpy / ``random`` only, the model side
from torch only; ``tests/test_reproducibility.py`` checks the whole):

* iteration-based loops: mmengine replays the sampler and the data pipeline on resume
  (``IterBasedTrainLoop`` fetches the batches it already trained on), which brings the numpy and
  python states, in the main process and in every data worker, to where they were; the torch
  states (CPU and every CUDA device) are restored before the first resumed iteration, after the
  replay.
* epoch-based loops: everything is restored before the first resumed epoch (samplers reseed
  from the epoch, and non-persistent workers restart from their seeds each epoch, so a resume at
  an epoch boundary is exact; with ``persistent_workers=True`` the workers' augmentation streams
  restart and only the order of samples repeats).
"""
import random
from typing import Optional

import numpy as np
import torch
from mmengine.hooks import Hook
from mmengine.logging import print_log
from mmengine.registry import HOOKS
from mmengine.runner import IterBasedTrainLoop

KEY = 'rng_states'


def capture_rng_states() -> dict:
    """The python, numpy, torch CPU and torch CUDA (all devices) generator states."""
    states = dict(
        python=random.getstate(), numpy=np.random.get_state(), torch=torch.get_rng_state())
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        states['cuda'] = torch.cuda.get_rng_state_all()
    return states


def restore_rng_states(states: dict, data_side: bool = True) -> None:
    """Set the generators to ``states``; ``data_side=False`` leaves python and numpy alone."""
    torch.set_rng_state(states['torch'].cpu())  # resume may map the checkpoint to a GPU
    if 'cuda' in states and torch.cuda.is_available():
        torch.cuda.set_rng_state_all([state.cpu() for state in states['cuda']])
    if data_side:
        random.setstate(states['python'])
        np.random.set_state(states['numpy'])


@HOOKS.register_module()
class RNGStateHook(Hook):
    """Saves the RNG states with every checkpoint and restores them on resume (see above)."""

    priority = 'VERY_HIGH'

    def __init__(self) -> None:
        self._pending: Optional[dict] = None

    def before_save_checkpoint(self, runner, checkpoint: dict) -> None:
        checkpoint[KEY] = capture_rng_states()

    def after_load_checkpoint(self, runner, checkpoint: dict) -> None:
        if not getattr(runner, '_resume', False):  # load_from: weights only, a new run
            return
        self._pending = checkpoint.get(KEY)
        if self._pending is None:
            print_log(
                'RNGStateHook: the checkpoint has no RNG states (written without this hook); '
                'the resumed run will not repeat the uninterrupted one exactly',
                logger='current',
                level=30)

    def before_train_epoch(self, runner) -> None:
        if self._pending is not None and not isinstance(runner.train_loop, IterBasedTrainLoop):
            restore_rng_states(self._pending)
            self._pending = None

    def before_train_iter(self, runner, batch_idx: int, data_batch=None) -> None:
        if self._pending is not None:  # iteration-based: after mmengine's data replay
            restore_rng_states(self._pending, data_side=False)
            self._pending = None
