#!/usr/bin/env bash
# The screenshot of the viewer in docs/img/viewer.png, made with the project's own commands:
# the paper's reproduction (60 s runs), the replay exported as a static page, and that page
# drawn by headless Chromium paused at run time T.
#
#   bash docs/scripts/viewer_screenshot.sh [OUT_DIR] [T_SECONDS] [PNG]
#
# OUT_DIR (default /tmp/paper-results) is reused when it already holds the runs.
set -euo pipefail
OUT=${1:-/tmp/paper-results}
T=${2:-30}
PNG=${3:-docs/img/viewer.png}

if [ ! -f "$OUT/obstacle-no-avoidance/run.npz" ]; then
  wholearm reproduce-paper --out "$OUT" --no-progress
fi
RUN="$OUT/obstacle-recommended"
[ -f "$RUN/run.npz" ] || RUN="$OUT/obstacle-no-avoidance"

wholearm replay "$RUN" --html "$OUT/viewer.html"

PROFILE=$(mktemp -d)
trap 'rm -rf "$PROFILE"' EXIT
chromium --headless --no-sandbox --disable-gpu --disable-quic --no-first-run \
  --disable-background-networking --disable-component-update --disable-sync \
  --user-data-dir="$PROFILE" --use-angle=swiftshader --enable-unsafe-swiftshader \
  --hide-scrollbars --window-size=960,720 --virtual-time-budget=5000 \
  --screenshot="$PNG" "file://$(realpath "$OUT/viewer.html")#t=$T" 2>/dev/null
echo "$PNG: $RUN at t = $T s"
