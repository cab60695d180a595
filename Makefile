# Two commands on a fresh Debian machine (see README):
#   make reproduce   install everything, regenerate the paper's tables and figures from sample_data/
#   make test        install everything, lint and run the test suite
#   make test-fast   the suite without the tests marked slow (under a minute; the edit loop)
.PHONY: install test test-fast lint reproduce bench sample clean

VENV := .venv
BIN := $(VENV)/bin
OUT ?= reports_out

install:
	@bash scripts/bootstrap.sh

lint: install
	$(BIN)/ruff check toolkit cli reports tests benchmarks

test: install lint
	$(BIN)/python -m pytest -q -n 2

test-fast: install
	$(BIN)/python -m pytest -q -m "not slow" -n 2

reproduce: install
	$(BIN)/mirrorlidar reproduce -o $(OUT)

bench: install
	$(BIN)/python benchmarks/run_all.py

sample: install
	$(BIN)/mirrorlidar simulate sample -o sample_data

clean:
	rm -rf $(OUT) .pytest_cache .ruff_cache
