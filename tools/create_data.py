"""Build the info pkls of the occupancy datasets.

Usage::

    python tools/create_data.py nuscenes-occ --root-path data/nuscenes \
        --occ-path data/nuScenes-Occupancy --out-dir data/nuscenes [--version v1.0-trainval] \
        [--split-file splits.json | --from-openoccupancy nuscenes_occ_infos_train.pkl]
    python tools/create_data.py semantickitti --root-path data/semantickitti \
        --out-dir data/semantickitti [--splits train val test]
    python tools/create_data.py occ3d --root-path data/nuscenes --occ-path data/gts \
        --out-dir data/nuscenes [--version v1.0-trainval] [--split-file splits.json]
"""
import argparse
import os.path as osp
import sys

REPO_ROOT = osp.dirname(osp.dirname(osp.abspath(__file__)))
if REPO_ROOT not in sys.path:  # `python tools/x.py` puts tools/, not the repo root, on the path
    sys.path.insert(0, REPO_ROOT)

from projects.spot_occ.datasets.converters import (  # noqa: E402  isort: skip
    convert_openoccupancy_infos, create_nuscenes_occ_infos, create_occ3d_infos,
    create_semantickitti_infos)


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    commands = parser.add_subparsers(dest='dataset', required=True)
    nus = commands.add_parser('nuscenes-occ', help='nuScenes + nuScenes-Occupancy')
    nus.add_argument('--root-path', default='data/nuscenes')
    nus.add_argument('--occ-path', default='data/nuScenes-Occupancy')
    nus.add_argument('--out-dir', required=True)
    nus.add_argument('--version', default='v1.0-trainval')
    source = nus.add_mutually_exclusive_group()
    source.add_argument('--split-file', help='json {split: [scene names]} for the json mode')
    source.add_argument(
        '--from-openoccupancy',
        metavar='PKL',
        help='convert an OpenOccupancy info pkl instead of reading json tables')
    occ3d = commands.add_parser('occ3d', help='nuScenes + Occ3D-nuScenes (gts/ folder)')
    occ3d.add_argument('--root-path', default='data/nuscenes')
    occ3d.add_argument('--occ-path', default='data/gts', help='the Occ3D gts/ folder')
    occ3d.add_argument('--out-dir', required=True)
    occ3d.add_argument('--version', default='v1.0-trainval')
    occ3d.add_argument('--split-file', help='json {split: [scene names]}')
    kitti = commands.add_parser('semantickitti', help='SemanticKITTI SSC')
    kitti.add_argument('--root-path', default='data/semantickitti')
    kitti.add_argument('--out-dir', required=True)
    kitti.add_argument('--splits', nargs='+', default=['train', 'val', 'test'])
    return parser.parse_args(argv)


def main(argv=None) -> None:
    args = parse_args(argv)
    if args.dataset == 'semantickitti':
        create_semantickitti_infos(args.root_path, args.out_dir, args.splits)
    elif args.dataset == 'occ3d':
        create_occ3d_infos(args.root_path, args.occ_path, args.out_dir, args.version,
                           args.split_file)
    elif args.from_openoccupancy:
        convert_openoccupancy_infos(args.from_openoccupancy, args.occ_path, args.out_dir)
    else:
        create_nuscenes_occ_infos(args.root_path, args.occ_path, args.out_dir, args.version,
                                  args.split_file)


if __name__ == '__main__':
    main()
