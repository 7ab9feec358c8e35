#!/usr/bin/env bash
# The full serial test pass on two cores: the demo and scene runs in one pytest process, the
# rest in another, side by side (each single-threaded); both logs printed; fails if either does.
set -uo pipefail
PY=${1:-.venv/bin/python}
export OPENBLAS_NUM_THREADS=1
common=(-q --color=no -m "not unverified" -p no:cacheprovider)
log=$(mktemp)
"$PY" -m pytest "${common[@]}" tests/test_demos.py tests/test_scenes.py > "$log" 2>&1 &
pid=$!
"$PY" -m pytest "${common[@]}" tests --ignore=tests/test_demos.py --ignore=tests/test_scenes.py
rest=$?
wait "$pid"
demos=$?
echo "--- tests/test_demos.py, tests/test_scenes.py"
cat "$log"
rm -f "$log"
exit $(( rest != 0 || demos != 0 ))
