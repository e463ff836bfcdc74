"""What tools/train.py and tools/test.py share: repo-root import path, argument helpers and the
per-machine adjustments of the distributed backend (explicit and logged, never silent)."""
import argparse
import os
import os.path as osp
import sys

from mmengine.config import DictAction

REPO_ROOT = osp.dirname(osp.dirname(osp.abspath(__file__)))
if REPO_ROOT not in sys.path:
    # `python tools/train.py` puts tools/ on sys.path, not the repo root that holds projects/.
    sys.path.insert(0, REPO_ROOT)


def add_common_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--work-dir', help='the directory to save logs and checkpoints')
    parser.add_argument(
        '--cfg-options',
        nargs='+',
        action=DictAction,
        help='override settings in the config, key=value pairs (xxx=yyy); lists as '
        'key="[a,b]" or key=a,b; nested keys with dots')
    parser.add_argument(
        '--launcher',
        choices=['none', 'pytorch', 'slurm', 'mpi'],
        default='none',
        help='job launcher')
    # torchrun sets LOCAL_RANK in the environment; the deprecated launcher passes --local-rank.
    parser.add_argument('--local_rank', '--local-rank', type=int, default=0)


def prepare_config(args):
    """Load the config, apply CLI overrides and this machine's distributed backend."""
    from mmengine.config import Config
    from mmengine.logging import print_log

    import projects.spot_occ  # noqa: F401  (compat fixes; the config imports it again)
    from projects.spot_occ.compat import default_dist_backend

    if 'LOCAL_RANK' not in os.environ:
        os.environ['LOCAL_RANK'] = str(args.local_rank)
    cfg = Config.fromfile(args.config)
    cfg.launcher = args.launcher
    if args.cfg_options is not None:
        cfg.merge_from_dict(args.cfg_options)
    if args.work_dir is not None:
        cfg.work_dir = args.work_dir
    elif cfg.get('work_dir', None) is None:
        cfg.work_dir = osp.join('./work_dirs', osp.splitext(osp.basename(args.config))[0])

    if args.launcher != 'none':
        env_cfg = cfg.setdefault('env_cfg', {})
        dist_cfg = env_cfg.setdefault('dist_cfg', {})
        wanted = dist_cfg.get('backend', 'nccl')
        backend = default_dist_backend()
        if wanted == 'nccl' and backend != 'nccl':
            print_log(
                f'No CUDA device: distributed backend {wanted} -> {backend}.', logger='current')
            dist_cfg['backend'] = backend
        if backend == 'gloo' and cfg.get('sync_bn', None):
            print_log(
                f'sync_bn={cfg.sync_bn} needs CUDA: training with plain BatchNorm.',
                logger='current')
            cfg.sync_bn = None
    return cfg
