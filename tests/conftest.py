import os.path as osp
import sys

REPO_ROOT = osp.dirname(osp.dirname(osp.abspath(__file__)))
if REPO_ROOT not in sys.path:
    sys.path.insert(0, REPO_ROOT)
# Real nuScenes / KITTI files from MMDetection3D 1.4's test fixtures (see its README.md).
REAL_SAMPLES = osp.join(REPO_ROOT, 'tests', 'data', 'real_samples')
