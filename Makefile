# Every target builds .venv from pyproject.toml when it is missing.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
# BLAS threads make pyAT's 6x6 algebra several times slower on small matrices.
export OMP_NUM_THREADS := 1
export OPENBLAS_NUM_THREADS := 1
export MKL_NUM_THREADS := 1
# Channel Access stays on loopback.
export EPICS_CA_ADDR_LIST := 127.0.0.1
export EPICS_CA_AUTO_ADDR_LIST := NO
export EPICS_CAS_INTF_ADDR_LIST := 127.0.0.1
export EPICS_CAS_AUTO_BEACON_ADDR_LIST := NO
export EPICS_CAS_BEACON_ADDR_LIST := 127.0.0.1
export MPLBACKEND := Agg

.PHONY: venv test bench demo clean

$(BIN)/.installed: pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test,bench]'
	touch $@

venv: $(BIN)/.installed

test: venv
	$(BIN)/python -m pytest -n 2 -q

bench: venv
	$(BIN)/python bench/ring.py

demo: venv
	$(BIN)/python -m tuner.demo

clean:
	rm -rf $(VENV)
