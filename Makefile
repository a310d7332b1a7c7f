# The two user-facing commands are `make demo` and `make test`; both bootstrap on first use.
VENV := .venv
PY := $(VENV)/bin/python

.PHONY: demo test test-fast install bench results

install:
	@bash scripts/bootstrap.sh

# two workers, a test module each (its fixtures built once): the simulation is single-threaded, so the two
# cores run two modules at once
test: install
	$(VENV)/bin/pytest -n 2 --dist loadfile

test-fast: install
	$(VENV)/bin/pytest -m "not sim and not slow"

demo: install
	$(PY) -m stirfry_eval.demo

bench: install
	$(PY) benchmarks/sim_speed.py

results: install
	$(PY) benchmarks/make_results.py
