"""``CheckpointHook`` whose checkpoints are never seen half-written.

mmengine's hook deletes the oldest kept checkpoint *before* writing the new one, writes the new
one in place and then rewrites ``last_checkpoint``: a kill during the save can leave no usable
checkpoint and ``last_checkpoint`` pointing at a partial file. Here the checkpoint is written
to ``<name>.partial`` and renamed (``os.replace`` is atomic on one filesystem), then
``last_checkpoint`` is replaced the same way (``atomic_files.atomic_write``), and only then are
checkpoints beyond ``max_keep_ckpts`` deleted. Other storage backends keep mmengine's behaviour.
"""
import os
import os.path as osp

from mmengine.dist import is_main_process
from mmengine.fileio import LocalBackend
from mmengine.hooks import CheckpointHook
from mmengine.registry import HOOKS

from ..atomic_files import atomic_write


@HOOKS.register_module()
class AtomicCheckpointHook(CheckpointHook):
    """``CheckpointHook`` (same arguments) with atomic saves (module docstring)."""

    def _save_checkpoint_with_step(self, runner, step, meta):
        if not isinstance(self.file_backend, LocalBackend):
            return super()._save_checkpoint_with_step(runner, step, meta)
        name = self.filename_tmpl.format(step)
        final = self.file_backend.join_path(self.out_dir, name)
        runner.save_checkpoint(
            self.out_dir,
            name + '.partial',
            self.file_client_args,
            save_optimizer=self.save_optimizer,
            save_param_scheduler=self.save_param_scheduler,
            meta=meta,
            by_epoch=self.by_epoch,
            backend_args=self.backend_args,
            **self.args)
        if not is_main_process():
            return
        os.replace(final + '.partial', final)
        self.last_ckpt = final
        runner.message_hub.update_info('last_ckpt', final)
        atomic_write(
            osp.join(runner.work_dir, 'last_checkpoint'), lambda f: f.write(final.encode()))
        self._prune(runner, step)

    def _prune(self, runner, step) -> None:
        """Delete the oldest checkpoints beyond ``max_keep_ckpts`` (after the new one exists)."""
        if self.max_keep_ckpts <= 0 or (self.keep_ckpt_ids and self.keep_ckpt_ids[-1] == step):
            return
        # keep_ckpt_ids is a deque of maxlen max_keep_ckpts: the append drops the oldest id
        oldest = self.keep_ckpt_ids[0] if len(self.keep_ckpt_ids) == self.max_keep_ckpts else None
        self.keep_ckpt_ids.append(step)
        runner.message_hub.update_info('keep_ckpt_ids', list(self.keep_ckpt_ids))
        if oldest is not None:
            path = self.file_backend.join_path(self.out_dir, self.filename_tmpl.format(oldest))
            if self.file_backend.isfile(path):
                self.file_backend.remove(path)
