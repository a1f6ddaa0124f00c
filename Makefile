# The two commands a new user needs: `make demo` and `make test`. Both create .venv if missing.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
RIG := $(VENV)/bin/rig
STAMP := $(VENV)/.installed

.PHONY: demo test test-vcan bench venv clean sample

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	touch $(STAMP)

# The main job on the simulated rig: the quick TOB experiment (recording, table and plot
# under recordings/), then a self-test of the simulated rig's bus.
demo: $(STAMP)
	@if [ -f config/protocols/tob-quick.yaml ] && $(RIG) run --help >/dev/null 2>&1; then \
		$(RIG) run tob --protocol config/protocols/tob-quick.yaml; \
	fi
	$(RIG) check --bus sim --duration 2

test: $(STAMP)
	$(PY) -m ruff check rig drivers sim tests bench tools
	$(PY) -m mypy
	$(PY) -m pytest -q -m "not socketcan"
	@if command -v qemu-system-x86_64 >/dev/null 2>&1 || ip link show vcan0 >/dev/null 2>&1; then \
		$(MAKE) test-vcan; \
	else \
		echo "make test: no QEMU and no vcan0 here, socketcan tests not run (make test-vcan)"; \
	fi

# The socketcan suite on a real vcan0: directly where vcan0 exists, else inside a QEMU guest.
# NUMBA_CPU_NAME=generic: one numba cache (of its own) for the host CPU and QEMU's, filled on
# the host first: compiling in the guest costs minutes.
VCAN_NUMBA := NUMBA_CPU_NAME=generic NUMBA_CACHE_DIR=$(CURDIR)/.cache/vcan/numba
VCAN_PYTEST := PYTEST_DISABLE_PLUGIN_AUTOLOAD=1 $(PY) -m pytest -p pytest_timeout \
	-p tests.socketcan_support -p no:cacheprovider -m socketcan -q tests/test_socketcan_*.py
test-vcan: $(STAMP)
	$(VCAN_NUMBA) $(PY) tools/vcan/warm_numba.py
	$(VCAN_NUMBA) $(PY) tools/vcan_guest.py --timeout 1200 -- sh -c '$(VCAN_PYTEST)'

bench: $(STAMP)
	$(PY) -m pip install -q -e '.[bench]'
	@for b in bench/bench_*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
