#!/bin/sh
# Renders OUT/report.html (or OUT/calibration.html with a third argument `calibration`) in
# headless Chromium (Debian's `chromium` package: apt-get install -y chromium) at a desktop
# width (1280 px) and a phone width (390 px), to look at the page in a real browser.
# Usage: scripts/report_screenshot.sh OUT [PREFIX] [PAGE]
#   writes PREFIX-1280.png and PREFIX-390.png (default PREFIX: /tmp/report, PAGE: report)
set -eu
out=${1:?usage: $0 OUT [PREFIX] [PAGE]}
prefix=${2:-/tmp/report}
page=${3:-report}
html=$(cd "$out" && pwd)/$page.html
[ -f "$html" ] || { echo "$html: not found (run umbra run first)" >&2; exit 1; }
for size in 1280,4000 390,9000; do
  w=${size%,*}
  # No network is needed: the page embeds everything; these flags keep Chromium offline.
  # SwiftShader gives headless Chromium WebGL without a GPU, so the mesh viewer draws.
  timeout 120 chromium --headless --no-sandbox --use-angle=swiftshader --enable-unsafe-swiftshader \
    --disable-background-networking --disable-component-update --disable-sync \
    --no-first-run --hide-scrollbars \
    --screenshot="$prefix-$w.png" --window-size="$size" "file://$html" 2>/dev/null
  echo "wrote $prefix-$w.png"
done
