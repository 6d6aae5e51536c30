# Two entry points (see README): `make demo` and `make test`.  Each creates .venv with the
# Python 3.11+ found as python3 and installs the project into it from the package index.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin

.PHONY: demo test bench clean firmware

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test,plot]'
	touch $@

demo: $(VENV)/.installed
	$(BIN)/python -m daemon.demo

test: $(VENV)/.installed
	$(BIN)/python -m pytest -q

# The serial box firmware (gcc-avr, avr-libc): firmware/build/scorbot-box.elf and .hex.  The test
# suite builds the rest of firmware/ (the simavr harness) itself; docs/hardware-box.md flashes it.
firmware:
	$(MAKE) -C firmware firmware size

bench: $(VENV)/.installed
	for b in bench/*.py; do $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .hypothesis firmware/build
