"""Evaluate a checkpoint (the interface of mmdet3d 1.4's tools/test.py).

    python tools/test.py CONFIG CHECKPOINT [--work-dir DIR] [--cfg-options k=v]
    tools/dist_test.sh CONFIG CHECKPOINT NUM_PROCESSES [...]

The metric (OccupancyMetric) prints SC IoU / precision / recall, SSC mIoU and the per-class
table; `--out FILE` also dumps the metrics as JSON.
"""
import argparse
import os.path as osp

from _launch import add_common_args, prepare_config


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description='Test (and eval) a SPOT-Occ model')
    parser.add_argument('config', help='test config file path')
    parser.add_argument('checkpoint', help='checkpoint file')
    parser.add_argument('--out', help='write the metrics to this JSON file')
    add_common_args(parser)
    return parser.parse_args(argv)


def main(argv=None):
    args = parse_args(argv)
    from mmengine.dist import is_main_process
    from mmengine.runner import Runner

    if not osp.isfile(args.checkpoint):
        raise SystemExit(f'checkpoint not found: {args.checkpoint}')
    cfg = prepare_config(args)
    cfg.load_from = args.checkpoint
    runner = Runner.from_cfg(cfg)
    metrics = runner.test()
    if args.out and is_main_process():
        from projects.spot_occ.datasets.io import write_json
        write_json(args.out, {k: float(v) for k, v in metrics.items()})
    return metrics


if __name__ == '__main__':
    main()
