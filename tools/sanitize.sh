#!/usr/bin/env bash
# The C-facing part of the test suite under AddressSanitizer and UndefinedBehaviorSanitizer
# (issue 7). A separate build: the C core is compiled with gcc and -fsanitize=address,undefined
# into a temporary copy of the tracer package, which goes first on PYTHONPATH; the in-place
# build is not touched. Python itself is not instrumented, so the ASan runtime is preloaded and
# leak detection is off (the interpreter's own allocations would all be reported). Any finding
# stops the process with a report and a non-zero status, and so does this script.
#
#   bash tools/sanitize.sh                 # tests/test_core.py, test_accelerators.py, test_shapes.py,
#                                          # test_properties.py, test_stability.py (not the reference ones)
#   bash tools/sanitize.sh tests/test_x.py # other test files (paths relative to the repository)
#   SANITIZE_KEEP=1 bash tools/sanitize.sh # keep the build directory (its path is printed)
#   SANITIZE_CFLAGS=-DTR_NO_SIMD bash tools/sanitize.sh   # the portable build (no x86 SIMD)
#   SANITIZE_ISAS="sse avx2" bash tools/sanitize.sh t.py   # once per BVH instruction set (TR_ISA)
set -euo pipefail
cd "$(dirname "$0")/.."
root="$(pwd)"
py="${PYTHON:-python}"
cc="${CC:-gcc}"

build="$(mktemp -d "${TMPDIR:-/tmp}/tracer-sanitize.XXXXXX")"
if [ -z "${SANITIZE_KEEP:-}" ]; then trap 'rm -rf "$build"' EXIT; fi
echo "sanitize: building the C core with ASan + UBSan into $build"

# The Python package, without any compiled core.
mkdir -p "$build/tracer"
cp tracer/*.py "$build/tracer/"
cp -r tracer/include "$build/tracer/"      # the public accelerator header (tracer.get_include())
include="$("$py" -c 'import sysconfig; print(sysconfig.get_paths()["include"])')"
suffix="$("$py" -c 'import sysconfig; print(sysconfig.get_config_var("EXT_SUFFIX"))')"
sources=(tracer/csrc/binding.c tracer/csrc/tr_float.c tracer/csrc/tr_double.c
         tracer/csrc/tr_threads.c tracer/csrc/tr_params.c tracer/csrc/tr_isa.c)
# float-cast-overflow: float -> int conversions out of range (cell indices from huge or NaN
# coordinates) are undefined behaviour that -fsanitize=undefined alone does not check.
flags=(-std=c11 -O1 -g -fno-omit-frame-pointer -fPIC -shared -fno-math-errno -ffp-contract=off
       -fsanitize=address,undefined,float-cast-overflow -fno-sanitize-recover=undefined,float-cast-overflow
       -Wall -Wextra -Wno-unused-parameter -Wno-missing-field-initializers -Wno-psabi)
# SANITIZE_CFLAGS: more flags, e.g. -DTR_NO_SIMD to compile only the portable lane loops of tr_simd.h.
# shellcheck disable=SC2086
"$cc" "${flags[@]}" ${SANITIZE_CFLAGS:-} -I"$include" -Itracer/csrc -Itracer/include "${sources[@]}" -o "$build/tracer/_core$suffix" -lpthread -lm

libasan="$("$cc" -print-file-name=libasan.so)"
if [ ! -e "$libasan" ]; then
    echo "sanitize: $cc has no libasan.so ($libasan)" >&2
    exit 2
fi

export LD_PRELOAD="$libasan"
export ASAN_OPTIONS="detect_leaks=0:abort_on_error=1:strict_string_checks=1:detect_stack_use_after_return=1"
export UBSAN_OPTIONS="halt_on_error=1:print_stacktrace=1"
export PYTHONPATH="$build${PYTHONPATH:+:$PYTHONPATH}:$root"

# -P: no current directory on sys.path, so `import tracer` finds the sanitized copy first.
core="$("$py" -P -c 'import tracer._core as c; print(c.__file__)')"
case "$core" in
    "$build"/*) echo "sanitize: tracer._core is $core" ;;
    *) echo "sanitize: tracer._core resolved to $core, not the sanitized build" >&2; exit 2 ;;
esac

if [ "$#" -eq 0 ]; then
    set -- tests/test_core.py tests/test_accelerators.py tests/test_shapes.py tests/test_properties.py \
        tests/test_stability.py
fi
args=()
for a in "$@"; do
    if [ -e "$root/${a%%::*}" ]; then args+=("$root/$a"); else args+=("$a"); fi   # paths: absolute
done
start=$(date +%s)
status=0
# From the build directory, so that the child processes some tests start (python -c, which
# puts the current directory first on sys.path) import the sanitized copy too.
# --capture=sys: the sanitizers write to file descriptor 2, which fd capture would swallow.
# SANITIZE_ISAS: run the tests once per listed instruction set of the BVH (TR_ISA), same build.
for isa in ${SANITIZE_ISAS:-default}; do
    if [ "$isa" != default ]; then export TR_ISA="$isa"; echo "sanitize: TR_ISA=$isa"; fi
    (cd "$build" && "$py" -P -m pytest -q -p no:cacheprovider --capture=sys --rootdir "$root" \
        -m "not reference" "${args[@]}") || status=$?
    [ "$status" -eq 0 ] || break
done
echo "sanitize: pytest exit status $status after $(( $(date +%s) - start )) s"
exit "$status"
