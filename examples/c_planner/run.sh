#!/bin/sh
# Export the planner of a small point-cloud scene (N = 30 points, K = 3 waypoints) and call
# it from examples/c_planner/plan_twice.c. Needs nlpplan (for the export) and a C compiler.
# Usage: sh examples/c_planner/run.sh [BUILD_DIR]   (default: runs/c_planner)
set -e
HERE=$(cd "$(dirname "$0")" && pwd)
ROOT=$(cd "$HERE/../.." && pwd)
OUT=${1:-runs/c_planner}
nlpplan codegen "$ROOT/configs/pointcloud.yaml" --out "$OUT" --set scene.n_points=30 \
    --set path.waypoints=3 --set receding.enabled=false
cp "$HERE/plan_twice.c" "$OUT/"
cd "$OUT"
${CC:-cc} -O2 -ffp-contract=off -o plan_twice plan_twice.c nlpplan_planner.c \
    nlpplan_generated.c -lm
./plan_twice
