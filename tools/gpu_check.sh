#!/usr/bin/env bash
# The prepared GPU check (one CUDA GPU; the step limits add up to 7 min 20 s):
#   1. the CUDA variants of the tests (pytest -m cuda; on a CPU-only machine they are reported
#      as skipped, "no CUDA device on this machine", and the script stops there);
#   2. tools/benchmark.py head --device cuda --scopes decoder predict, nuScenes and KITTI sizes,
#      spot vs masked;
#   3. tools/benchmark.py model --device cuda for configs/spot_occ_nusc.py at batch 1 (random
#      weights and inputs: the per-stage latency of the paper model).
# Everything lands in work_dirs/gpu_check/ (logs, JSON per step, summary.json). Each step has a
# time limit so that a hang cannot eat the GPU budget; GPU_CHECK_QUICK=1 runs one repeat only.
set -uo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-.venv/bin/python}
OUT=${GPU_CHECK_OUT:-work_dirs/gpu_check}
REPEATS=${GPU_CHECK_QUICK:+1}
REPEATS=${REPEATS:-3}
mkdir -p "$OUT"
START=$(date +%s)

step() {  # step NAME LIMIT_S COMMAND...: run with a time limit, log, record the exit status
    local name=$1 limit=$2
    shift 2
    echo "== $name (limit ${limit}s)"
    local t0=$(date +%s)
    timeout "$limit" "$@" >"$OUT/$name.log" 2>&1
    local rc=$?
    echo "{\"rc\": $rc, \"seconds\": $(($(date +%s) - t0))}" >"$OUT/$name.status.json"
    tail -n 25 "$OUT/$name.log"
    return $rc
}

"$PY" -c "import torch; print(torch.__version__, 'CUDA', torch.version.cuda, \
torch.cuda.get_device_name(0) if torch.cuda.is_available() else 'no CUDA device')" \
    | tee "$OUT/device.txt"

step tests_cuda 120 "$PY" -m pytest -m cuda -q -rs tests
if ! "$PY" -c "import torch, sys; sys.exit(0 if torch.cuda.is_available() else 1)"; then
    echo "tools/gpu_check.sh: no CUDA device on this machine; the CUDA tests were skipped and" \
        "the GPU benchmarks not run"
    exit 0
fi
step head_nus 100 "$PY" tools/benchmark.py head --dataset nus --device cuda \
    --variants spot masked --scopes decoder predict --repeats "$REPEATS" --json "$OUT/head_nus.json"
step head_kitti 100 "$PY" tools/benchmark.py head --dataset kitti --device cuda \
    --variants spot masked --scopes decoder predict --repeats "$REPEATS" \
    --json "$OUT/head_kitti.json"
step model_nus 120 "$PY" tools/benchmark.py model configs/spot_occ_nusc.py --device cuda \
    --random-inputs --samples "$REPEATS" --warmup 1 --json "$OUT/model_nus.json"

"$PY" - "$OUT" "$START" <<'EOF'
import glob, json, os, sys, time
out, start = sys.argv[1], int(sys.argv[2])
summary = dict(device=open(os.path.join(out, 'device.txt')).read().strip(),
               wall_s=int(time.time()) - start)
for path in sorted(glob.glob(os.path.join(out, '*.json'))):
    name = os.path.basename(path)[:-len('.json')]
    if name != 'summary':
        with open(path) as f:
            summary[name] = json.load(f)
with open(os.path.join(out, 'summary.json'), 'w') as f:
    json.dump(summary, f, indent=2)
print(f'tools/gpu_check.sh: {out}/summary.json ({summary["wall_s"]} s)')
EOF
