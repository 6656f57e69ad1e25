#!/usr/bin/env bash
# Regenerate the golden logs: half a second of the paper's case 2 with HSF-SMC and with SMC,
# lock-step on the user-space bus (deterministic: the same logs but for wall-clock times).
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$here/../.."
out="$(mktemp -d)"
trap 'rm -rf "$out"' EXIT
cat > "$out/golden.toml" <<'TOML'
name = "golden"
laws = ["hsf-smc", "smc"]
duration_s = 0.5
[[cases]]
name = "case2"
TOML
(cd "$root" && cargo run -q --release -p hil -- run "$out/golden.toml" --bus local:golden-$$ --out "$out/runs" >/dev/null)
run="$(ls -d "$out"/runs/*golden)"
cp "$run/case2-hsf-smc/controller.mcap" "$here/case2-hsf-smc.mcap"
cp "$run/case2-smc/controller.mcap" "$here/case2-smc.mcap"
echo "golden logs written to $here"
