#!/usr/bin/env bash
# Build every fuzz target (one release build with debug assertions and overflow checks, no
# sanitizer: the code is safe Rust, panics are what we hunt) and run each for a bounded time on
# its committed corpus. Exit 1 when a target crashed (its input is under fuzz/artifacts/TARGET/),
# 2 on bad usage.
#
#   fuzz/run.sh [--seconds N] [--jobs N] [--cmin] [--build-only] [TARGET...]
#
#   --seconds N   run each target N seconds (default 20; FUZZ_SECONDS)
#   --jobs N      run N targets at a time (default: the number of cores, at most 2; FUZZ_JOBS)
#   --cmin        afterwards merge what the runs found into fuzz/corpus/TARGET, minimized
#   --build-only  build the targets, run none
#
# Needs cargo-fuzz (`cargo install --locked cargo-fuzz`) and a nightly toolchain, or, where
# none can be had, the stable one told to take nightly's flags (FUZZ_TOOLCHAIN=stable; the
# default when rustup has no nightly).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")"

seconds=${FUZZ_SECONDS:-20}
jobs=${FUZZ_JOBS:-$(( $(nproc) < 2 ? $(nproc) : 2 ))}
cmin=false
build_only=false
targets=()
while (($#)); do
  case $1 in
    --seconds) seconds=${2:-}; shift 2 ;;
    --jobs) jobs=${2:-}; shift 2 ;;
    --cmin) cmin=true; shift ;;
    --build-only) build_only=true; shift ;;
    -h|--help) sed -n '2,17p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    -*) echo "fuzz/run.sh: unknown option '$1' (see --help)" >&2; exit 2 ;;
    *) targets+=("$1"); shift ;;
  esac
done
for n in "$seconds" "$jobs"; do
  if ! [[ $n =~ ^[1-9][0-9]*$ ]]; then
    echo "fuzz/run.sh: '$n' is not a positive whole number (--seconds, --jobs)" >&2
    exit 2
  fi
done

# cargo-fuzz passes rustc flags only a nightly compiler takes: nightly when rustup has it, else
# the stable compiler with RUSTC_BOOTSTRAP=1, which makes it take them (CI's machines have one
# toolchain, and fetch no other).
toolchain=${FUZZ_TOOLCHAIN:-}
if [[ -z $toolchain ]]; then
  if rustup toolchain list 2>/dev/null | grep -q '^nightly'; then toolchain=nightly; else toolchain=stable; fi
fi
case $toolchain in
  nightly) cargo_fuzz=(cargo +nightly fuzz); rustc_vv=(rustc +nightly -vV) ;;
  stable) export RUSTC_BOOTSTRAP=1; cargo_fuzz=(cargo fuzz); rustc_vv=(rustc -vV) ;;
  *) echo "fuzz/run.sh: FUZZ_TOOLCHAIN must be nightly or stable, got '$toolchain'" >&2; exit 2 ;;
