#!/usr/bin/env bash
# Screenshot of a camlidar HTML report with headless Chromium.
#   docs/make_report_screenshot.sh REPORT.html OUT.png [WIDTHxHEIGHT]
# e.g. docs/make_report_screenshot.sh out/report.html docs/report_screenshot.png 1400x3000
# Chromium: `apt-get install -y --no-install-recommends chromium` (Debian) or set CHROMIUM=/path/to/chrome.
set -euo pipefail
if [ $# -lt 2 ]; then
  echo "usage: $0 REPORT.html OUT.png [WIDTHxHEIGHT]" >&2
  exit 2
fi
html=$(realpath "$1")
out=$(realpath -m "$2")
size=${3:-1400x3000}
[ -f "$html" ] || { echo "$1: file not found" >&2; exit 2; }
browser=${CHROMIUM:-$(command -v chromium || command -v chromium-browser || command -v google-chrome || true)}
[ -n "$browser" ] || { echo "no chromium found; install it or set CHROMIUM" >&2; exit 2; }
mkdir -p "$(dirname "$out")"
# A private profile dir so the screenshot does not touch (or wait on) a user's browser profile.
profile=$(mktemp -d)
trap 'rm -rf "$profile"' EXIT
"$browser" --headless --no-sandbox --disable-gpu --hide-scrollbars --user-data-dir="$profile" \
  --window-size="${size/x/,}" --screenshot="$out" "file://$html" 2>/dev/null
[ -s "$out" ] || { echo "chromium wrote no screenshot" >&2; exit 1; }
echo "$out"
