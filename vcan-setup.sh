#!/usr/bin/env bash
# Real SocketCAN for the pantograph HIL harness.
#
#   ./vcan-setup.sh [IFACE...]        create and raise vcan interfaces (default vcan0); idempotent
#   ./vcan-setup.sh --check [IFACE]   exit 0 when IFACE (default vcan0) exists and is up
#   ./vcan-setup.sh --uml [--timeout SECONDS] [--iface IFACE]... -- CMD [ARGS...]
#                                     run CMD inside a throwaway User-Mode Linux guest whose
#                                     kernel has vcan, with vcan0 (or the named interfaces) up
#
# --uml is for kernels built without CAN (WSL2, many containers, this project's CI machines).
# The guest boots in about half a second over the host's own root file system, so CMD runs
# the host's binaries in the current directory; its output is streamed and its exit status
# is this script's. Exit 124: the time limit ran out; 125: the guest never ran CMD.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"

die() { echo "vcan-setup: $*" >&2; exit 2; }

kernel_has_vcan() {
    [ -d /sys/module/vcan ] && return 0
    modprobe -n vcan >/dev/null 2>&1
}

need_root() {
    [ "$(id -u)" -eq 0 ] || die "$1 needs root: run it with sudo"
}

create_ifaces() {
    [ $# -gt 0 ] || set -- vcan0
    if ! kernel_has_vcan; then
        echo "vcan-setup: this kernel has no CAN support (no vcan module); run things on real vcan with: ./vcan-setup.sh --uml -- CMD [ARGS...]" >&2
        exit 3
    fi
    for iface in "$@"; do
        if ip link show "$iface" >/dev/null 2>&1; then
            if ip link show "$iface" | grep -q ',UP'; then
                echo "$iface: already up"
                continue
            fi
            need_root "raising $iface"
            ip link set "$iface" up
            echo "$iface: raised"
            continue
        fi
        need_root "creating $iface"
        modprobe vcan 2>/dev/null || true
        ip link add dev "$iface" type vcan
        ip link set "$iface" up
        echo "$iface: created and up"
    done
}

install_uml() {
    command -v linux.uml >/dev/null && [ -x /usr/bin/busybox ] && command -v candump >/dev/null && return 0
    need_root "installing user-mode-linux, busybox-static and can-utils"
    echo "vcan-setup: installing user-mode-linux busybox-static can-utils (Debian packages)" >&2
    export DEBIAN_FRONTEND=noninteractive
    apt-get install -y -q --no-install-recommends user-mode-linux busybox-static can-utils iproute2 >/dev/null \
        || { apt-get update -q >/dev/null && apt-get install -y -q --no-install-recommends user-mode-linux busybox-static can-utils iproute2 >/dev/null; }
}

build_shim() {
    local out="$here/target/uml"
    local so="$out/xstate-fix.so"
    local src="$here/tools/uml/xstate-fix.c"
    if [ ! -f "$so" ] || [ "$src" -nt "$so" ]; then
        mkdir -p "$out"
        gcc -shared -fPIC -O2 -o "$so.tmp" "$src" -ldl || die "cannot build the UML FPU-state shim ($src)"
        mv "$so.tmp" "$so"
    fi
    echo "$so"
}

run_uml() {
    local limit=600 ifaces=()
    while [ $# -gt 0 ]; do
        case "$1" in
            --timeout) [ $# -ge 2 ] || die "--timeout needs seconds"; limit="$2"; shift 2 ;;
            --iface) [ $# -ge 2 ] || die "--iface needs a name"; ifaces+=("$2"); shift 2 ;;
            --) shift; break ;;
            *) die "unknown option '$1' for --uml (expected --timeout, --iface or -- CMD)" ;;
        esac
    done
    [ $# -gt 0 ] || die "--uml needs a command after --"
    [[ "$limit" =~ ^[0-9]+$ ]] || die "--timeout must be whole seconds, got '$limit'"
    install_uml
    local shim job rc cpu
    shim="$(build_shim)"
    job="$(mktemp -d "${TMPDIR:-/tmp}/pantograph-uml.XXXXXX")"
    trap 'rm -rf "$job"' EXIT
    mkdir "$job/uml"
    [ ${#ifaces[@]} -gt 0 ] || ifaces=(vcan0)
    printf '%s\n' "${ifaces[@]}" > "$job/ifaces"
    pwd > "$job/cwd"
    : > "$job/env"
    {
        # The command's environment is this one's.
        export -p | grep -v -E '^declare -x (PWD|OLDPWD|SHLVL|_)='
        printf 'cd %q\n' "$PWD"
        printf '%q ' "$@"
        echo
    } > "$job/cmd"
    # Every guest system call is a ptrace round trip between host processes: pinned to one
    # CPU, latencies are steady (unpinned, medians swing from 20 to 190 us). The last CPU,
    # unless VCAN_UML_CPU names another (a second guest beside a soak's, say).
    cpu=${VCAN_UML_CPU:-$(( $(nproc) - 1 ))}
    [[ "$cpu" =~ ^[0-9]+$ ]] && (( cpu < $(nproc) )) || die "VCAN_UML_CPU=$cpu: not a CPU of this machine (0 to $(( $(nproc) - 1 )))"
    set +e
    timeout --kill-after=5 "$limit" taskset -c "$cpu" env LD_PRELOAD="$shim" linux.uml \
        mem=1G root=/dev/root rootfstype=hostfs rootflags=/ rw init="$here/tools/uml/guest-init.sh" \
        uml_dir="$job/uml" quiet lpj=10000000 con0=null,fd:1 con=null \
        initcall_blacklist=raid6_select_algo,calibrate_xor_blocks pantograph_job="$job" \
        2>&1 < /dev/null | tee "$job/console.log" | grep --line-buffered -v -E \
        '^(SELinux: |mmapper_init|Failed to initialize ubd|reboot: System halted)'
    rc=${PIPESTATUS[0]}
    set -e
    if [ "$rc" -eq 124 ] || [ "$rc" -eq 137 ]; then
        echo "vcan-setup: the guest ran out of its ${limit} s time limit" >&2
        exit 124
    fi
    if [ ! -f "$job/started" ] || [ ! -f "$job/status" ]; then
        echo "vcan-setup: the UML guest never ran the command (linux.uml exit $rc); its console:" >&2
        cat "$job/console.log" >&2
        exit 125
    fi
    exit "$(cat "$job/status")"
}

case "${1:-}" in
    --uml) shift; run_uml "$@" ;;
    --check)
        iface="${2:-vcan0}"
        ip link show "$iface" 2>/dev/null | grep -q ',UP' ;;
    -h|--help) sed -n '2,14p' "$0" | sed 's/^# \{0,1\}//' ;;
    -*) die "unknown option '$1' (see --help)" ;;
    *) create_ifaces "$@" ;;
esac
