# Two commands take a fresh Debian machine from clone to result: `make demo` and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install demo test lint sample benchmark clean sysdeps

install: $(STAMP)

# open3d links against libusb-1.0 at import time; it is a Debian package, not a wheel.
sysdeps:
	@if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then \
	  if [ "$$(id -u)" = "0" ] && command -v apt-get >/dev/null; then \
	    echo "installing libusb-1.0-0 (needed by open3d)"; \
	    (apt-get install -y -qq libusb-1.0-0 >/dev/null 2>&1 || (apt-get update -qq && apt-get install -y -qq libusb-1.0-0)); \
	  else \
	    echo "error: open3d needs the system library libusb-1.0-0; install it with: sudo apt-get install libusb-1.0-0" >&2; exit 1; \
	  fi; \
	fi
	@# Debian's own python3 ships venv without ensurepip; that lives in python3-venv.
	@if ! $(PY) -c "import ensurepip, venv" >/dev/null 2>&1; then \
	  if [ "$$(id -u)" = "0" ] && command -v apt-get >/dev/null; then \
	    echo "installing python3-venv"; \
	    (apt-get install -y -qq python3-venv >/dev/null 2>&1 || (apt-get update -qq && apt-get install -y -qq python3-venv)); \
	  else \
	    echo "error: $(PY) cannot create a virtual environment; install it with: sudo apt-get install python3-venv" >&2; exit 1; \
	  fi; \
	fi

$(STAMP): pyproject.toml | sysdeps
	@test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[dev]'
	@touch $(STAMP)

demo: install
	$(BIN)/inspect demo --out demo-out

test: install
	$(BIN)/ruff check inspect_cli tests
	$(BIN)/pytest -q tests

sample: install
	$(BIN)/inspect simulate samples/tiny-site --scene smooth-slope --preset tiny --seed 0 --force

# Hours on a fresh clone (sites are simulated once under $$INSPECT_BENCH_SITES, default /work/tmp-sites, then
# reused). One section: make benchmark SECTION=survey (several: SECTION="prior survey"); SITES=DIR moves the sites.
benchmark: install
	$(BIN)/python tests/benchmarks/run_all.py $(if $(SECTION),--only $(SECTION)) $(if $(SITES),--sites $(SITES))

clean:
	rm -rf $(VENV) demo-out .pytest_cache
