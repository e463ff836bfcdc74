"""Report, at the end of every epoch, the files that ``skip_bad_samples`` skipped."""
from typing import Dict, Iterator, Optional

from mmdet3d.registry import HOOKS
from mmengine.hooks import Hook

from ..datasets.base_occ_dataset import BaseOccDataset, read_skip_log


def occ_datasets(dataset) -> Iterator[BaseOccDataset]:
    """The :class:`BaseOccDataset` s inside ``dataset`` (itself, or inside dataset wrappers)."""
    if isinstance(dataset, BaseOccDataset):
        yield dataset
    for inner in getattr(dataset, 'datasets', ()):  # ConcatDataset
        yield from occ_datasets(inner)
    if hasattr(dataset, 'dataset'):  # RepeatDataset, ClassBalancedDataset
        yield from occ_datasets(dataset.dataset)


@HOOKS.register_module()
class SkippedSamplesHook(Hook):
    """Log, after each train / val / test epoch, every file skipped so far, with its reason.

    Reads the skip log of each dataset with ``skip_bad_samples=True`` (see
    :class:`BaseOccDataset`), which collects the skips of every data loader worker. The
    iteration-based loop runs one "epoch", so its train report comes at the end of training;
    each skip is also logged as a WARNING when it happens. Add it with
    ``custom_hooks = [dict(type='SkippedSamplesHook')]``.
    """

    priority = 'VERY_LOW'

    def _report(self, runner, mode: str) -> None:
        loop = getattr(runner, f'{mode}_loop')
        for dataset in occ_datasets(loop.dataloader.dataset):
            if not dataset.skip_bad_samples:
                continue
            skipped = read_skip_log(dataset.skip_log_path)
            if skipped:  # each reason names its file
                reasons = ''.join(f'\n  {reason}' for reason in skipped.values())
                runner.logger.warning(f'{mode}: {type(dataset).__name__} has skipped '
                                      f'{len(skipped)} file(s) so far (skip_bad_samples=True):'
                                      f'{reasons}')

    def after_train_epoch(self, runner) -> None:
        self._report(runner, 'train')

    def after_val_epoch(self, runner, metrics: Optional[Dict[str, float]] = None) -> None:
        self._report(runner, 'val')

    def after_test_epoch(self, runner, metrics: Optional[Dict[str, float]] = None) -> None:
        self._report(runner, 'test')
