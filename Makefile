# Two commands on a fresh Debian machine (see README):
#   make reproduce   install everything, regenerate the paper's tables and figures from sample_data/
#   make test        install everything, lint and run the test suite
#   make test-fast   the suite without the tests marked slow (under a minute; the edit loop)
.PHONY: install test test-fast lint reproduce bench sample clean

VENV := .venv
BIN := $(VENV)/bin
OUT ?= reports_out
# pytest caches its assertion-rewritten test modules as bytecode; with PYTHONDONTWRITEBYTECODE set
# (some images set it) every run rewrites all of them again: 18 s of collection instead of 8 s
PYTEST := env -u PYTHONDONTWRITEBYTECODE $(BIN)/python -m pytest

install:
	@bash scripts/bootstrap.sh

lint: install
	$(BIN)/ruff check toolkit cli reports tests benchmarks

test: install lint
	$(PYTEST) -q -n 2 --dist loadgroup

test-fast: install
	$(PYTEST) -q -m "not slow" -n 2 --dist loadgroup

reproduce: install
	$(BIN)/mirrorlidar reproduce -o $(OUT)

bench: install
	$(BIN)/python benchmarks/run_all.py

sample: install
	$(BIN)/mirrorlidar simulate sample -o sample_data

clean:
	rm -rf $(OUT) .pytest_cache .ruff_cache
