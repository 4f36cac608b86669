# rascal-reduce: the two commands are `make demo` and `make test`.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
DEMO    ?= demo-out
JS      := tools/mcap-js
JS_STAMP := $(JS)/node_modules/.installed
DEPS_STAMP := $(VENV)/.test-deps

.PHONY: install test test-fast test-deps demo lint bench clean calibrations fuzz mutation

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(STAMP)

# everything the package and its tests need: the venv, and test-deps below, tried once
# per venv (its stamp is set whatever the outcome, so that `make test` does not run
# apt-get or npm again; `make test-deps` tries again). The tests themselves install
# nothing; they skip what is missing, saying which target provides it.
install: $(STAMP) $(DEPS_STAMP)

$(DEPS_STAMP): $(STAMP) $(JS)/package.json
	@$(MAKE) --no-print-directory test-deps
	@touch $@

# every test, the long end-to-end ones (@pytest.mark.slow) included, on one process per
# CPU (pytest-xdist): 2–4 min on 2 cores, against 6.3 min on one process
test: install
	$(BIN)/pytest -q -n auto

# the quick subset (under a minute): every module, without the slow end-to-end tests
test-fast: install
	$(BIN)/pytest -q -n auto -m "not slow"

# What the tests need beyond the venv (part of `make install`); each part is left alone
# when present:
# * Debian's chromium, for tests/test_report.py's headless render (apt-get, as root;
#   without root or apt-get its check is skipped);
# * the npm packages of the independent MCAP reader tools/mcap-js/read_mcap.mjs, for
#   tests/test_export.py (into tools/mcap-js/node_modules, outside the test tree; Node.js and npm from apt if absent);
# * Debian's GNU Octave, for tests/test_export.py's load of the .mat export, with
#   gnuplot-nox and the FreeFont fonts so that octave-cli can plot headless (apt-get, as
#   root, without the recommended packages: about 75 MB to download, 275 MB installed,
#   30 s from a warm apt cache; without root or apt-get those checks are skipped).
OCTAVE_PKGS := octave gnuplot-nox fonts-freefont-otf
test-deps: $(JS_STAMP)
	@if command -v chromium >/dev/null 2>&1 || command -v chromium-browser >/dev/null 2>&1; \
	then :; \
	elif [ "$$(id -u)" != 0 ] || ! command -v apt-get >/dev/null 2>&1; then \
		echo "test-deps: chromium is missing and cannot be installed here (needs root and apt-get); tests/test_report.py will skip its chromium check"; \
	else \
		DEBIAN_FRONTEND=noninteractive apt-get install -y chromium \
		|| { apt-get update && DEBIAN_FRONTEND=noninteractive apt-get install -y chromium; } \
		|| echo "test-deps: apt-get could not install chromium; tests/test_report.py will skip its chromium check"; \
	fi
	@if command -v octave-cli >/dev/null 2>&1 && command -v gnuplot >/dev/null 2>&1 \
		&& [ -e /usr/share/fonts/opentype/freefont/FreeSans.otf ]; then :; \
	elif [ "$$(id -u)" != 0 ] || ! command -v apt-get >/dev/null 2>&1; then \
		echo "test-deps: GNU Octave is missing and cannot be installed here (needs root and apt-get); tests/test_export.py will skip its Octave checks"; \
	else \
		DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends $(OCTAVE_PKGS) \
		|| { apt-get update && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends $(OCTAVE_PKGS); } \
		|| echo "test-deps: apt-get could not install GNU Octave; tests/test_export.py will skip its Octave checks"; \
	fi

# re-run when package.json changes; no stamp (so tried again next time) when it fails
$(JS_STAMP): $(JS)/package.json
	@if ! command -v npm >/dev/null 2>&1 || ! command -v node >/dev/null 2>&1; then \
		if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
			DEBIAN_FRONTEND=noninteractive apt-get install -y nodejs npm \
			|| { apt-get update && DEBIAN_FRONTEND=noninteractive apt-get install -y nodejs npm; } \
			|| true; \
		fi; \
	fi; \
	if ! command -v npm >/dev/null 2>&1 || ! command -v node >/dev/null 2>&1; then \
		echo "test-deps: Node.js/npm are missing and cannot be installed here (needs root and apt-get); tests/test_export.py will skip its @mcap/core cross-check"; \
	elif (cd $(JS) && npm install --no-audit --no-fund --no-package-lock --loglevel=error); then \
		touch $@; \
	else \
		echo "test-deps: npm install in $(JS) failed; tests/test_export.py will skip its @mcap/core cross-check"; \
	fi

demo: $(STAMP)
	$(BIN)/rascal-reduce simulate --out $(DEMO)/sim --duration 60 --scenario maneuver --seed 1 --overwrite
	$(BIN)/rascal-reduce inspect $(DEMO)/sim/flight.mcap
	$(BIN)/rascal-reduce calibrate fit $(DEMO)/sim/hangar.csv --out $(DEMO)/cal.toml --overwrite
	$(BIN)/rascal-reduce run $(DEMO)/sim/flight.mcap --config $(DEMO)/sim/aircraft.toml --calibration $(DEMO)/cal.toml --out $(DEMO)/reduced --overwrite
	$(BIN)/rascal-reduce report $(DEMO)/reduced --overwrite
	$(BIN)/rascal-reduce run $(DEMO)/sim/flight.mcap --config $(DEMO)/sim/aircraft.toml --calibration $(DEMO)/cal.toml --out $(DEMO)/realtime --mode realtime --overwrite
	$(BIN)/rascal-reduce report $(DEMO)/realtime --reference $(DEMO)/sim/truth.parquet --compare $(DEMO)/reduced --overwrite
	@echo "demo: plots in $(CURDIR)/$(DEMO)/reduced/plots/"
	@echo "demo: report at $(CURDIR)/$(DEMO)/reduced/report/index.html"
	@echo "demo: the real-time mode's, with its frequency response, at $(CURDIR)/$(DEMO)/realtime/report/index.html"

# Fuzz the flight-log reader (and the TOML parsers) far longer than CI does: fresh
# randomness, the hypothesis "fuzz" profile's examples; shortened failing cases are saved
# to tests/data/fuzz/ (add them to its index.json once fixed). docs/reliability.md.
fuzz: $(STAMP)
	HYPOTHESIS_PROFILE=fuzz RASCAL_FUZZ_CORPUS=tests/data/fuzz $(BIN)/pytest -q \
		tests/test_reliability.py -k "fuzz or mutated"

# Mutation testing (mutmut) of estimation/, physics/ and flightlog/ ([tool.mutmut] in
# pyproject.toml), outside CI: hours over the three rooms. A surviving mutant is a missing
# test; the scores are in docs/architecture.md ("Mutation testing").
mutation: $(STAMP)
	$(BIN)/pip install --quiet -e '.[dev,mutation]'
	$(BIN)/mutmut run
	$(BIN)/mutmut results

lint: $(STAMP)
	$(BIN)/ruff check rascal_reduce tests bench tools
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
