#!/usr/bin/env bash
# The project's tests, as CI runs them:
#   1. the whole workspace natively (user-space bus, in-process bus, MCAP, DBC, properties, ...);
#   2. the SocketCAN tests on real vcan: natively when vcan0 is up, otherwise inside a throwaway
#      User-Mode Linux guest (./vcan-setup.sh --uml), where a missing vcan fails loudly;
#   3. as root, campaigns submitted to a real single-node Slurm (tools/slurm/).
# PANTOGRAPH_STEPS=vcan runs only step 2 (tools/soak.sh repeats it under load).
# Python's mcap, cantools, python-can and asammdf serve as independent readers, python-control
# as an independent check of hil identify's model (tools/python-requirements.txt); they are
# installed when missing.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")"

# Each step says how long it took: CI has a budget, and these say where it goes.
step_started=$SECONDS
step() {
    echo "   ($((SECONDS - step_started)) s)"
    step_started=$SECONDS
    echo "== $1"
}

if ! python3 -c 'import mcap, mcap_protobuf, cantools, can, asammdf, msgpack, control, canopen, websockets' 2>/dev/null; then
    echo "run-tests: installing the Python reference implementations (tools/python-requirements.txt)" >&2
    python3 -m pip install -q --disable-pip-version-check -r tools/python-requirements.txt \
        || python3 -m pip install -q --user --disable-pip-version-check -r tools/python-requirements.txt
fi

# The plots need a TrueType font for their labels.
if ! ls /usr/share/fonts/truetype/dejavu/DejaVuSans.ttf >/dev/null 2>&1 && [ "$(id -u)" -eq 0 ] && command -v apt-get >/dev/null; then
    echo "run-tests: installing fonts-dejavu-core for the plots" >&2
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends fonts-dejavu-core >/dev/null \
        || { apt-get update -q >/dev/null && DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends fonts-dejavu-core >/dev/null; }
fi

# A test whose dependency is missing fails; PANTOGRAPH_ALLOW_SKIP=1, set by hand, lets it skip,
# and every skip is counted at the end (testkit::require writes them to this file).
skip_log=$(mktemp "${TMPDIR:-/tmp}/pantograph-skips.XXXXXX")
export PANTOGRAPH_SKIP_LOG="$skip_log"
report_skips() {
    local n
    n=$(wc -l <"$skip_log")
    if [ "$n" -gt 0 ]; then
        echo "run-tests: $n test(s) SKIPPED because PANTOGRAPH_ALLOW_SKIP=1 (they tested nothing):" >&2
        sed 's/^/  /' "$skip_log" >&2
    fi
    rm -f "$skip_log"
}
trap 'report_skips; [ -z "${slurm_started:-}" ] || tools/slurm/single-node.sh --stop >/dev/null 2>&1 || true' EXIT

# `hil campaign submit --slurm` is tested against a real single-node Slurm: started here when
# this runs as root (tools/slurm/single-node.sh installs Debian's slurm-wlm and munge when they
# are missing), and stopped at the end if this script started it. Without it (not root, or
# PANTOGRAPH_SLURM=0) the Slurm tests fail, unless skips are allowed.
steps="${PANTOGRAPH_STEPS:-all}"
case "$steps" in
    all | vcan) ;;
    *) echo "run-tests: PANTOGRAPH_STEPS must be all or vcan, got '$steps'" >&2; exit 2 ;;
esac
if [ "$steps" = all ] && [ "$(id -u)" -eq 0 ] && [ "${PANTOGRAPH_SLURM:-1}" != 0 ]; then
    step "a single-node Slurm for the campaign tests"
    if ! tools/slurm/single-node.sh --status 2>/dev/null | grep -q "^slurmctld running"; then
        slurm_started=1
    fi
    slurm_env=$(tools/slurm/single-node.sh)   # fails the run when Slurm cannot be had
    eval "$slurm_env"
fi

