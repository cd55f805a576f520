#!/usr/bin/env bash
# Installs everything the project needs on a fresh Debian machine (run as root, Python 3.11):
#   - Debian's libllvm19, which Mitsuba's llvm_ad_rgb variant needs (the system LLVM aborts;
#     reference/mitsuba.py finds libLLVM-19.so itself and falls back to scalar_rgb without it);
#   - the package, built in place (its C core compiles here), with the extras named in $1
#     (default: reference,test,experiments,distributed).
set -euo pipefail
cd "$(dirname "$0")/.."
extras="${1:-reference,test,experiments,distributed}"
if ! ls /usr/lib/*/libLLVM-19.so >/dev/null 2>&1 && command -v apt-get >/dev/null 2>&1; then
    if [ "$(id -u)" = 0 ]; then
        apt-get update -qq && apt-get install -y -qq libllvm19 >/dev/null \
            || echo "install.sh: libllvm19 not installed; Mitsuba will use its slower scalar_rgb variant" >&2
    else
        echo "install.sh: not root, skipping libllvm19; Mitsuba will use scalar_rgb" >&2
    fi
fi
python -m pip install -q --upgrade pip >/dev/null 2>&1 || true
# This project was once installed as the distribution `tracer`; such an install would shadow
# this one (dacunha-tracer). Only ours says "Whitted ray tracer" (PyPI's `tracer` is unrelated).
if python -m pip show tracer 2>/dev/null | grep -q "^Summary: A Whitted ray tracer"; then
    python -m pip uninstall -y -q tracer
fi
python -m pip install -q -e ".[${extras}]"
