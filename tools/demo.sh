#!/usr/bin/env bash
# make demo: synthetic world -> train the tiny CPU config -> tools/test.py on held-out scenes ->
# trivial baselines -> pictures. Everything lands under work_dirs/demo/.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-.venv/bin/python}
CONFIG=configs/spot_occ_demo.py
WORK=work_dirs/demo
DATA=data/demo
START=$(date +%s)
mkdir -p "$WORK"

echo "== 1/5 synthetic driving world -> $DATA (nuScenes-Occupancy and SemanticKITTI layouts)"
"$PY" tools/make_demo_data.py --out "$DATA" ${DEMO_DATA_ARGS:---num-train 40 --num-val 4}

echo "== 2/5 training $CONFIG on CPU"
"$PY" tools/train.py "$CONFIG" --work-dir "$WORK" ${DEMO_TRAIN_ARGS:-}
CKPT=$(cat "$WORK/last_checkpoint")

echo "== 3/5 tools/test.py on the held-out scenes ($CKPT)"
"$PY" tools/test.py "$CONFIG" "$CKPT" --work-dir "$WORK" --out "$WORK/metrics.json"

echo "== 4/5 trivial baselines on the same scenes"
"$PY" tools/trivial_baselines.py "$CONFIG" --out "$WORK/baselines.json"

echo "== 5/5 pictures -> $WORK/vis"
"$PY" tools/visualize.py "$CONFIG" --checkpoint "$CKPT" --out-dir "$WORK/vis" --num-samples 2

"$PY" - "$WORK" "$START" <<'PYEOF'
import json, sys, time
work, start = sys.argv[1], float(sys.argv[2])
model = json.load(open(f'{work}/metrics.json'))
base = json.load(open(f'{work}/baselines.json'))
print('\n== demo summary (held-out synthetic scenes)')
print(f"{'predictor':12s} {'SC IoU':>8s} {'SSC mIoU':>9s}")
print(f"{'SPOT-Occ':12s} {model['SC_IoU']:8.2f} {model['SSC_mIoU']:9.2f}")
for name, scores in base.items():
    print(f"{name:12s} {scores['SC_IoU']:8.2f} {scores['SSC_mIoU']:9.2f}")
print(f'wall time {time.time() - start:.0f} s')
PYEOF
