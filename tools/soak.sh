#!/usr/bin/env bash
# Soak: the SocketCAN tests (real vcan, in the User-Mode Linux guest when this kernel has no
# CAN) and the real-time tests, N times in a row with a CPU hog beside them, in turn in name,
# reverse and shuffled order. One line per run, then a summary; exit 1 when any run failed,
# with that run's output kept.
#   tools/soak.sh [--runs N] [--no-hog]
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
runs=20 hog=1
while [ $# -gt 0 ]; do
    case "$1" in
        --runs) [[ "${2:-}" =~ ^[1-9][0-9]*$ ]] || { echo "soak: --runs needs a positive whole number, got '${2:-}'" >&2; exit 2; }
            runs="$2"; shift 2 ;;
        --no-hog) hog=0; shift ;;
        *) echo "soak: unknown option '$1' (expected --runs N or --no-hog)" >&2; exit 2 ;;
    esac
done

# The real-time tests that run natively: each drives a loop against the wall clock.
realtime_tests=("-p controller --test overrun" "-p controller-io --tests" "-p plant-emulator-io --tests" "-p hil-tests --test overrun_stall")
run_realtime_tests() {
    local t failed=0
    for t in "${realtime_tests[@]}"; do
        # Each suite runs, whatever the one before did.
        # shellcheck disable=SC2086 # each entry is a list of cargo arguments
        cargo test --locked $t "$@" || failed=1
    done
    return $failed
}
cargo build --workspace --bins --locked
run_realtime_tests --no-run >/dev/null 2>&1 || { echo "soak: building the real-time tests failed" >&2; exit 1; }

# The hog: a busy loop on the CPU the guest is pinned to (vcan-setup.sh pins it to the last),
# so the guest's tests get about half of it, and the native tests share one of two CPUs with it.
hog_pid=
start_hog() {
    [ "$hog" = 1 ] || return 0
    # The loop ends with this script, even killed by a signal it cannot trap.
    taskset -c "$(( $(nproc) - 1 ))" bash -c 'while kill -0 '"$$"' 2>/dev/null; do :; done' &
    hog_pid=$!
    sleep 0.2
    kill -0 "$hog_pid" 2>/dev/null || { echo "soak: the CPU hog did not start (taskset?)" >&2; exit 1; }
}
stop_hog() { [ -z "$hog_pid" ] || { kill "$hog_pid" 2>/dev/null || true; wait "$hog_pid" 2>/dev/null || true; hog_pid=; }; }
trap stop_hog EXIT

out=$(mktemp -d "${TMPDIR:-/tmp}/pantograph-soak.XXXXXX")
failed=0
orders=(name reverse shuffle)
for i in $(seq 1 "$runs"); do
    order="${orders[$(( (i - 1) % 3 ))]}"
    [ "$order" != shuffle ] || order="shuffle:$((RANDOM * 32768 + RANDOM))"
    start_hog
    started=$SECONDS
    rt=pass vc=pass
    PANTOGRAPH_SKIP_BUILD=1 run_realtime_tests >"$out/$i-realtime.log" 2>&1 || rt=FAIL
    PANTOGRAPH_STEPS=vcan PANTOGRAPH_VCAN_ORDER="$order" ./run-tests.sh --locked >"$out/$i-vcan.log" 2>&1 || vc=FAIL
    stop_hog
    printf 'run %2d  order %-16s  real-time %s  vcan %s  (%d s)\n' "$i" "$order" "$rt" "$vc" $((SECONDS - started))
    if [ "$rt" = FAIL ] || [ "$vc" = FAIL ]; then failed=$((failed + 1)); else rm -f "$out/$i-"*.log; fi
done
echo "soak: $((runs - failed)) of $runs runs passed$([ "$hog" = 1 ] && echo ' with a CPU hog beside them')"
if [ "$failed" -gt 0 ]; then
    echo "soak: the failed runs' output is in $out" >&2
    exit 1
fi
rmdir "$out" 2>/dev/null || true
