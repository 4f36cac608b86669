# rascal-reduce: the two commands are `make demo` and `make test`.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
DEMO    ?= demo-out

.PHONY: install test demo lint bench clean calibrations fuzz

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

test: $(STAMP)
	$(BIN)/pytest -q

demo: $(STAMP)
	$(BIN)/rascal-reduce simulate --out $(DEMO)/sim --duration 60 --scenario maneuver --seed 1 --overwrite
	$(BIN)/rascal-reduce inspect $(DEMO)/sim/flight.mcap
	$(BIN)/rascal-reduce run $(DEMO)/sim/flight.mcap --config $(DEMO)/sim/aircraft.toml --out $(DEMO)/reduced --overwrite
	$(BIN)/rascal-reduce report $(DEMO)/reduced --overwrite
	@echo "demo: plots in $(CURDIR)/$(DEMO)/reduced/plots/"
	@echo "demo: report at $(CURDIR)/$(DEMO)/reduced/report/index.html"

# Fuzz the flight-log reader (and the TOML parsers) far longer than CI does: fresh
# randomness, the hypothesis "fuzz" profile's examples; shortened failing cases are saved
# to tests/data/fuzz/ (add them to its index.json once fixed). docs/reliability.md.
fuzz: $(STAMP)
	HYPOTHESIS_PROFILE=fuzz RASCAL_FUZZ_CORPUS=tests/data/fuzz $(BIN)/pytest -q \
		tests/test_reliability.py -k "fuzz or mutated"

lint: $(STAMP)
	$(BIN)/ruff check rascal_reduce tests bench
	$(BIN)/mypy

bench: $(STAMP)
	$(BIN)/python bench/bench.py

clean:
	rm -rf $(VENV) $(DEMO) .pytest_cache .mypy_cache .ruff_cache

# Regenerate the shipped laser calibration from the simulator's default hangar run (seed 0).
calibrations: $(STAMP)
	$(BIN)/rascal-reduce simulate --out build/default-hangar --duration 5 --seed 0 --overwrite
	$(BIN)/rascal-reduce calibrate fit build/default-hangar/hangar.csv \
		--out calibrations/rascal-uh60-lasers.toml --overwrite