step "building the binaries the tests start"
# hil, hil-can, ...: built once here, so the tests need not build them themselves.
cargo build --workspace --bins "$@"
if [ "$steps" = all ]; then
    step "workspace tests (native)"
    # The tests that need real vcan are #[ignore]d here and run in the next step.
    PANTOGRAPH_SKIP_BUILD=1 cargo test --workspace --all-targets --no-fail-fast "$@"
fi

step "SocketCAN tests on real vcan"
# Test binaries whose name says vcan hold SocketCAN tests; the end-to-end ones of hil-tests
# run again with the bus under test set to SocketCAN.
list_tests() {
    # Built first and checked: a build that fails must fail the run, not shorten the list.
    local json
    json=$(cargo test --workspace --no-run --message-format=json "$@" 2>/dev/null) \
        || { echo "run-tests: building the tests failed" >&2; return 1; }
    python3 -c '
import json, os, random, sys
# These run in-process or on buses of their own whatever the bus under test, or their subject
# is not the bus (FMUs in and out, identification from the logs of a run; they run natively on the
# user-space bus): nothing of SocketCAN to test there.
BUS_INDEPENDENT = {"live", "tune", "campaign_integrity", "readme", "ux", "crate_graph", "can_logs",
                   "fmu_plant", "fmu_export", "identify"}
found = []
for line in sys.stdin:
    m = json.loads(line)
    if m.get("reason") == "compiler-artifact" and m.get("executable"):
        name, pkg = m["target"]["name"], m["package_id"]
        if "vcan" in name or ("hil-tests" in pkg and m["target"]["kind"] == ["test"] and name not in BUS_INDEPENDENT):
            found.append((name, m["executable"]))
# A fixed order (by name), whatever order cargo built them in; PANTOGRAPH_VCAN_ORDER=reverse
# or shuffle[:SEED] shows that no test depends on another having run before it.
found.sort()
order = os.environ.get("PANTOGRAPH_VCAN_ORDER", "name")
if order == "reverse":
    found.reverse()
elif order.startswith("shuffle"):
    seed = order.partition(":")[2] or str(random.randrange(1 << 32))
    print(f"run-tests: vcan tests shuffled with seed {seed} (PANTOGRAPH_VCAN_ORDER=shuffle:{seed} repeats it)", file=sys.stderr)
    random.Random(int(seed)).shuffle(found)
elif order != "name":
    sys.exit(f"run-tests: PANTOGRAPH_VCAN_ORDER must be name, reverse or shuffle[:SEED], got {order!r}")
for _, exe in found:
    print(exe)' <<<"$json"
}
vcan_list=$(list_tests "$@")
mapfile -t vcan_tests <<<"$vcan_list"
[ -n "$vcan_list" ] || { echo "run-tests: no SocketCAN test binaries found" >&2; exit 1; }
run_vcan_tests() {
    local failed=0 i=0 iface
    for t in "${vcan_tests[@]}"; do
        # Each test binary on an interface of its own: nothing a test left behind can answer
        # the next one's frames. Its tests run one at a time, each killing what it started.
        i=$((i + 1))
        iface="vcant$i"
        ip link add dev "$iface" type vcan && ip link set "$iface" up \
            || { echo "run-tests: cannot create $iface" >&2; return 1; }
        echo "-- $(basename "$t") on $iface"
        local started=$SECONDS
        PANTOGRAPH_TEST_BUS="socketcan:$iface" PANTOGRAPH_SKIP_BUILD=1 \
            "$t" --include-ignored --test-threads=1 --color never || failed=1
        echo "   ($((SECONDS - started)) s)"
        ip link del "$iface" || true
    done
    return $failed
}
if [ "$(id -u)" -eq 0 ] && ./vcan-setup.sh --check vcan0 >/dev/null 2>&1; then
    run_vcan_tests
else
    echo "(no vcan on this kernel: running them inside a User-Mode Linux guest)"
    ./vcan-setup.sh --uml --timeout 1200 -- bash -c "$(declare -p vcan_tests); $(declare -f run_vcan_tests); run_vcan_tests"
fi
step "all tests passed"
