# mtls: two-command quick start (`make demo`, `make test`) on a fresh machine.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
PIP    := $(PY) -m pip
STAMP  := $(VENV)/.mtls-installed
# exact versions of every package the tests exercise (pip constraints); `make lock` refreshes it,
# `make setup LOCK=` installs the newest versions pyproject.toml allows instead
LOCK   ?= requirements-lock.txt
REALDATA ?= $(if $(MTLS_REALDATA),$(MTLS_REALDATA),../shared/realdata)
DEMO_OUT ?= demo_out
# installed after mtls[test] without their dependencies: ouster-sdk pins rosbags==0.9.23, mtls needs rosbags>=0.11
# (see pyproject.toml's `ouster` extra); mtls uses only the parts of ouster-sdk that run on what mtls[test] installs
NODEPS := "ouster-sdk>=1.0,<2" "more-itertools>=8.6"
# Debian libraries the Open3D wheel links against
DEB_LIBS := libusb-1.0-0 libgomp1 libgl1

.PHONY: setup demo test test-fast lint bench clean system-libs lock fuzz

setup: system-libs $(STAMP)

system-libs:
	@missing=""; for p in $(DEB_LIBS); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  if [ "$$(id -u)" = "0" ] && command -v apt-get >/dev/null; then \
	    echo "installing Debian packages:$$missing"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing >/dev/null; \
	  else \
	    echo "Open3D needs Debian packages:$$missing -- run: sudo apt-get install -y$$missing"; \
	  fi; \
	fi

# a line per step with the seconds it took: $(call timed,what it does,command)
timed = t0=$$(date +%s); echo "$(1)..."; $(2) && echo "  $(1): $$(( $$(date +%s) - t0 )) s"

$(STAMP): pyproject.toml $(LOCK)
	@$(call timed,virtual environment $(VENV),test -x $(PY) || $(PYTHON) -m venv $(VENV))
	@$(call timed,installing packages ($(if $(LOCK),$$(grep -c '^[^#]' $(LOCK)) of them,the newest pyproject.toml allows)),\
	  $(PIP) install -q $(if $(LOCK),-c $(LOCK) pip,--upgrade pip) && $(PIP) install -q $(if $(LOCK),-c $(LOCK)) -e ".[test]" \
	  && $(PIP) install -q --no-deps $(if $(LOCK),-c $(LOCK)) $(NODEPS))
	@$(call timed,compiling the numba kernels,$(PY) -m mtls.pipeline.warm)
	@touch $(STAMP)

# resolve pyproject.toml's ranges afresh in a scratch environment and write every version to $(LOCK)
lock:
	rm -rf .lock-venv
	$(PYTHON) -m venv .lock-venv
	.lock-venv/bin/python -m pip install -q --upgrade pip
	.lock-venv/bin/python -m pip install -q -e ".[test]"
	.lock-venv/bin/python -m pip install -q --no-deps $(NODEPS)
	{ echo "# pip constraints: every package of mtls[test], exactly. Written by 'make lock' with"; \
	  echo "# $$(.lock-venv/bin/python -c 'import platform; print(platform.python_implementation(), platform.python_version(), platform.system(), platform.machine())')."; \
	  .lock-venv/bin/python -m pip freeze --all --exclude-editable; } > $(LOCK).tmp
	mv $(LOCK).tmp $(LOCK)
	rm -rf .lock-venv

demo: setup
	@$(call timed,demo,$(PY) examples/demo.py --realdata "$(REALDATA)" --out "$(DEMO_OUT)")

# pytest-xdist processes, one a core (`make test WORKERS=0` runs the tests in this process, one after another);
# the twins and models the tests share are built once whatever the number (tests/conftest.py: built_once)
WORKERS ?= auto
XDIST   := $(if $(filter 0,$(WORKERS)),-p no:xdist,-n $(WORKERS) --dist worksteal)

# pytest exit code 5 (no tests collected) is a failure, never a silent pass
test: setup
	@MTLS_REALDATA="$(REALDATA)" MTLS_LOCK="$(LOCK)" $(PY) -m pytest -q $(XDIST) $(PYTEST_ARGS); rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "pytest collected no tests" >&2; exit 1; fi; exit $$rc

# ruff (pyproject.toml's [tool.ruff]: the rules, no reformatting) and mypy ([tool.mypy]: the package, the public API
# fully annotated), at the versions the lock pins
lint: setup
	$(VENV)/bin/ruff check .
	$(PY) -m mypy

# the tier to run while working (at most 3 minutes on 2 cores): every test but the slow, real-data, browser
# and fuzz ones, which `make test` (and CI) runs too
FAST := not slow and not realdata and not browser and not fuzz
test-fast: setup
	@MTLS_REALDATA="$(REALDATA)" MTLS_LOCK="$(LOCK)" $(PY) -m pytest -q -m "$(FAST)" $(XDIST) $(PYTEST_ARGS); rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "pytest collected no tests" >&2; exit 1; fi; exit $$rc

# a long fuzz campaign over every reader (CI runs 60 derandomized mutants per format inside make test)
FUZZ_EXAMPLES ?= 2000
fuzz: setup
	MTLS_REALDATA="$(REALDATA)" MTLS_FUZZ_EXAMPLES=$(FUZZ_EXAMPLES) MTLS_FUZZ_RANDOM=1 $(PY) -m pytest -q tests/fuzz

bench: setup
	$(PY) benchmarks/bench_io.py
	MTLS_REALDATA="$(REALDATA)" $(PY) benchmarks/bench_georef.py
	$(PY) benchmarks/bench_sim.py
	$(PY) benchmarks/bench_detect.py
	$(PY) benchmarks/bench_knn.py
	$(PY) benchmarks/bench_sweep.py
	$(PY) benchmarks/bench_label.py

clean:
	rm -rf $(VENV) .lock-venv $(DEMO_OUT) bench_out .pytest_cache .hypothesis .ruff_cache .mypy_cache
