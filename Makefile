# Set-up and the two jobs. `make bench` and `make test` each build .venv first if needed.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: bench test setup clean clean-cache

$(BIN)/pam-gym: pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -c constraints.txt -e ".[dev,rl,render,plot,ray,zoo,minari]"
	touch $@

setup: $(BIN)/pam-gym

bench: setup
	$(BIN)/pam-gym bench

# Tests run the compiled kernels with bounds checking (numba has none by default: an
# out-of-bounds read returns garbage instead of raising), cached apart from the fast build.
test: setup
	NUMBA_BOUNDSCHECK=1 NUMBA_CACHE_DIR=$(CURDIR)/.numba-cache-test $(BIN)/python -m pytest

# numba's cache only sees the file of each compiled function: after editing pam_gym/plant.py,
# kernels cached from other files (pam_gym/simulation.py) would keep the old plant code.
clean-cache:
	find pam_gym controllers -name '*.nbi' -o -name '*.nbc' | xargs rm -f
	rm -rf .numba-cache-test

clean: clean-cache
	rm -rf $(VENV) results
