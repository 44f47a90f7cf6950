#!/bin/sh
# Renders OUT/report.html in headless Chromium (Debian's `chromium` package:
# apt-get install -y chromium) and writes a screenshot, to check the report in a real browser.
# Usage: scripts/report_screenshot.sh OUT [PNG]   (default PNG: /tmp/report.png)
set -eu
out=${1:?usage: $0 OUT [PNG]}
png=${2:-/tmp/report.png}
html=$(cd "$out" && pwd)/report.html
[ -f "$html" ] || { echo "$html: not found (run umbra run first)" >&2; exit 1; }
# No network is needed: the report embeds everything; these flags keep Chromium offline.
chromium --headless --no-sandbox --disable-gpu --disable-background-networking \
  --disable-component-update --disable-sync --no-first-run \
  --screenshot="$png" --window-size=1200,5200 "file://$html" 2>/dev/null
echo "wrote $png"