esac
# Many codegen units: a faster build (most of the CI time) for somewhat slower runs.
build_flags=(-s none --codegen-units 16)
all=$("${cargo_fuzz[@]}" list)
if ((${#targets[@]} == 0)); then
  mapfile -t targets <<<"$all"
fi
for t in "${targets[@]}"; do
  if ! grep -qx "$t" <<<"$all"; then
    echo "fuzz/run.sh: unknown target '$t'; the targets are: $(echo $all)" >&2
    exit 2
  fi
done

echo "== fuzz: building ${#targets[@]} target(s) with the $toolchain toolchain"
start=$SECONDS
if ((${#targets[@]} == $(wc -l <<<"$all"))); then
  "${cargo_fuzz[@]}" build "${build_flags[@]}"
else
  for t in "${targets[@]}"; do "${cargo_fuzz[@]}" build "${build_flags[@]}" "$t"; done
fi
echo "   built in $((SECONDS - start)) s"
bin=target/$("${rustc_vv[@]}" | sed -n 's/^host: //p')/release
if $build_only; then
  exit 0
fi

# New inputs go to a scratch corpus (the first directory libFuzzer is given); the committed
# corpus is only read, unless --cmin merges into it.
scratch=target/fuzz-corpus
logs=target/fuzz-logs
mkdir -p "$logs"
# Inputs up to 4 KiB, but MDF 4: its smallest bus log (the blocks of three channel groups)
# is 5 KiB.
max_len_of() { case $1 in mdf) echo 16384 ;; *) echo 4096 ;; esac; }
run_one() {
  local t=$1
  mkdir -p "$scratch/$t" "corpus/$t" "artifacts/$t"
  "$bin/$t" "$scratch/$t" "corpus/$t" -artifact_prefix="artifacts/$t/" \
    -max_total_time="$seconds" -timeout=10 -max_len="$(max_len_of "$t")" -print_final_stats=1 \
    >"$logs/$t.log" 2>&1
}

echo "== fuzz: ${#targets[@]} target(s), $seconds s each, $jobs at a time"
start=$SECONDS
declare -A pid_of
for t in "${targets[@]}"; do
  while (($(jobs -rp | wc -l) >= jobs)); do wait -n || true; done
  run_one "$t" &
  pid_of[$t]=$!
done
failed=()
for t in "${targets[@]}"; do
  if ! wait "${pid_of[$t]}"; then failed+=("$t"); fi
done
echo "   ran in $((SECONDS - start)) s"

printf '%-24s %12s %8s %8s %10s  %s\n' target executions cov ft corpus result
for t in "${targets[@]}"; do
  log=$logs/$t.log
  # libFuzzer's last status line (`#N DONE cov: C ft: F corp: K/...`), or its last line of any
  # kind when it stopped on a crash.
  status=$(grep -E '^#[0-9]+' "$log" | tail -n 1 || true)
  execs=$(sed -nE 's/^stat::number_of_executed_units: *([0-9]+).*/\1/p' "$log" | tail -n 1)
  cov=$(sed -nE 's/.* cov: ([0-9]+).*/\1/p' <<<"$status")
  ft=$(sed -nE 's/.* ft: ([0-9]+).*/\1/p' <<<"$status")
  corp=$(sed -nE 's/.* corp: ([0-9]+\/[0-9]+[a-zA-Z]*).*/\1/p' <<<"$status")
  result=ok
  if printf '%s\n' "${failed[@]}" | grep -qx "$t"; then
    result="CRASH: $(ls -t "artifacts/$t" | head -n 1 | sed "s|^|fuzz/artifacts/$t/|")"
  fi
  printf '%-24s %12s %8s %8s %10s  %s\n' "$t" "${execs:-?}" "${cov:-?}" "${ft:-?}" "${corp:-?}" "$result"
done

if $cmin && ((${#failed[@]} == 0)); then
  echo "== fuzz: merging the new inputs into fuzz/corpus, minimized"
  for t in "${targets[@]}"; do
    rm -rf "corpus/$t.min" && mkdir "corpus/$t.min"
    "$bin/$t" -merge=1 -max_len="$(max_len_of "$t")" "corpus/$t.min" "corpus/$t" "$scratch/$t" >"$logs/$t.cmin.log" 2>&1
    # Named seeds (the project's files, and each crash turned regression) stay as they are;
    # the merge names what it keeps by content hash.
    find "corpus/$t" -maxdepth 1 -type f -regextype posix-extended ! -regex '.*/[0-9a-f]{40}' \
      -exec cp {} "corpus/$t.min/" \;
    rm -rf "corpus/$t" && mv "corpus/$t.min" "corpus/$t"
    echo "   $t: $(ls "corpus/$t" | wc -l) inputs, $(du -sh "corpus/$t" | cut -f1)"
  done
fi

if ((${#failed[@]})); then
  for t in "${failed[@]}"; do
    echo "== fuzz: $t crashed; its log:" >&2
    # The panic and the top of its backtrace, or the end of the log.
    grep -E -A 12 'panicked|ERROR: libFuzzer' "$logs/$t.log" | head -n 16 >&2 || tail -n 20 "$logs/$t.log" >&2
    grep -E 'Test unit written' "$logs/$t.log" >&2 || true
    echo "   replay: fuzz/$bin/$t fuzz/artifacts/$t/FILE" >&2
  done
  exit 1
fi
