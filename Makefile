# fem-morph: the two quick-start commands are `make demo` and `make test`.
PY := .venv/bin/python
MPIRUN := mpirun --allow-run-as-root --oversubscribe
OUT ?= output

.PHONY: bootstrap demo test check test-serial test-mpi bench clean

bootstrap:
	@bash scripts/bootstrap.sh

demo: bootstrap
	$(PY) demos/quickstart.py --out $(OUT)

# the full suite: the serial tests (two pytest processes side by side, scripts/run_tests.sh),
# then the mpi-marked tests under mpirun -n 2
test: bootstrap
	bash scripts/run_tests.sh $(PY)
	$(MPIRUN) --timeout 900 -x OPENBLAS_NUM_THREADS=1 -n 2 bash scripts/mpi_rank_quiet.sh $(PY) -m pytest -q --color=no -m "mpi and not unverified" tests -p no:cacheprovider

# the fast check (lint, the staleness of the measured figures and tables cited from README.md and
# docs (scripts/stale.py), the tests not marked slow plus the slow ones marked check, as two
# processes like make test, then two parallel-equals-serial tests under mpirun -n 2; about
# 3 min); make test is the full suite
check: bootstrap
	$(PY) -m ruff check fem_morph tests demos benchmarks scripts
	$(PY) scripts/stale.py
	MARK="(not slow or check) and not unverified" GROUP_A="tests/test_demos.py tests/test_scenes.py \
	  tests/test_run_store.py tests/test_inverse.py tests/test_lam_bounds.py \
	  tests/test_curvature.py" bash scripts/run_tests.sh $(PY)
	$(MPIRUN) --timeout 600 -x OPENBLAS_NUM_THREADS=1 -n 2 bash scripts/mpi_rank_quiet.sh $(PY) -m pytest -q --color=no -p no:cacheprovider \
	  tests/test_inverse.py::test_parallel_cone_equals_serial tests/test_shell_koiter.py::test_koiter_mpi_matches_serial

bench: bootstrap
	$(PY) benchmarks/run_all.py

clean:
	rm -rf $(OUT) .pytest_cache
