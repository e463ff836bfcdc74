"""Compatibility fixes for running the OpenMMLab 2.x stack on modern torch and on CPU-only
machines. Every fix lives here, is applied once by :func:`apply_all` (called when
``projects.spot_occ`` is imported) and has a test in ``tests/test_compat.py`` that fails
without it.

1. spconv 2.3.8 asks ``torch.cuda.current_stream()`` for a stream handle in its backward
   (and in a few forward helpers) even for CPU tensors, which raises on a CPU-only torch.
   The CPU kernels ignore the stream, so the guarded version returns the null stream 0.
2. mmengine 0.10.7 loads local checkpoints with ``torch.load`` defaults; since torch 2.6 those
   mean ``weights_only=True``, which rejects the numpy arrays and message-hub objects that
   mmengine itself writes into every checkpoint. ``tools/test.py`` and ``--resume`` then fail.
   Local checkpoints are loaded with ``weights_only=False`` (trusted files only, as before
   torch 2.6).
3. mmengine's ``init_dist`` calls ``torch.cuda.set_device`` unconditionally, and its Runner
   wraps the model in DDP with ``device_ids=[LOCAL_RANK]``, both of which fail for CPU
   processes. On a machine without CUDA the device calls are skipped; the backend itself is
   chosen explicitly by ``tools/train.py`` / ``tools/test.py`` (gloo when there is no GPU).
"""
import functools
import os.path as osp

import torch

_APPLIED = False
SPCONV_RACY_CPU_OPS = ('indice_conv', 'indice_conv_backward')


def _cuda_usable() -> bool:
    return torch.cuda.is_available()


def guarded_current_stream() -> int:
    """spconv's ``get_current_stream`` that also works on CPU-only torch."""
    if _cuda_usable():
        return torch.cuda.current_stream().cuda_stream
    return 0


def patch_spconv() -> bool:
    """Replace spconv's ``get_current_stream`` in every module that imported it, and run its
    CPU ``indice_conv_backward`` on one thread (:func:`single_threaded_on_cpu`).

    Returns:
        bool: False when spconv is not installed (nothing to patch).
    """
    try:
        import spconv.pytorch  # noqa: F401
    except ImportError:
        return False
    import sys

    from spconv.pytorch import ops
    for name, module in list(sys.modules.items()):
        if name.startswith('spconv.pytorch') and hasattr(module, 'get_current_stream'):
            module.get_current_stream = guarded_current_stream
    for name in SPCONV_RACY_CPU_OPS:
        if not getattr(getattr(ops, name), 'spot_occ_single_threaded', False):
            setattr(ops, name, single_threaded_on_cpu(getattr(ops, name)))
    return True


def single_threaded_on_cpu(function):
    """``function(features, ...)`` run with one intra-op thread when ``features`` is on CPU.

    spconv 2.3.8's CPU ``indice_conv`` and ``indice_conv_backward`` scatter-add the output
    (forward) and the input gradient (backward) from several threads without synchronisation:
    with more than one thread a few rows come out wrong, differently from run to run; with one
    they are exact (tests/test_compat.py).
    """
    import functools

    @functools.wraps(function)
    def wrapper(features, *args, **kwargs):
        threads = torch.get_num_threads()
        if features.is_cuda or threads == 1:
            return function(features, *args, **kwargs)
        torch.set_num_threads(1)
        try:
            return function(features, *args, **kwargs)
        finally:
            torch.set_num_threads(threads)

    wrapper.spot_occ_single_threaded = True
    return wrapper


def load_local_checkpoint(filename: str, map_location=None):
    """mmengine's local checkpoint loader with ``weights_only=False`` (see fix 2)."""
    filename = osp.expanduser(filename)
    if not osp.isfile(filename):
        raise FileNotFoundError(f'{filename} can not be found.')
    return torch.load(filename, map_location=map_location, weights_only=False)


def patch_checkpoint_loading() -> None:
    from mmengine.runner.checkpoint import CheckpointLoader
    CheckpointLoader.register_scheme(prefixes='', force=True)(load_local_checkpoint)


def patch_distributed() -> None:
    """Skip the CUDA device calls of mmengine's distributed set-up when there is no GPU."""
    import mmengine.dist.utils as dist_utils
    from mmengine.model.wrappers import MMDistributedDataParallel

    original_init_dist = dist_utils._init_dist_pytorch

    @functools.wraps(original_init_dist)
    def init_dist_pytorch(backend, init_backend='torch', **kwargs):
        if _cuda_usable():
            return original_init_dist(backend, init_backend=init_backend, **kwargs)
        if backend == 'nccl':
            raise RuntimeError('The nccl backend needs CUDA, which this machine lacks; '
                               "use dist_cfg=dict(backend='gloo') (tools/train.py does this "
                               'on CPU machines).')
        torch.distributed.init_process_group(backend=backend, **kwargs)

    dist_utils._init_dist_pytorch = init_dist_pytorch

    original_ddp_init = MMDistributedDataParallel.__init__

    @functools.wraps(original_ddp_init)
    def ddp_init(self, module, detect_anomalous_params=False, **kwargs):
        on_cpu = all(not p.is_cuda for p in module.parameters())
        if on_cpu:
            # DDP rejects device_ids for CPU modules; they carry no information there.
            kwargs.pop('device_ids', None)
            kwargs.pop('output_device', None)
        original_ddp_init(self, module, detect_anomalous_params=detect_anomalous_params, **kwargs)

    MMDistributedDataParallel.__init__ = ddp_init


def default_dist_backend() -> str:
    """The torch.distributed backend for this machine: nccl with CUDA, gloo without."""
    return 'nccl' if _cuda_usable() else 'gloo'


def apply_all() -> None:
    """Apply every fix once (idempotent)."""
    global _APPLIED
    if _APPLIED:
        return
    patch_spconv()
    patch_checkpoint_loading()
    patch_distributed()
    _APPLIED = True
