#!/usr/bin/env bash
# A screenshot of the committed layout in Foxglove Studio with a log loaded:
#   docs/foxglove/screenshot/screenshot.sh LOG.mcap OUT.png
# Foxglove Studio is the open-source web app of @foxglove/studio-base 1.48 (npm, with React 17),
# rendered by headless Chromium (Debian's chromium); the log is served over HTTP on loopback.
set -euo pipefail
log="$(realpath "$1")"
out="$(realpath -m "$2")"
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
work="$(mktemp -d)"
trap 'kill "${server:-}" 2>/dev/null || true; rm -rf "$work"' EXIT
cd "$work"
npm pack --silent @foxglove/studio-base@1.48.0 react@17.0.2 react-dom@17.0.2 >/dev/null
for p in foxglove-studio-base-1.48.0 react-17.0.2 react-dom-17.0.2; do
  mkdir "$p" && tar xzf "$p.tgz" -C "$p" --strip-components 1
done
mv foxglove-studio-base-1.48.0/assets studio
mv react-17.0.2 react && mv react-dom-17.0.2 react-dom
cp "$here/index.html" "$here/boot.js" .
cp "$here/../pantograph-layout.json" layout.json
cp "$log" log.mcap
port=8765
while (echo > "/dev/tcp/127.0.0.1/$port") 2>/dev/null; do port=$((port + 1)); done
python3 "$here/serve.py" "$port" & server=$!
sleep 1
url="http://127.0.0.1:$port/index.html?ds=remote-file&ds.url=http://127.0.0.1:$port/log.mcap&layoutId=pantograph"
chromium --headless=new --no-sandbox --enable-unsafe-swiftshader --hide-scrollbars \
  --window-size=2000,1150 --virtual-time-budget=120000 --screenshot="$out" "$url" 2>/dev/null
echo "wrote $out"
