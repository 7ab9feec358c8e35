#!/usr/bin/env bash
# The serial test pass on two cores: the files of GROUP_A in one pytest process, the rest in
# another, side by side (each single-threaded); both logs printed; fails if either does.
# MARK: the pytest marker expression; GROUP_A: the first process's test files (default the
# demo and scene runs; make check passes a split balanced for the fast tests).
set -uo pipefail
PY=${1:-.venv/bin/python}
export OPENBLAS_NUM_THREADS=1
common=(-q --color=no -m "${MARK:-not unverified}" -p no:cacheprovider)
read -r -a group <<< "${GROUP_A:-tests/test_demos.py tests/test_scenes.py}"
ignore=()
for f in "${group[@]}"; do ignore+=("--ignore=$f"); done
log=$(mktemp)
"$PY" -m pytest "${common[@]}" "${group[@]}" > "$log" 2>&1 &
pid=$!
"$PY" -m pytest "${common[@]}" tests "${ignore[@]}"
rest=$?
wait "$pid"
first=$?
echo "--- ${group[*]}"
cat "$log"
rm -f "$log"
exit $(( rest != 0 || first != 0 ))
