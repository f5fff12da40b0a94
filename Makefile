# Two commands take a fresh Debian machine from clone to result: `make demo` and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install demo test lint sample benchmark clean sysdeps

install: $(STAMP)

# System packages from Debian, not wheels: libusb-1.0-0 (open3d links it at import time), python3-venv
# (Debian's python3 ships venv without ensurepip) and chromium (the report's real-browser test renders
# report.html in it) and time (the benchmarks measure peak memory with /usr/bin/time). As root they are installed with apt-get; otherwise a clear message says what to install.
APT_NEEDS := libusb-1.0-0:/usr/lib/x86_64-linux-gnu/libusb-1.0.so.0 chromium:/usr/bin/chromium time:/usr/bin/time

sysdeps:
	@missing=""; \
	for want in $(APT_NEEDS); do \
	  pkg=$${want%%:*}; file=$${want#*:}; \
	  if [ "$$pkg" = libusb-1.0-0 ] && ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then continue; fi; \
	  [ -e "$$file" ] || missing="$$missing $$pkg"; \
	done; \
	$(PY) -c "import ensurepip, venv" >/dev/null 2>&1 || missing="$$missing python3-venv"; \
	if [ -n "$$missing" ]; then \
	  if [ "$$(id -u)" = "0" ] && command -v apt-get >/dev/null; then \
	    echo "installing Debian packages:$$missing"; \
	    (apt-get install -y -qq $$missing >/dev/null 2>&1 || (apt-get update -qq && apt-get install -y -qq $$missing >/dev/null)) \
	      || { echo "error: apt-get could not install$$missing" >&2; exit 1; }; \
	  else \
	    echo "error: inspect needs the Debian packages$$missing; install them with: sudo apt-get install$$missing" >&2; exit 1; \
	  fi; \
	fi

$(STAMP): pyproject.toml | sysdeps
	@test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[dev,cluster]'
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
