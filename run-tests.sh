#!/usr/bin/env bash
# The project's tests, as CI runs them:
#   1. the whole workspace natively (user-space bus, in-process bus, MCAP, DBC, properties, ...);
#   2. the SocketCAN tests on real vcan: natively when vcan0 is up, otherwise inside a throwaway
#      User-Mode Linux guest (./vcan-setup.sh --uml), where a missing vcan fails loudly;
#   3. as root, campaigns submitted to a real single-node Slurm (tools/slurm/).
# Python's mcap, cantools and python-can serve as independent readers, and python-control as
# an independent check of hil identify's model; they are installed when missing.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")"

if ! python3 -c 'import mcap, mcap_protobuf, cantools, can, control' 2>/dev/null; then
    echo "run-tests: installing the Python reference readers (mcap, mcap-protobuf-support, cantools, python-can, control)" >&2
    python3 -m pip install -q --disable-pip-version-check mcap mcap-protobuf-support cantools python-can msgpack control canopen websockets \
        || python3 -m pip install -q --user --disable-pip-version-check mcap mcap-protobuf-support cantools python-can msgpack control canopen websockets
fi

# The plots need a TrueType font for their labels.
if ! ls /usr/share/fonts/truetype/dejavu/DejaVuSans.ttf >/dev/null 2>&1 && [ "$(id -u)" -eq 0 ] && command -v apt-get >/dev/null; then
    echo "run-tests: installing fonts-dejavu-core for the plots" >&2
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends fonts-dejavu-core >/dev/null \
        || { apt-get update -q >/dev/null && DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends fonts-dejavu-core >/dev/null; }
fi

# `hil campaign submit --slurm` is tested against a real single-node Slurm: started here when
# this runs as root (tools/slurm/single-node.sh installs Debian's slurm-wlm and munge when they
# are missing), and stopped at the end if this script started it. The test fails when Slurm
# was asked for and cannot be had.
if [ "$(id -u)" -eq 0 ] && [ "${PANTOGRAPH_SLURM:-1}" != 0 ]; then
    echo "== a single-node Slurm for the campaign tests"
    if ! tools/slurm/single-node.sh --status 2>/dev/null | grep -q "^slurmctld running"; then
        trap 'tools/slurm/single-node.sh --stop >/dev/null 2>&1 || true' EXIT
    fi
    slurm_env=$(tools/slurm/single-node.sh)   # fails the run when Slurm cannot be had
    eval "$slurm_env"
    export PANTOGRAPH_REQUIRE_SLURM=1
fi

echo "== workspace tests (native)"
# The binaries the end-to-end tests start (hil, hil-can, ...), built once here so the tests
# need not build them themselves.
cargo build --workspace --bins "$@"
PANTOGRAPH_SKIP_BUILD=1 cargo test --workspace --all-targets "$@"

echo "== SocketCAN tests on real vcan"
# Test binaries whose name says vcan hold SocketCAN tests; the end-to-end ones of hil-tests
# run again with the bus under test set to vcan0.
list_tests() {
    # Built first and checked: a build that fails must fail the run, not shorten the list.
    local json
    json=$(cargo test --workspace --no-run --message-format=json "$@" 2>/dev/null) \
        || { echo "run-tests: building the tests failed" >&2; return 1; }
    python3 -c '
import json, sys
for line in sys.stdin:
    m = json.loads(line)
    if m.get("reason") == "compiler-artifact" and m.get("executable"):
        name, pkg = m["target"]["name"], m["package_id"]
        if "vcan" in name or ("hil-tests" in pkg and m["target"]["kind"] == ["test"]):
            print(m["executable"])' <<<"$json"
}
vcan_list=$(list_tests "$@")
mapfile -t vcan_tests <<<"$vcan_list"
[ -n "$vcan_list" ] || { echo "run-tests: no SocketCAN test binaries found" >&2; exit 1; }
run_vcan_tests() {
    local failed=0
    for t in "${vcan_tests[@]}"; do
        # One at a time: the tests share vcan0.
        PANTOGRAPH_REQUIRE_VCAN=1 PANTOGRAPH_TEST_BUS=socketcan:vcan0 PANTOGRAPH_SKIP_BUILD=1 \
            "$t" --test-threads=1 --color never || failed=1
    done
    return $failed
}
if ./vcan-setup.sh --check vcan0; then
    run_vcan_tests
else
    echo "(no vcan0 on this kernel: running them inside a User-Mode Linux guest)"
    ./vcan-setup.sh --uml --timeout 900 -- env PANTOGRAPH_REQUIRE_VCAN=1 bash -c "$(declare -p vcan_tests); $(declare -f run_vcan_tests); run_vcan_tests"
fi
echo "== all tests passed"
