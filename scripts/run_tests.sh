#!/usr/bin/env bash
# The serial test pass on two cores: the files of GROUP_A in one pytest process, the rest in
# another, side by side (each single-threaded); both logs printed; fails if either does.
# MARK: the pytest marker expression; GROUP_A: the first process's test files; every other
# file under tests/ (a new one too) runs in the second process. make check passes a split
# balanced for the fast tests.
# The default split balances make test's serial pass by measured cost (docs/testing.md):
# the demos and scenes (CPU 553 s, run one after the other) were short of the rest (930 s);
# test_run_store (≈ 135 CPU s), test_director_inverse (≈ 51 s) and test_cli (≈ 55 s) move to
# the first process, ≈ 760 s each.
set -uo pipefail
PY=${1:-.venv/bin/python}
export OPENBLAS_NUM_THREADS=1
common=(-q --color=no -m "${MARK:-not unverified}" -p no:cacheprovider)
read -r -a group <<< "${GROUP_A:-tests/test_demos.py tests/test_scenes.py tests/test_run_store.py tests/test_director_inverse.py tests/test_cli.py}"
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
