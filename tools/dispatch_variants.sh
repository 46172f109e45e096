#!/usr/bin/env bash
# Run the test suite under every CPU dispatch variant this machine can force (tools/dispatch.py):
# a fresh clone of HEAD, a fresh venv with the versions constraints.txt pins, then the README
# test command under each variant, and a summary table at the end.
#
#   tools/dispatch_variants.sh            # the whole suite (python -m pytest -q -n 2) per variant
#   tools/dispatch_variants.sh --quick    # only the golden-file replays and the fixture remakes
#   tools/dispatch_variants.sh [--quick] openblas-prescott opencv-no-sse4   # some variants
#
# Env: PYTHON (default python3), KEEP=1 keeps the clone and venv (printed at the end).
set -euo pipefail

QUICK=0
if [ "${1:-}" = "--quick" ]; then QUICK=1; shift; fi
SRC="$(cd "$(dirname "$0")/.." && pwd)"
PYTHON="${PYTHON:-python3}"
WORK="$(mktemp -d "${TMPDIR:-/tmp}/uvs-dispatch.XXXXXX")"
if [ "${KEEP:-0}" != 1 ]; then trap 'rm -rf "$WORK"' EXIT; fi

git clone --quiet --no-local "$SRC" "$WORK/uvs"
cd "$WORK/uvs"
echo "clone of $(git rev-parse --short HEAD) in $WORK/uvs"
"$PYTHON" -m venv "$WORK/venv"
# shellcheck disable=SC1091
. "$WORK/venv/bin/activate"
python -m pip install --quiet -c constraints.txt -e '.[test,plot]'
python -c "import numpy, cv2; print('numpy', numpy.__version__, '| opencv', cv2.__version__)"

if [ "$#" -gt 0 ]; then VARIANTS=("$@"); else mapfile -t VARIANTS < <(python tools/dispatch.py | awk '{print $1}'); fi
if [ "$QUICK" = 1 ]; then
    # the golden replays (the closed-loop gain tests are marked slow: their comparisons are the
    # same under every variant) and the fixture remakes
    TESTS=(tests/test_pipeline_golden.py tests/test_fixtures_remake.py
           -k "not gain_changed and not two_dispatch_variants")
else
    TESTS=()
fi
# the clone lies in a temporary folder: point the SPEC §7 checks at the shared/ beside the source
if [ -z "${UVS_SPEC_CHECK:-}" ] && [ -f "$SRC/../shared/tools/spec_check.py" ]; then
    export UVS_SPEC_CHECK="$SRC/../shared/tools/spec_check.py"
fi
export UVS_REQUIRE_SPEC_CHECK="${UVS_REQUIRE_SPEC_CHECK:-0}"

declare -a SUMMARY
status=0
for v in "${VARIANTS[@]}"; do
    # the variant's environment, with the machine's own dispatch settings cleared first
    envs=$(python -c "import sys; sys.path.insert(0, 'tools'); import dispatch
print(' '.join(f'{k}={x}' for k, x in dispatch.VARIANTS['$v'].items()))")
    echo
    echo "=== $v: ${envs:-(no override)}"
    start=$SECONDS
    set +e
    env -u OPENBLAS_CORETYPE -u OPENCV_CPU_DISABLE -u NPY_DISABLE_CPU_FEATURES $envs \
        python -m pytest -q -n 2 -p no:cacheprovider "${TESTS[@]}" 2>&1 | tail -n 15
    rc=${PIPESTATUS[0]}
    set -e
    SUMMARY+=("$(printf '%-22s %-40s %s (%ds)' "$v" "${envs:--}" "$([ "$rc" = 0 ] && echo passed || echo "FAILED rc=$rc")" $((SECONDS - start)))")
    [ "$rc" = 0 ] || status=1
done

echo
echo "=== summary ($([ "$QUICK" = 1 ] && echo quick || echo full) suite, clone of $(git rev-parse --short HEAD))"
printf '%s\n' "${SUMMARY[@]}"
[ "${KEEP:-0}" = 1 ] && echo "kept: $WORK"
exit "$status"
